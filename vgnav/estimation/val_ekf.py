"""The VAL (COPOSIT-EKF) 9-state extended Kalman filter of the AFRC landing paper.

State ``x = [E N U vE vN vU roll pitch yaw]``: body position [m] and velocity
[m/s] in the world ENU frame, and the Euler angles [rad] of ``world_R_body``
(body FLU) in the convention chosen by :class:`EulerConvention` (default
``world_R_body = Rz(yaw) Ry(pitch) Rx(roll)``, ZYX intrinsic). No bias states,
as in the paper.

Prediction, per zero-order-hold IMU interval of length ``dt`` with specific
force ``f`` and angular rate ``w`` (body FLU)::

    a = R(theta) f + g                     (g = (0, 0, -9.80665) in ENU)
    p += v dt + 1/2 a dt^2                 (the 1/2 a dt^2 term is optional)
    v += a dt
    theta += E(theta) w dt                 (E: Euler-rate matrix of the convention)
    P = F P F^T + Q_k

Correction with a COPOSIT pose at time ``t``: ``z = [p, v_fd, theta]`` with
``v_fd = (p_i - p_{i-1}) / (t_i - t_{i-1})`` from the previous pose (paper
eq. 4), ``H`` = identity rows, Euler innovations wrapped to [-pi, pi), fixed
``R`` from the config (paper eq. 9). The caller does not call
:meth:`ValEkf.update_pose` when fewer than 4 landmarks matched (dead reckoning).

How ``Q`` enters (:class:`QSpace`, :class:`QMode`), the Euler convention and the
first-velocity policy are the paper's ambiguities; docs/val-ekf.md explains the
choices and how to change them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation

from vgnav.errors import VgnavError
from vgnav.estimation.measurements import LandmarkPoseFix
from vgnav.estimation.val_ekf_model import (
    EulerConvention, euler_rate_matrix, euler_to_matrix, matrix_to_euler, noise_jacobian,
    predict_state, transition_jacobian, wrap_angle, x0_from_pose,
)
from vgnav.trajectory import Trajectory, xyzw_to_wxyz

__all__ = [
    "PAPER_Q_DIAG", "PAPER_R_DIAG", "PAPER_TIMESTEP_S", "EulerConvention", "FirstVelocity",
    "QMode", "QSpace", "ValEkf", "ValEkfConfig", "euler_rate_matrix", "euler_to_matrix",
    "matrix_to_euler", "noise_jacobian", "predict_state", "run_val_ekf",
    "transition_jacobian", "wrap_angle", "x0_from_pose",
]

PAPER_Q_DIAG = (25.0, 25.0, 25.0, 0.25, 0.25, 0.25)
"""Paper eq. (9): Q = diag[sigma_acc^2 (3) [m^2/s^4], sigma_gyro^2 (3) [rad^2/s^2]] (eq. 2 names them)."""

PAPER_R_DIAG = (25.0, 25.0, 25.0, 0.09, 0.09, 0.09, 1e-4, 1e-4, 1e-4)
"""Paper eq. (9): R = diag[E N U [m^2], vE vN vU [m^2/s^2], roll pitch yaw [rad^2]]."""

PAPER_TIMESTEP_S = 2.38
"""The paper's EKF time step [s] (section V, item 1: matched to ORB-SLAM 2)."""

_TIME_EPS = 1e-9  # times closer than this [s] are the same instant


class QMode(Enum):
    """How the process noise is scaled in time."""

    DISCRETE_PER_STEP = "discrete-per-step"  # once per IMU sample interval (parts of a split interval share it)
    CONTINUOUS = "continuous"                # Q is a spectral density, integrated over each interval
    PER_FRAME = "per-frame"                  # once per ``frame_period_s`` tick (the paper's 2.38 s step)


class QSpace(Enum):
    """What the six entries of ``q_diag`` are."""

    IMU_INPUT = "imu-input"  # eq. (2): accel (3) and gyro (3) variances, mapped by the noise Jacobian L
    STATE = "state"          # variances added on the p (3) and v (3) states; q_att_diag on the angles


class FirstVelocity(Enum):
    """The velocity measurement of a pose with no usable predecessor."""

    SKIP = "skip"  # position + Euler angles only (6 rows)
    ZERO = "zero"  # velocity measured as 0 (9 rows)


