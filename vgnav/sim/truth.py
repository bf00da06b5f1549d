"""Ground-truth motion of a simulated multicopter: a smooth, exactly differentiable trajectory.

:class:`TruthTrajectory` is the single source of truth that every simulated
sensor samples (IMU, barometer, fixes now; cameras later). Position is a quintic
(k=5) interpolating B-spline in the world ENU frame, so position, velocity,
acceleration and jerk are analytic spline derivatives. Attitude follows the
multicopter / coordinated-turn rule: the body z-axis (FLU "up") points along the
specific force ``a_W - g_W`` (the thrust direction), and the body x-axis points
toward the yaw heading, projected orthogonally onto the plane normal to z. Yaw is
its own quintic spline (unwrapped, radians, ENU: 0 = east, counter-clockwise
positive). The body angular rate is computed analytically from the jerk and the
yaw rate, so an IMU built from :meth:`TruthTrajectory.sample` is exact to
rounding.

Time inside this module is float seconds since the start of the flight
(``t = 0`` is the first IMU sample); the simulator maps it to int64 ns stamps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline
from scipy.spatial.transform import Rotation

from vgnav.trajectory import Trajectory, xyzw_to_wxyz

GRAVITY = 9.80665
"""Standard gravity [m/s^2] (also gtsam's ``MakeSharedU(9.80665)``)."""

G_W = np.array([0.0, 0.0, -GRAVITY])
"""Gravity vector in the world ENU frame [m/s^2]."""

__all__ = ["GRAVITY", "G_W", "TruthSample", "TruthTrajectory"]


@dataclass(frozen=True)
class TruthSample:
    """The true state at N times (all arrays share the leading dimension N).

    Attributes:
        t: (N,) times [s] since the flight start.
        p_W: (N, 3) body position in world ENU [m].
        v_W: (N, 3) body velocity in world [m/s].
        a_W: (N, 3) body acceleration in world [m/s^2] (kinematic, gravity not included).
        jerk_W: (N, 3) d(a_W)/dt [m/s^3].
        world_R_body: (N, 3, 3) rotation matrices taking body (FLU) vectors to world (ENU).
        omega_B: (N, 3) angular rate of the body w.r.t. the world, in body axes [rad/s].
        specific_force_B: (N, 3) ``world_R_body^T (a_W - g_W)`` [m/s^2] (what an ideal
            accelerometer reads: +9.80665 on body z at rest).
        yaw: (N,) yaw heading [rad], ENU (0 = east, CCW positive), unwrapped.
    """

    t: np.ndarray
    p_W: np.ndarray
    v_W: np.ndarray
    a_W: np.ndarray
    jerk_W: np.ndarray
    world_R_body: np.ndarray
    omega_B: np.ndarray
    specific_force_B: np.ndarray
    yaw: np.ndarray

    @property
    def q_wxyz(self) -> np.ndarray:
        """(N, 4) world_R_body as unit quaternions, scalar first (w >= 0)."""
        q = xyzw_to_wxyz(Rotation.from_matrix(self.world_R_body).as_quat())
        return np.where(q[:, :1] < 0.0, -q, q)

    def __len__(self) -> int:
        return int(self.t.shape[0])


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (N, 3) arrays, keeping a trailing axis: (N, 1)."""
    return np.einsum("ij,ij->i", a, b)[:, None]


@dataclass(frozen=True)
class TruthTrajectory:
    """A smooth multicopter trajectory on ``[0, duration]`` seconds.

    Build it with :meth:`from_samples`. Querying outside ``[0, duration]`` raises.

    Attributes:
        position: vector-valued quintic B-spline p_W(t) [m] (world ENU).
        yaw_spline: scalar quintic B-spline yaw(t) [rad] (ENU, unwrapped).
        duration: length of the valid time span [s].
    """

    position: BSpline
    yaw_spline: BSpline
    duration: float

    @classmethod
    def from_samples(cls, t: np.ndarray, p_W: np.ndarray, yaw: np.ndarray,
                     duration: float | None = None) -> "TruthTrajectory":
        """Interpolate dense kinematic samples with quintic B-splines.

        Args:
            t: (M,) strictly increasing sample times [s], ``t[0] == 0``. Use a dense
                grid (e.g. every 0.05 s) of a smooth (C^3 or better) design so the
                interpolant does not ring.
            p_W: (M, 3) positions in world ENU [m].
            yaw: (M,) yaw heading [rad], ENU, continuous (unwrapped).
            duration: valid span [s] (default ``t[-1]``); must be ``<= t[-1]``.

        Raises:
            ValueError: on inconsistent shapes, non-increasing times or too few samples.
        """
        t = np.asarray(t, dtype=float).reshape(-1)
        p = np.asarray(p_W, dtype=float).reshape(t.shape[0], 3)
        y = np.asarray(yaw, dtype=float).reshape(t.shape[0])
        if t.shape[0] < 8:
            raise ValueError("need at least 8 samples for a quintic spline")
        if np.any(np.diff(t) <= 0.0) or abs(t[0]) > 1e-12:
            raise ValueError("sample times must start at 0 and increase strictly")
        if np.any(np.abs(np.diff(y)) > np.pi / 2):
            raise ValueError("yaw samples must be unwrapped (jumps > 90 deg between samples)")
        span = float(t[-1]) if duration is None else float(duration)
        if not 0.0 < span <= t[-1] + 1e-9:
            raise ValueError(f"duration {span} outside the sampled span [0, {t[-1]}]")
        return cls(position=make_interp_spline(t, p, k=5, axis=0),
                   yaw_spline=make_interp_spline(t, y, k=5),
                   duration=span)

    def sample(self, t: np.ndarray) -> TruthSample:
        """The exact state at times ``t`` [s] (vectorised).

        Raises:
            ValueError: if a time lies outside ``[0, duration]``.
        """
        tq = np.atleast_1d(np.asarray(t, dtype=float))
        if tq.ndim != 1:
            raise ValueError("t must be a scalar or a 1-D array")
        if tq.size and (tq.min() < -1e-9 or tq.max() > self.duration + 1e-9):
            raise ValueError(f"query times must lie in [0, {self.duration}] s")
        spl = self.position
        p = spl(tq)
        v = spl(tq, 1)
        a = spl(tq, 2)
        j = spl(tq, 3)
        psi = self.yaw_spline(tq)
        psi_dot = self.yaw_spline(tq, 1)

        # Body z along the specific force (thrust direction) and its derivative.
        f = a - G_W
        nf = np.linalg.norm(f, axis=1)[:, None]
        if np.any(nf < 1e-3):
            raise ValueError("specific force vanishes (free fall): attitude undefined")
        z = f / nf
        z_dot = (j - z * _rowdot(z, j)) / nf
        # Body x: heading projected onto the plane normal to z.
        c, s = np.cos(psi), np.sin(psi)
        zeros = np.zeros_like(psi)
        h = np.column_stack([c, s, zeros])
        h_dot = psi_dot[:, None] * np.column_stack([-s, c, zeros])
        hz = _rowdot(h, z)
        u = h - hz * z
        nu = np.linalg.norm(u, axis=1)[:, None]
        if np.any(nu < 1e-3):
            raise ValueError("thrust axis parallel to the heading: attitude undefined")
        x = u / nu
        u_dot = h_dot - (_rowdot(h_dot, z) + _rowdot(h, z_dot)) * z - hz * z_dot
        x_dot = (u_dot - x * _rowdot(x, u_dot)) / nu
        y = np.cross(z, x)
        y_dot = np.cross(z_dot, x) + np.cross(z, x_dot)

        R = np.stack([x, y, z], axis=2)  # columns = body axes in world
        # R_dot = R [omega_B]x  =>  [omega_B]x = R^T R_dot.
        omega = np.column_stack([_rowdot(z, y_dot)[:, 0],
                                 _rowdot(x, z_dot)[:, 0],
                                 _rowdot(y, x_dot)[:, 0]])
        f_B = np.einsum("nji,nj->ni", R, f)
        return TruthSample(t=tq, p_W=p, v_W=v, a_W=a, jerk_W=j, world_R_body=R,
                           omega_B=omega, specific_force_B=f_B, yaw=psi)

    def to_trajectory(self, t: np.ndarray) -> Trajectory:
        """Poses (and velocities) at times ``t`` [s] as a :class:`vgnav.trajectory.Trajectory`."""
        s = self.sample(t)
        return Trajectory(t=s.t, p=s.p_W, q_wxyz=s.q_wxyz, v=s.v_W)
