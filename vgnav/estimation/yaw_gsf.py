"""Heading from motion: a Gaussian-sum filter over yaw hypotheses (EKF-GSF style).

The estimator can start at the first usable position fix with the heading
*unknown*. This module runs beside it until the heading is known: a bank of
small EKFs, each assuming a different initial yaw, integrates the IMU and is
corrected by the position fixes; the fixes' innovations weight the hypotheses,
and the weighted mixture gives the yaw, its sigma and a position/velocity the
caller may output meanwhile. The idea is that of PX4 EKF2's and ArduPilot's
EKF-GSF yaw estimator; this is an independent numpy implementation for
vgnav's measurements, which are *positions* (3 m, 1-2 Hz, often late), not
GNSS velocities. docs/yaw-alignment.md describes EKF-GSF, this filter, the
differences and measured convergence times.

Model (world ENU, body FLU, SI units, float seconds):

* **Attitude.** One gyro-integrated attitude ``R_ahrs`` whose yaw is an
  arbitrary reference; model ``i``'s attitude is ``Rz(theta_i) @ R_ahrs``.
  Roll/pitch are levelled by the accelerometer, but inside the EKFs rather than
  by a complementary filter: a complementary filter levels towards the
  specific force during horizontal accelerations too, and the error it then
  puts in the horizontal specific force (0.6-0.75 m/s^2 in a 2 m/s^2
  acceleration with EKF-GSF's gains) is as large as the signal the yaw is
  read from. Here the tilt error (as the horizontal specific-force error
  ``b = g x tilt`` it causes), the accelerometer bias and the gyro bias
  residual are states, and whenever the mixture sees no horizontal
  acceleration a pseudo-measurement "acceleration = 0" (the measured
  level-frame specific force is all error) levels it. The mixture's tilt and
  biases are fed back into ``R_ahrs`` and the bias corrections about once a
  second (error-state reset), so the error states stay small.
* **Per-model EKF state** ``[p_E, p_N, v_E, v_N, theta, b_x, b_y, ba_x, ba_y,
  eps_x, eps_y, eps_z]``: horizontal position and velocity, the yaw offset
  ``theta`` of this model from ``R_ahrs``, the tilt error ``b`` [m/s^2] in the
  level frame of ``R_ahrs``, the body-frame accelerometer bias ``ba`` (x, y)
  [m/s^2] and gyro bias residual ``eps`` [rad/s]. Horizontal acceleration is
  ``Rot2(theta) @ (u - b - (R_ahrs ba)_h)`` with ``u`` the horizontal part of
  ``R_ahrs @ accel``; ``b' = ((R_ahrs eps) x (R_ahrs accel))_h``,
  ``theta' = -(R_ahrs eps)_z``. The accelerometer bias is separate from the
  tilt because it turns with the body when the vehicle yaws.
* **Vertical channel**: one [p_U, v_U] Kalman filter shared by all models (the
  vertical acceleration does not depend on yaw).
* **Weights**: each fix multiplies model ``i``'s weight by the Gaussian density
  of its innovation; weights are floored (a model can recover) and normalised.
  The yaw is the weighted circular mean, its sigma ``sqrt(sum w_i (P_i + d_i^2))``
  with ``d_i`` the wrapped distance of hypothesis ``i`` from the mean, so it
  includes the spread of the hypotheses.
* **Late fixes**: :meth:`YawGsf.update_position` takes the *capture* time. The
  filter keeps its last ``max_delay`` seconds of IMU steps with a snapshot
  before each; a fix captured in the past restores the snapshot before its
  capture time, is applied there and the IMU (and any later fixes) are
  replayed: exact, at the cost of re-integrating the delay. A fix captured
  after the last IMU sample waits and is applied when the IMU passes it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from vgnav.estimation.yaw_gsf_types import (
    GRAVITY,
    TWO_PI,
    GsfState,
    YawGsfConfig,
    exp_so3,
    rz,
    skew,
    wrap,
    yaw_of,
)

__all__ = ["GRAVITY", "GsfState", "MeasurementKind", "YawGsf", "YawGsfConfig", "yaw_of"]

_NX = 12                                   # per-model state dimension
_IP, _IV, _IT, _IB, _IA, _IE = slice(0, 2), slice(2, 4), 4, slice(5, 7), slice(7, 9), slice(9, 12)


class MeasurementKind(Enum):
    """What a queued measurement measures (world ENU)."""

    POSITION = "position"   # p [m]
    VELOCITY = "velocity"   # v [m/s]


@dataclass
class _Core:
    """Everything that changes with time (copied for the replay snapshots)."""

    t: float
    x: np.ndarray          # (M, 12) per-model state
    P: np.ndarray          # (M, 12, 12)
    logw: np.ndarray       # (M,) normalised log-weights
    R: np.ndarray          # (3, 3) attitude, arbitrary yaw reference
    b_g: np.ndarray        # (3,) gyro bias subtracted from the gyro [rad/s]
    b_a: np.ndarray        # (3,) accelerometer bias subtracted from the accelerometer [m/s^2]
    xv: np.ndarray         # (2,) vertical [p_U, v_U]
    Pv: np.ndarray         # (2, 2)
    acc: np.ndarray        # (2, M) integral of the models' world horizontal acceleration since
                           # the last covariance propagation
    acc_u: np.ndarray      # (3,) integral of the specific force (AHRS world frame) since then
    acc_R: np.ndarray      # (3, 3) integral of the attitude since then
    win_u: np.ndarray      # (2,) integral of the level-frame specific force over the still window
    win_R: np.ndarray      # (2, 2) integral of the attitude's horizontal block over the window
    win_w2: float = 0.0    # integral of the squared body rate over the window [rad^2/s]
    acc_t: float = 0.0     # time since the last covariance propagation [s]
    win_t: float = 0.0     # time integrated into the current still window [s]
    fb_t: float = 0.0      # time since the last feedback [s]
    n_fixes: int = 0
    n_still: int = 0

    def copy(self) -> "_Core":
        return _Core(self.t, self.x.copy(), self.P.copy(), self.logw.copy(), self.R.copy(),
                     self.b_g.copy(), self.b_a.copy(), self.xv.copy(), self.Pv.copy(), self.acc.copy(),
                     self.acc_u.copy(), self.acc_R.copy(), self.win_u.copy(), self.win_R.copy(),
                     self.win_w2, self.acc_t, self.win_t, self.fb_t, self.n_fixes, self.n_still)


@dataclass(order=True)
class _Fix:
    t: float
    seq: int
    kind: MeasurementKind = field(compare=False)
    z: np.ndarray = field(compare=False)
    sigma: np.ndarray = field(compare=False)


class YawGsf:
    """Bank of yaw-hypothesis EKFs on IMU and position fixes (see the module docstring).

    Args:
        cfg: options.
        t0: start time [s] (the first fix's capture time).
        p0: (3,) start position, world ENU [m] (the first fix).
        sigma_p0: its sigma [m], scalar or (3,).
        gravity_aligned_R0: (3, 3) world_R_body with roll/pitch from the accelerometer
            and yaw 0 (e.g. ``initialize.pose_from_euler(roll, pitch, 0, p)[:3, :3]``).
            A non-zero yaw is allowed: the hypotheses are world yaws regardless.
        v0: (3,) start velocity [m/s] if known (default zero).
        sigma_v0: its sigma [m/s] per axis (default ``cfg.sigma_v0``).
        gyro_bias0: (3,) gyro bias to subtract [rad/s] (e.g. a calibration; default 0);
            its uncertainty is ``cfg.gyro_bias_sigma``.
        accel_bias0: (3,) accelerometer bias to subtract [m/s^2] (default 0).
    """

    def __init__(self, cfg: YawGsfConfig, t0: float, p0, sigma_p0, gravity_aligned_R0,
                 v0=None, sigma_v0: float | None = None, gyro_bias0=None, accel_bias0=None) -> None:
        self.cfg = cfg
        t0 = float(t0)
        p0 = np.asarray(p0, float).reshape(3)
        sp = np.broadcast_to(np.asarray(sigma_p0, float), (3,)).copy()
        R0 = np.asarray(gravity_aligned_R0, float).reshape(3, 3)
        if not (math.isfinite(t0) and np.all(np.isfinite(p0)) and np.all(np.isfinite(sp)) and np.all(sp > 0)):
            raise ValueError("t0, p0 must be finite and sigma_p0 > 0")
        if not (np.all(np.isfinite(R0)) and np.allclose(R0.T @ R0, np.eye(3), atol=1e-6)
                and np.linalg.det(R0) > 0):
            raise ValueError("gravity_aligned_R0 must be a rotation matrix")
        v0 = np.zeros(3) if v0 is None else np.asarray(v0, float).reshape(3)
        sv = cfg.sigma_v0 if sigma_v0 is None else float(sigma_v0)
        if not (np.all(np.isfinite(v0)) and math.isfinite(sv) and sv > 0):
            raise ValueError("v0 must be finite and sigma_v0 > 0")
        bg0 = np.zeros(3) if gyro_bias0 is None else np.asarray(gyro_bias0, float).reshape(3)
        ba0 = np.zeros(3) if accel_bias0 is None else np.asarray(accel_bias0, float).reshape(3)
        if not (np.all(np.isfinite(bg0)) and np.all(np.isfinite(ba0))):
            raise ValueError("gyro_bias0 and accel_bias0 must be finite")
        M = cfg.n_models
        spacing = TWO_PI / M
        hyp = -math.pi + spacing * (np.arange(M) + 0.5)
        x = np.zeros((M, _NX))
        x[:, _IP] = p0[:2]
        x[:, _IV] = v0[:2]
        x[:, _IT] = wrap(hyp - yaw_of(R0))
        sb, sa, se = cfg.tilt_sigma0 ** 2, cfg.accel_bias_sigma ** 2, cfg.gyro_bias_sigma ** 2
        P0 = np.diag([sp[0] ** 2, sp[1] ** 2, sv ** 2, sv ** 2, (0.5 * spacing) ** 2,
                      sb, sb, sa, sa, se, se, se])
        self._c = _Core(t=t0, x=x, P=np.tile(P0, (M, 1, 1)), logw=np.full(M, -math.log(M)),
                        R=R0.copy(), b_g=bg0.copy(), b_a=ba0.copy(), xv=np.array([p0[2], v0[2]]),
                        Pv=np.diag([sp[2] ** 2, sv ** 2]), acc=np.zeros((2, M)), acc_u=np.zeros(3),
                        acc_R=np.zeros((3, 3)), win_u=np.zeros(2), win_R=np.zeros((2, 2)))
        # replay buffer: ("imu", t, snapshot, dt, gyro, accel) and ("fix", t, _Fix), in time order
        self._hist: list[tuple] = []
        self._hist_t: list[float] = []      # times of the entries (bisect)
        self._pending: list[_Fix] = []      # fixes captured after the newest IMU sample
        self._seq = 0
        self._eye = np.eye(_NX)
        self.n_dropped = 0
        """Fixes refused because they were captured before the replay buffer (or ``t0``)."""
        self.n_replayed_steps = 0
        """IMU steps integrated again for late fixes (cost accounting)."""

    # ------------------------------------------------------------------ public API

    @property
    def t(self) -> float:
        """Time of the current estimate [s] (``t0`` plus the propagated IMU)."""
        return self._c.t

    @property
    def n_fixes(self) -> int:
        """Fixes (and velocity measurements) applied so far."""
        return self._c.n_fixes

    @property
    def n_still(self) -> int:
        """"No acceleration" pseudo-measurements applied so far."""
        return self._c.n_still

    def propagate(self, dt: float, gyro, accel) -> None:
        """Integrate one IMU sample held over ``dt`` seconds (zero-order hold).

        Args:
            dt: sample interval [s], > 0 (the sample acts on [t, t + dt)).
            gyro: (3,) angular rate, body FLU [rad/s].
            accel: (3,) specific force, body FLU [m/s^2] (+g on body up at rest).
        """
        dt = float(dt)
        g = np.asarray(gyro, float).reshape(3)
        a = np.asarray(accel, float).reshape(3)
        if not (math.isfinite(dt) and dt > 0 and np.all(np.isfinite(g)) and np.all(np.isfinite(a))):
            raise ValueError("propagate needs dt > 0 and finite gyro/accel")
        self._advance(dt, g, a)

    def update_position(self, t: float, p_world, sigma) -> bool:
        """Apply a position fix captured at ``t`` (may be in the past: it is replayed).

        Args:
            t: capture time [s]; at most ``cfg.max_delay`` before :attr:`t`. A time
                after :attr:`t` is kept until the IMU reaches it.
            p_world: (3,) measured position, ENU [m].
            sigma: its sigma [m], scalar or (3,) (scaled and floored per the config).

        Returns:
            False when the fix is too old to be applied (counted in ``n_dropped``).
        """
        return self._add_fix(MeasurementKind.POSITION, t, p_world, sigma)

    def update_velocity(self, t: float, v_world, sigma) -> bool:
        """Apply a world velocity measurement captured at ``t`` [m/s], sigma [m/s]
        (e.g. GNSS Doppler or an optical-flow velocity), like :meth:`update_position`."""
        return self._add_fix(MeasurementKind.VELOCITY, t, v_world, sigma)

    def weights(self) -> np.ndarray:
        """(M,) normalised model weights."""
        return np.exp(self._c.logw)

    def model_yaws(self) -> np.ndarray:
        """(M,) each model's yaw [rad], wrapped to [-pi, pi)."""
        return wrap(self._c.x[:, _IT] + yaw_of(self._c.R))

    def yaw(self) -> float:
        """Mixture yaw [rad]: the weighted circular mean of the models' yaws."""
        w, y = self.weights(), self.model_yaws()
        return float(math.atan2(float(w @ np.sin(y)), float(w @ np.cos(y))))

    def yaw_sigma(self) -> float:
        """Mixture yaw sigma [rad]: ``sqrt(sum w_i (P_i + wrap(yaw_i - yaw)^2))``."""
        w = self.weights()
        d = wrap(self.model_yaws() - self.yaw())
        return float(math.sqrt(float(w @ (self._c.P[:, _IT, _IT] + d * d))))

    def converged(self, threshold_deg: float | None = None) -> bool:
        """True when the mixture yaw sigma is below ``threshold_deg`` (default
        ``cfg.converged_deg``) and at least two fixes have been applied."""
        thr = self.cfg.converged_deg if threshold_deg is None else float(threshold_deg)
        return self._c.n_fixes >= 2 and self.yaw_sigma() < math.radians(thr)

    def world_R_body(self) -> np.ndarray:
        """(3, 3) attitude: the attitude with the mixture's tilt removed, turned to the mixture yaw."""
        c = self._c
        b = self.weights() @ c.x[:, _IB]
        R = exp_so3(np.array([b[1], -b[0], 0.0]) / GRAVITY) @ c.R   # b = g (d_y, -d_x): undo tilt d
        return rz(self.yaw() - yaw_of(R)) @ R

    def state(self) -> GsfState:
        """The mixture's position, velocity, attitude, biases and yaw (see :class:`GsfState`)."""
        c = self._c
        w = self.weights()
        xm = w @ c.x[:, :4]
        d = c.x[:, :4] - xm
        C4 = np.einsum("m,mij->ij", w, c.P[:, :4, :4]) + np.einsum("m,mi,mj->ij", w, d, d)
        cov_p = np.zeros((3, 3))
        cov_v = np.zeros((3, 3))
        cov_p[:2, :2], cov_v[:2, :2] = C4[:2, :2], C4[2:, 2:]
        cov_p[2, 2], cov_v[2, 2] = c.Pv[0, 0], c.Pv[1, 1]
        ba = c.b_a.copy()
        ba[:2] += w @ c.x[:, _IA]
        return GsfState(t=c.t, p_world=np.array([xm[0], xm[1], c.xv[0]]),
                        v_world=np.array([xm[2], xm[3], c.xv[1]]), cov_p=cov_p, cov_v=cov_v,
                        yaw=self.yaw(), yaw_sigma=self.yaw_sigma(), world_R_body=self.world_R_body(),
                        gyro_bias=c.b_g + w @ c.x[:, _IE], accel_bias=ba, weights=w,
                        yaws=self.model_yaws(), yaw_sigmas=np.sqrt(c.P[:, _IT, _IT]))

    # ------------------------------------------------------------------ fixes and replay

    def _add_fix(self, kind: MeasurementKind, t: float, z, sigma) -> bool:
        t = float(t)
        z = np.asarray(z, float).reshape(3)
        s = np.broadcast_to(np.asarray(sigma, float), (3,)).copy()
        if not (math.isfinite(t) and np.all(np.isfinite(z)) and np.all(np.isfinite(s)) and np.all(s > 0)):
            raise ValueError(f"{kind.value} measurement needs finite t, value and sigma > 0")
        if kind is MeasurementKind.POSITION:
            s = np.maximum(s * self.cfg.fix_sigma_scale, self.cfg.min_fix_sigma)
        fix = _Fix(t, self._seq, kind, z, s)
        self._seq += 1
        eps = 1e-9
        if t > self._c.t + eps:                      # captured after the newest IMU sample
            bisect.insort(self._pending, fix)
            return True
        if t >= self._c.t - eps:                     # now
            self._apply_fix(fix)
            return True
        # In the past: restore the snapshot of the IMU step that covers t and replay.
        k = bisect.bisect_right(self._hist_t, t + eps) - 1
        while k >= 0 and self._hist[k][0] != "imu":
            k -= 1
        if k < 0:
            self.n_dropped += 1
            return False
        later = self._hist[k:]
        del self._hist[k:]
        del self._hist_t[k:]
        self._c = later[0][2].copy()
        refix = [e[2] for e in later if e[0] == "fix"]
        self._pending = sorted(self._pending + refix + [fix])
        for e in later:
            if e[0] == "imu":
                self.n_replayed_steps += 1
                self._advance(e[3], e[4], e[5])
        return True

    def _advance(self, dt: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Integrate [t, t + dt), applying the pending fixes it passes at their times."""
        eps = 1e-9
        while True:
            while self._pending and self._pending[0].t <= self._c.t + eps:
                self._apply_fix(self._pending.pop(0))
            if self._pending and self._pending[0].t < self._c.t + dt - eps:
                d1 = self._pending[0].t - self._c.t
                self._step(d1, gyro, accel)
                dt -= d1
                continue
            self._step(dt, gyro, accel)
            return

    def _record(self, entry: tuple) -> None:
        self._hist.append(entry)
        self._hist_t.append(entry[1])
        horizon = self._c.t - self.cfg.max_delay
        if self._hist_t[0] < horizon - 1.0:          # prune in chunks
            k = bisect.bisect_left(self._hist_t, horizon)
            del self._hist[:k]
            del self._hist_t[:k]

    # ------------------------------------------------------------------ prediction

    def _step(self, dt: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        c, cfg = self._c, self.cfg
        self._record(("imu", c.t, c.copy(), dt, gyro, accel))
        w_b = gyro - c.b_g
        R_new = c.R @ exp_so3(w_b * dt)
        R_mid = 0.5 * (c.R + R_new)
        c.R = R_new
        u3 = R_mid @ (accel - c.b_a)                              # specific force, AHRS world frame
        x = c.x
        th = x[:, _IT]
        cs, sn = np.cos(th), np.sin(th)
        ba = x[:, _IA]
        ux = u3[0] - x[:, 5] - R_mid[0, 0] * ba[:, 0] - R_mid[0, 1] * ba[:, 1]
        uy = u3[1] - x[:, 6] - R_mid[1, 0] * ba[:, 0] - R_mid[1, 1] * ba[:, 1]
        ae, an = cs * ux - sn * uy, sn * ux + cs * uy            # (M,) world horizontal acceleration
        h2 = 0.5 * dt * dt
        we = x[:, _IE] @ R_mid.T                                 # (M, 3) gyro residual, world axes
        x[:, 0] += x[:, 2] * dt + h2 * ae
        x[:, 1] += x[:, 3] * dt + h2 * an
        x[:, 2] += ae * dt
        x[:, 3] += an * dt
        x[:, 5] += (we[:, 1] * u3[2] - we[:, 2] * u3[1]) * dt    # b' = ((R eps) x (R f))_h
        x[:, 6] += (we[:, 2] * u3[0] - we[:, 0] * u3[2]) * dt
        x[:, _IT] = th - we[:, 2] * dt                           # theta' = -(R eps)_z
        az = u3[2] - GRAVITY
        c.xv[0] += c.xv[1] * dt + h2 * az
        c.xv[1] += az * dt
        c.acc[0] += ae * dt
        c.acc[1] += an * dt
        c.acc_u += u3 * dt
        c.acc_R += R_mid * dt
        c.acc_t += dt
        c.t += dt
        if c.acc_t >= cfg.cov_interval - 1e-9:
            self._propagate_cov()
        # "no acceleration" pseudo-measurement over each still window; error-state feedback
        c.win_u += u3[:2] * dt
        c.win_R += R_mid[:2, :2] * dt
        c.win_w2 += float(w_b @ w_b) * dt
        c.win_t += dt
        if c.win_t >= cfg.still_window - 1e-9:
            if c.win_w2 < cfg.still_max_rate ** 2 * c.win_t:
                self._still_update(c.win_u / c.win_t, c.win_R / c.win_t)
            c.win_u[:] = 0.0
            c.win_R[:] = 0.0
            c.win_w2 = 0.0
            c.win_t = 0.0
        if cfg.feedback_interval > 0:
            c.fb_t += dt
            if c.fb_t >= cfg.feedback_interval - 1e-9:
                self._feedback()
                c.fb_t = 0.0

    def _propagate_cov(self) -> None:
        """Covariances over the time since the last call: F P F^T + Q with the interval's
        mean acceleration, specific force and attitude in the Jacobians."""
        c, cfg = self._c, self.cfg
        dt = c.acc_t
        if dt <= 0.0:
            return
        x = c.x
        ae, an = c.acc[0] / dt, c.acc[1] / dt
        u3, R_m = c.acc_u / dt, c.acc_R / dt
        x[:, _IT] = wrap(x[:, _IT])
        th = x[:, _IT]
        cs, sn = np.cos(th), np.sin(th)
        rot = np.stack([np.stack([cs, -sn], -1), np.stack([sn, cs], -1)], 1)   # (M, 2, 2) Rot2(theta)
        rot_ba = rot @ R_m[:2, :2]
        h2 = 0.5 * dt * dt
        M = x.shape[0]
        F = np.broadcast_to(self._eye, (M, _NX, _NX)).copy()
        F[:, 0, 2] = F[:, 1, 3] = dt
        F[:, 0, 4], F[:, 1, 4] = -h2 * an, h2 * ae               # d accel / d theta = (-a_N, a_E)
        F[:, 2, 4], F[:, 3, 4] = -dt * an, dt * ae
        F[:, 0:2, 5:7], F[:, 2:4, 5:7] = -h2 * rot, -dt * rot    # d accel / d b = -Rot2(theta)
        F[:, 0:2, 7:9], F[:, 2:4, 7:9] = -h2 * rot_ba, -dt * rot_ba
        F[:, 5:7, 9:12] = -dt * (skew(u3) @ R_m)[:2]            # d b / d eps
        F[:, 4, 9:12] = -dt * R_m[2]                             # d theta / d eps
        P = F @ c.P @ F.transpose(0, 2, 1)
        qa = cfg.accel_noise ** 2
        for i, j in ((0, 2), (1, 3)):
            P[:, i, i] += qa * dt ** 3 / 3.0
            P[:, i, j] += qa * h2
            P[:, j, i] += qa * h2
            P[:, j, j] += qa * dt
        P[:, 4, 4] += cfg.yaw_noise ** 2 * dt
        for i, q in ((5, cfg.tilt_walk), (6, cfg.tilt_walk), (7, cfg.accel_bias_walk),
                     (8, cfg.accel_bias_walk), (9, cfg.gyro_bias_walk), (10, cfg.gyro_bias_walk),
                     (11, cfg.gyro_bias_walk)):
            P[:, i, i] += q * q * dt
        c.P = P
        Fv = np.array([[1.0, dt], [0.0, 1.0]])
        c.Pv = Fv @ c.Pv @ Fv.T + cfg.vertical_accel_noise ** 2 * np.array([[dt ** 3 / 3.0, h2], [h2, dt]])
        c.acc[:] = 0.0
        c.acc_u[:] = 0.0
        c.acc_R[:] = 0.0
        c.acc_t = 0.0

    def _still_update(self, u_mean: np.ndarray, Rh_mean: np.ndarray) -> None:
        """If the mixture sees no horizontal acceleration over the window, measure
        "acceleration = 0": the level-frame specific force is tilt error plus bias."""
        c, cfg = self._c, self.cfg
        w = np.exp(c.logw)
        H = np.zeros((2, _NX))
        H[:, 5:7] = np.eye(2)
        H[:, 7:9] = Rh_mean
        nu = u_mean - c.x @ H.T                                     # (M, 2): each model's acceleration
        r = w @ nu
        var = float(w @ np.trace(H @ c.P @ H.T, axis1=1, axis2=2)) / 2.0 + cfg.still_sigma ** 2
        if float(r @ r) >= cfg.still_gate ** 2 * var:
            return
        self._propagate_cov()
        Rm = cfg.still_sigma ** 2 * np.eye(2)
        PHt = c.P @ H.T                                             # (M, 12, 2)
        K = PHt @ np.linalg.inv(H @ PHt + Rm)
        c.x += np.einsum("mij,mj->mi", K, nu)
        IKH = self._eye - K @ H
        P = IKH @ c.P @ IKH.transpose(0, 2, 1) + K @ Rm @ K.transpose(0, 2, 1)
        c.P = 0.5 * (P + P.transpose(0, 2, 1))
        c.n_still += 1

    def _feedback(self) -> None:
        """Move the mixture's tilt and biases into the attitude and the bias corrections
        (error-state reset); each model keeps its difference from the mixture, and its yaw."""
        c = self._c
        w = np.exp(c.logw)
        b, ba, e = w @ c.x[:, _IB], w @ c.x[:, _IA], w @ c.x[:, _IE]
        yaw_before = yaw_of(c.R)
        c.R = exp_so3(np.array([b[1], -b[0], 0.0]) / GRAVITY) @ c.R   # b = g (d_y, -d_x): undo tilt d
        U, _, Vt = np.linalg.svd(c.R)
        c.R = U @ Vt
        c.x[:, _IT] += yaw_before - yaw_of(c.R)
        c.x[:, _IB] -= b
        c.b_a[:2] += ba
        c.x[:, _IA] -= ba
        c.b_g = c.b_g + e
        c.x[:, _IE] -= e

    # ------------------------------------------------------------------ measurement update

    def _apply_fix(self, fix: _Fix) -> None:
        c, cfg = self._c, self.cfg
        self._record(("fix", c.t, fix))
        self._propagate_cov()
        i0 = 0 if fix.kind is MeasurementKind.POSITION else 2
        H_idx = slice(i0, i0 + 2)
        x, P = c.x, c.P
        nu = fix.z[:2] - x[:, H_idx]                                # (M, 2)
        Rm = np.diag(fix.sigma[:2] ** 2)
        S = P[:, H_idx, H_idx] + Rm                                 # (M, 2, 2)
        det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        Si = np.empty_like(S)
        Si[:, 0, 0], Si[:, 1, 1] = S[:, 1, 1] / det, S[:, 0, 0] / det
        Si[:, 0, 1], Si[:, 1, 0] = -S[:, 0, 1] / det, -S[:, 1, 0] / det
        nis = np.einsum("mi,mij,mj->m", nu, Si, nu)
        K = P[:, :, H_idx] @ Si                                     # (M, 12, 2)
        scale = np.minimum(1.0, cfg.innovation_clip / np.sqrt(np.maximum(nis, 1e-300)))
        x += np.einsum("mij,mj->mi", K, nu) * scale[:, None]
        H = np.zeros((2, _NX))
        H[0, i0], H[1, i0 + 1] = 1.0, 1.0
        IKH = self._eye - K @ H
        P = IKH @ P @ IKH.transpose(0, 2, 1) + K @ Rm @ K.transpose(0, 2, 1)
        c.P = 0.5 * (P + P.transpose(0, 2, 1))
        # weights: Gaussian density of each model's innovation, floored, normalised
        logw = c.logw + (-math.log(TWO_PI) - 0.5 * np.log(det) - 0.5 * nis)
        logw -= logw.max()
        logw -= math.log(float(np.exp(logw).sum()))
        floor = math.log(cfg.min_weight)
        if np.any(logw < floor):
            logw = np.maximum(logw, floor)
            logw -= math.log(float(np.exp(logw).sum()))
        c.logw = logw
        # shared vertical channel
        j = 0 if fix.kind is MeasurementKind.POSITION else 1
        s2 = fix.sigma[2] ** 2
        Kv = c.Pv[:, j] / (c.Pv[j, j] + s2)
        c.xv = c.xv + Kv * (fix.z[2] - c.xv[j])
        IKv = np.eye(2)
        IKv[:, j] -= Kv
        c.Pv = IKv @ c.Pv @ IKv.T + s2 * np.outer(Kv, Kv)
        c.n_fixes += 1