def _tuple(values: Sequence[float], n: int, name: str, *, positive: bool = False) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise VgnavError(f"{name} must be {n} numbers, got {values!r}") from None
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise VgnavError(f"{name} must be {n} finite numbers, got {values!r}")
    if any(v < 0.0 or (positive and v == 0.0) for v in out):
        raise VgnavError(f"{name} must be {'> 0' if positive else '>= 0'}, got {values!r}")
    return out


@dataclass(frozen=True)
class ValEkfConfig:
    """Options of the VAL EKF (paper values by default; see docs/val-ekf.md).

    Attributes:
        q_diag: six process-noise variances. ``QSpace.IMU_INPUT``: accel x y z
            [m^2/s^4], gyro x y z [rad^2/s^2] (body); ``QSpace.STATE``: E N U [m^2],
            vE vN vU [m^2/s^2]. Under ``QMode.CONTINUOUS`` they are densities
            (variance added per second): [m^2/s^3], [rad^2/s]; STATE [m^2/s], [m^2/s^3].
        r_diag: nine measurement variances, order of the state [m^2, m^2/s^2, rad^2].
        q_mode: time scaling of Q (default CONTINUOUS: independent of the IMU and
            camera rates; PER_FRAME at 2.38 s is the paper's literal step).
        q_space: meaning of q_diag.
        q_att_diag: Euler-angle process variances [rad^2] added under ``QSpace.STATE``
            (the paper's Q has no attitude block there; default 0).
        frame_period_s: tick of ``QMode.PER_FRAME`` [s] (ticks at t0 + k * period;
            the paper's EKF step 2.38 s; set the camera period for "once per frame").
        first_velocity: velocity measurement of the first pose (or after a gap).
        velocity_max_gap_s: a pose further than this [s] from the previous one is
            treated like the first (inf: always difference consecutive poses, as
            the paper's eq. 4).
        euler: Euler-angle convention of the state.
        gravity: gravity vector in world ENU [m/s^2].
        p0_diag: initial covariance diagonal when no P0 is given (order of the state).
        half_accel_position: include the 1/2 a dt^2 term in the position step.

    Raises:
        VgnavError: on an invalid value.
    """

    q_diag: tuple[float, ...] = PAPER_Q_DIAG
    r_diag: tuple[float, ...] = PAPER_R_DIAG
    q_mode: QMode = QMode.CONTINUOUS
    q_space: QSpace = QSpace.IMU_INPUT
    q_att_diag: tuple[float, ...] = (0.0, 0.0, 0.0)
    frame_period_s: float = PAPER_TIMESTEP_S
    first_velocity: FirstVelocity = FirstVelocity.SKIP
    velocity_max_gap_s: float = math.inf
    euler: EulerConvention = EulerConvention.ZYX_ENU_FLU
    gravity: tuple[float, ...] = (0.0, 0.0, -9.80665)
    p0_diag: tuple[float, ...] = (25.0, 25.0, 25.0, 1.0, 1.0, 1.0, 1e-4, 1e-4, 1e-4)
    half_accel_position: bool = True

    def __post_init__(self) -> None:
        for name, enum in (("q_mode", QMode), ("q_space", QSpace), ("first_velocity", FirstVelocity),
                           ("euler", EulerConvention)):
            if not isinstance(getattr(self, name), enum):
                raise VgnavError(f"{name} must be a {enum.__name__} "
                                 f"({', '.join(m.value for m in enum)}), got {getattr(self, name)!r}")
        object.__setattr__(self, "q_diag", _tuple(self.q_diag, 6, "q_diag"))
        object.__setattr__(self, "r_diag", _tuple(self.r_diag, 9, "r_diag", positive=True))
        object.__setattr__(self, "q_att_diag", _tuple(self.q_att_diag, 3, "q_att_diag"))
        object.__setattr__(self, "p0_diag", _tuple(self.p0_diag, 9, "p0_diag", positive=True))
        try:
            g = tuple(float(v) for v in self.gravity)
        except (TypeError, ValueError):
            g = ()
        if len(g) != 3 or not all(math.isfinite(v) for v in g):
            raise VgnavError(f"gravity must be 3 finite numbers [m/s^2], got {self.gravity!r}")
        object.__setattr__(self, "gravity", g)
        if not (math.isfinite(self.frame_period_s) and self.frame_period_s > 0.0):
            raise VgnavError(f"frame_period_s must be a positive number of seconds, got {self.frame_period_s}")
        if not (self.velocity_max_gap_s > 0.0):  # inf allowed, NaN rejected
            raise VgnavError(f"velocity_max_gap_s must be > 0 (inf allowed), got {self.velocity_max_gap_s}")


# ----------------------------------------------------------------------------- rotations

def _imu_arrays(t_imu: np.ndarray, gyro: np.ndarray, accel: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(t_imu, dtype=float).reshape(-1)
    g = np.asarray(gyro, dtype=float).reshape(-1, 3) if np.size(gyro) else np.empty((0, 3))
    a = np.asarray(accel, dtype=float).reshape(-1, 3) if np.size(accel) else np.empty((0, 3))
    if g.shape[0] != t.size or a.shape[0] != t.size:
        raise ValueError(f"IMU arrays disagree: {t.size} times, {g.shape[0]} gyro, {a.shape[0]} accel rows")
    if t.size > 1 and np.any(np.diff(t) <= 0.0):
        raise ValueError("IMU times must be strictly increasing")
    return t, g, a


class ValEkf:
    """The paper's 9-state EKF (see the module docstring for the model).

    Args:
        cfg: options.
        t0: time of ``x0`` [s].
        x0: (9,) initial state [E N U vE vN vU roll pitch yaw].
        P0: (9, 9) initial covariance (default ``diag(cfg.p0_diag)``).
    """

    def __init__(self, cfg: ValEkfConfig, t0: float, x0: np.ndarray, P0: np.ndarray | None = None) -> None:
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (9,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be 9 finite numbers, got shape {x0.shape}")
        if not math.isfinite(t0):
            raise ValueError("t0 must be finite")
        P = np.diag(cfg.p0_diag) if P0 is None else np.array(P0, dtype=float)
        if P.shape != (9, 9) or not np.all(np.isfinite(P)) or not np.allclose(P, P.T, atol=1e-12) \
                or np.linalg.eigvalsh(0.5 * (P + P.T)).min() < -1e-12 * max(1.0, float(np.abs(P).max())):
            raise ValueError("P0 must be a finite, symmetric, positive semi-definite 9x9 matrix")
        self.cfg = cfg
        self._t = float(t0)
        self._x = x0.copy()
        self._x[6:9] = self._wrap_euler(self._x[6:9])
        self._P = 0.5 * (P + P.T)
        self._g = np.array(cfg.gravity)
        self._q = np.diag(cfg.q_diag)
        self._q_state = np.diag(np.concatenate([cfg.q_diag, cfg.q_att_diag]))
        self._r = np.array(cfg.r_diag)
        self._held: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, gyro, accel) of the acting sample
        self._held_dt: float | None = None  # length of the acting sample's interval, when known
        self._last_fix: tuple[float, np.ndarray] | None = None
        self._t0 = float(t0)
        self._next_tick = 1  # PER_FRAME: next tick is t0 + k * period
        self._innov = np.empty(0)

    # -- read-only views -----------------------------------------------------
    @property
    def t(self) -> float:
        """Time of the current state [s]."""
        return self._t

    @property
    def x(self) -> np.ndarray:
        """(9,) state copy [E N U vE vN vU roll pitch yaw] (ENU m, m/s; rad)."""
        return self._x.copy()

    @property
    def P(self) -> np.ndarray:
        """(9, 9) state covariance copy."""
        return self._P.copy()

    @property
    def last_innovation(self) -> np.ndarray:
        """Innovation of the latest update (6 or 9 rows, measurement order; empty before any)."""
        return self._innov.copy()

    def world_T_body(self) -> np.ndarray:
        """4x4 body pose in the world (ENU) from the current state."""
        T = np.eye(4)
        T[:3, :3] = euler_to_matrix(self._x[6:9], self.cfg.euler)
        T[:3, 3] = self._x[0:3]
        return T

    def position_cov(self) -> np.ndarray:
        """(3, 3) world ENU position covariance [m^2]."""
        return self._P[0:3, 0:3].copy()

    def _wrap_euler(self, th: np.ndarray) -> np.ndarray:
        th = np.array(th, dtype=float)
        th[0] = wrap_angle(th[0])
        th[2] = wrap_angle(th[2])
        return th

    # -- prediction ----------------------------------------------------------
    def propagate(self, t_imu: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Dead-reckon through the IMU samples with times in (t, t_imu[-1]] (zero-order hold).

        Sample k acts on [t_k, t_{k+1}) (as GTSAM preintegration is fed in
        vgnav.estimation.timeline). Samples at or before ``self.t`` only select the
        sample acting at ``self.t`` (the latest of them), so the whole IMU array may
        be passed every time. Ends at ``t_imu[-1]`` (no-op for empty input).

        Raises:
            ValueError: on malformed arrays, or if no sample acts at ``self.t``.
        """
        t, g, a = _imu_arrays(t_imu, gyro, accel)
        if t.size:
            self._advance(t, g, a, float(t[-1]))

    def propagate_to(self, t: float, t_imu: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Dead-reckon to time ``t``: the samples in (self.t, t], then the last one held up to ``t``.

        Raises:
            ValueError: if ``t`` precedes the state, on malformed arrays, or if no
                sample acts at ``self.t``.
        """
        t = float(t)
        if not math.isfinite(t) or t < self._t - _TIME_EPS:
            raise ValueError(f"cannot propagate backwards or to a non-finite time: state at {self._t}, asked {t}")
        ts, g, a = _imu_arrays(t_imu, gyro, accel)
        self._advance(ts, g, a, max(t, self._t))

    def _advance(self, ts: np.ndarray, g: np.ndarray, a: np.ndarray, t_end: float) -> None:
        lo = int(np.searchsorted(ts, self._t + _TIME_EPS, side="right"))  # first sample after self.t
        if lo > 0:
            k = lo - 1
            self._held = (float(ts[k]), g[k].copy(), a[k].copy())
            if lo < ts.size:  # its interval: exact when the next sample is given, else the last spacing
                self._held_dt = float(ts[lo] - ts[k])
            elif k > 0:
                self._held_dt = float(ts[k] - ts[k - 1])
        hi = int(np.searchsorted(ts, t_end + _TIME_EPS, side="right"))
        for k in range(lo, hi):
            tk = float(ts[k])
            if self._held is not None:
                self._held_dt = tk - self._held[0]  # the acting sample's full interval, now known
            self._integrate_to(tk)
            self._held = (tk, g[k].copy(), a[k].copy())  # its interval: estimated by the last spacing until known
        if t_end > self._t + _TIME_EPS:
            self._integrate_to(t_end)

    def _integrate_to(self, t_end: float) -> None:
        """Integrate the held sample from self.t to t_end (split at PER_FRAME ticks)."""
        if t_end <= self._t + _TIME_EPS:
            self._t = max(self._t, t_end)
            return
        if self._held is None:
            raise ValueError(f"no IMU sample at or before t = {self._t:.9f} s to hold; "
                             "pass the samples from the state's time on")
        per_frame = self.cfg.q_mode is QMode.PER_FRAME
        t = self._t
        while True:
            tick = self._t0 + self._next_tick * self.cfg.frame_period_s if per_frame else math.inf
            stop = min(t_end, tick)
            if stop > t + _TIME_EPS:
                self._step(stop - t)
                t = stop
            if tick <= t + _TIME_EPS:  # reached a PER_FRAME tick: the paper's once-per-step Q
                self._add_q(self.cfg.frame_period_s, 1.0)
                self._next_tick += 1
                continue
            if t >= t_end - _TIME_EPS:
                break
        self._t = t_end

    def _step(self, dt: float) -> None:
        _, w, f = self._held
        cfg = self.cfg
        x = self._x
        F = transition_jacobian(x, w, f, dt, cfg.euler, cfg.half_accel_position)
        self._P = F @ self._P @ F.T
        if cfg.q_mode is QMode.DISCRETE_PER_STEP:
            full = self._held_dt if self._held_dt and self._held_dt > dt else dt
            self._add_q(full, dt / full)
        elif cfg.q_mode is QMode.CONTINUOUS:
            self._add_q(dt, 1.0)
        xn = predict_state(x, w, f, dt, self._g, cfg.euler, cfg.half_accel_position)
        xn[6:9] = self._wrap_euler(xn[6:9])
        self._x = xn

    def _add_q(self, dt: float, share: float) -> None:
        """Add ``share`` of the process noise of an interval ``dt`` (docs/val-ekf.md, 'Process noise').

        DISCRETE_PER_STEP passes the acting sample's whole interval and the share of
        it being integrated (an update between samples splits one interval in two;
        the parts' variances add up to the whole's; their correlation is ignored).
        """
        cfg = self.cfg
        if cfg.q_space is QSpace.STATE:
            self._P += self._q_state * (dt if cfg.q_mode is QMode.CONTINUOUS else share)
        elif cfg.q_mode is QMode.CONTINUOUS:
            # Integral of L(s) Qc L(s)^T ds over the interval, R and E frozen at its start.
            r = euler_to_matrix(self._x[6:9], cfg.euler)
            e = euler_rate_matrix(self._x[6:9], cfg.euler)
            qa = r @ self._q[0:3, 0:3] @ r.T
            Q = np.zeros((9, 9))
            if cfg.half_accel_position:
                Q[0:3, 0:3] = qa * dt ** 3 / 3.0
                Q[0:3, 3:6] = Q[3:6, 0:3] = qa * dt ** 2 / 2.0
            Q[3:6, 3:6] = qa * dt
            Q[6:9, 6:9] = e @ self._q[3:6, 3:6] @ e.T * dt
            self._P += Q
        else:  # DISCRETE_PER_STEP, PER_FRAME: L(dt) Q L(dt)^T, Q = per-step input variances
            L = noise_jacobian(self._x, dt, cfg.euler, cfg.half_accel_position)
            self._P += share * (L @ self._q @ L.T)
        self._P = 0.5 * (self._P + self._P.T)

    # -- correction ----------------------------------------------------------
    def update_pose(self, t: float, world_T_body: np.ndarray) -> float:
        """Correct with a COPOSIT pose measured at ``t`` (the state must already be at ``t``).

        The measurement is [position, finite-difference velocity from the previous
        pose, Euler angles]; the velocity rows follow ``cfg.first_velocity`` when there
        is no previous pose or it is older than ``cfg.velocity_max_gap_s``. Euler
        innovations are wrapped to [-pi, pi). Joseph-form covariance update.

        Args:
            t: capture time [s].
            world_T_body: 4x4 measured body pose (world ENU <- body FLU).

        Returns:
            The normalised innovation squared ``nu^T S^-1 nu`` (chi^2 with 6 or 9 dof
            for a consistent filter; ``len(last_innovation)`` says which).

        Raises:
            ValueError: if the state is not at ``t``, the pose is not a finite rigid
                transform, or ``t`` does not follow the previous pose.
        """
        t = float(t)
        if not abs(t - self._t) <= 1e-6:
            raise ValueError(f"state is at t = {self._t:.9f} s, pose at {t:.9f} s: call propagate_to(t) first")
        T = np.asarray(world_T_body, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("world_T_body must be a finite 4x4 matrix")
        Rm = T[:3, :3]
        if not np.allclose(Rm.T @ Rm, np.eye(3), atol=1e-6) or np.linalg.det(Rm) <= 0.0:
            raise ValueError("world_T_body rotation must be orthonormal with det +1")
        p = T[:3, 3].copy()
        theta = matrix_to_euler(Rm, self.cfg.euler)
        vel: np.ndarray | None
        if self._last_fix is not None:
            dt = t - self._last_fix[0]
            if dt <= _TIME_EPS:
                raise ValueError(f"pose at t = {t} s does not follow the previous pose at {self._last_fix[0]} s")
            vel = (p - self._last_fix[1]) / dt if dt <= self.cfg.velocity_max_gap_s else None
        else:
            vel = None
        if vel is None and self.cfg.first_velocity is FirstVelocity.ZERO:
            vel = np.zeros(3)
        self._last_fix = (t, p)
        if vel is None:
            rows = np.r_[0:3, 6:9]
            z = np.concatenate([p, theta])
        else:
            rows = np.arange(9)
            z = np.concatenate([p, vel, theta])
        nu = z - self._x[rows]
        nu[-3:] = wrap_angle(nu[-3:])
        Rn = np.diag(self._r[rows])
        P = self._P
        PHt = P[:, rows]
        S = P[np.ix_(rows, rows)] + Rn
        K = np.linalg.solve(S, PHt.T).T
        nis = float(nu @ np.linalg.solve(S, nu))
        x = self._x + K @ nu
        x[6:9] = self._wrap_euler(x[6:9])
        ikh = np.eye(9)
        ikh[:, rows] -= K
        self._P = ikh @ P @ ikh.T + K @ Rn @ K.T
        self._P = 0.5 * (self._P + self._P.T)
        self._x = x
        self._innov = nu
        return nis


def run_val_ekf(imu_t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                poses: Sequence[LandmarkPoseFix], cfg: ValEkfConfig, t0: float, x0: np.ndarray,
                P0: np.ndarray | None = None) -> Trajectory:
    """Run the filter offline over an IMU stream and a list of COPOSIT poses.

    Output is at IMU rate: one row at ``t0`` and one at every IMU stamp after it, the
    state after every pose captured up to that stamp (a pose exactly at a stamp is
    in that row; one between stamps appears from the next). Only each pose's ``t``
    and ``world_T_body`` are used (the paper's fixed R replaces ``cov``).

    Args:
        imu_t: (N,) IMU times [s]; gyro, accel: (N, 3) body FLU [rad/s], [m/s^2].
        poses: landmark poses (any order; sorted by time).
        cfg: filter options. t0: start time [s] (an IMU sample must be at or before it).
        x0: (9,) initial state. P0: initial covariance (default diag(cfg.p0_diag)).

    Returns:
        Trajectory with p, q_wxyz (world_R_body, scalar first), v and cov_p.

    Raises:
        ValueError: on malformed IMU arrays, or a pose outside [t0, imu_t[-1]] or two
            poses at the same time.
    """
    ts, g, a = _imu_arrays(imu_t, gyro, accel)
    if ts.size == 0 or ts[0] > t0 + _TIME_EPS:
        raise ValueError(f"run_val_ekf needs an IMU sample at or before t0 = {t0} s")
    fixes = sorted(poses, key=lambda m: m.t)
    for i, m in enumerate(fixes):
        if m.t < t0 - _TIME_EPS or m.t > ts[-1] + _TIME_EPS:
            raise ValueError(f"pose at t = {m.t} s lies outside the IMU span [{t0}, {ts[-1]}] s")
        if i and m.t - fixes[i - 1].t <= _TIME_EPS:
            raise ValueError(f"two poses at t = {m.t} s")
    ekf = ValEkf(cfg, t0, x0, P0)
    k = int(np.searchsorted(ts, t0 + _TIME_EPS, side="right"))  # first stamp after t0
    ekf.propagate(ts[:k], g[:k], a[:k])  # selects the sample acting at t0
    out_t, out_x, out_c = [], [], []
    j = 0
    empty3 = np.empty((0, 3))

    def record() -> None:
        out_t.append(ekf.t)
        out_x.append(ekf.x)
        out_c.append(ekf.position_cov())

    while j < len(fixes) and fixes[j].t <= t0 + _TIME_EPS:
        ekf.update_pose(ekf.t, fixes[j].world_T_body)
        j += 1
    record()
    for i in range(k, ts.size):
        ti = float(ts[i])
        while j < len(fixes) and fixes[j].t < ti - _TIME_EPS:
            ekf.propagate_to(fixes[j].t, ts[:0], empty3, empty3)
            ekf.update_pose(fixes[j].t, fixes[j].world_T_body)
            j += 1
        ekf.propagate_to(ti, ts[i:i + 1], g[i:i + 1], a[i:i + 1])
        while j < len(fixes) and fixes[j].t <= ti + _TIME_EPS:
            ekf.update_pose(ekf.t, fixes[j].world_T_body)
            j += 1
        record()
    X = np.asarray(out_x)
    rot = Rotation.from_matrix(np.stack([euler_to_matrix(th, cfg.euler) for th in X[:, 6:9]]))
    return Trajectory(t=np.asarray(out_t), p=X[:, 0:3], q_wxyz=xyzw_to_wxyz(rot.as_quat()),
                      v=X[:, 3:6], cov_p=np.asarray(out_c))
