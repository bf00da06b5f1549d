"""A timed sequence of body poses in the world frame.

``Trajectory`` is the common currency between the simulator, the flight reader,
the estimators, the metrics and the viewers. Poses are ``world_T_body``:
``p`` is the body origin in world ENU (m) and ``q_wxyz`` rotates body vectors
into the world frame (Hamilton, scalar first).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def wxyz_to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Reorder quaternions from scalar-first (wxyz) to scalar-last (xyzw)."""
    q = np.asarray(q_wxyz, dtype=float)
    return q[..., [1, 2, 3, 0]]


def xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    """Reorder quaternions from scalar-last (xyzw) to scalar-first (wxyz)."""
    q = np.asarray(q_xyzw, dtype=float)
    return q[..., [3, 0, 1, 2]]


def rotation_from_wxyz(q_wxyz: np.ndarray) -> Rotation:
    """scipy Rotation from scalar-first quaternions (normalised on the way)."""
    return Rotation.from_quat(wxyz_to_xyzw(q_wxyz))


@dataclass(frozen=True)
class Trajectory:
    """Timed body poses ``world_T_body`` with optional velocity and covariance.

    Attributes:
        t: (N,) strictly increasing times [s].
        p: (N, 3) body position in the world ENU frame [m].
        q_wxyz: (N, 4) unit quaternions world_R_body, scalar first.
        v: optional (N, 3) body velocity in the world frame [m/s].
        cov_p: optional (N, 3, 3) position covariance in the world frame [m^2].
    """

    t: np.ndarray
    p: np.ndarray
    q_wxyz: np.ndarray
    v: np.ndarray | None = None
    cov_p: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float).reshape(-1)
        n = t.shape[0]
        p = np.asarray(self.p, dtype=float).reshape(n, 3)
        q = np.asarray(self.q_wxyz, dtype=float).reshape(n, 4)
        if n and not np.all(np.isfinite(t)):
            raise ValueError("trajectory times must be finite")
        if n > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("trajectory times must be strictly increasing")
        norms = np.linalg.norm(q, axis=1)
        if n and np.any(np.abs(norms - 1.0) > 1e-3):
            raise ValueError("trajectory quaternions must be unit length")
        q = q / norms[:, None] if n else q
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "q_wxyz", q)
        if self.v is not None:
            object.__setattr__(self, "v", np.asarray(self.v, dtype=float).reshape(n, 3))
        if self.cov_p is not None:
            object.__setattr__(self, "cov_p", np.asarray(self.cov_p, dtype=float).reshape(n, 3, 3))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def rotations(self) -> Rotation:
        """world_R_body as a scipy Rotation stack."""
        return rotation_from_wxyz(self.q_wxyz)

    def select(self, mask_or_index: np.ndarray) -> "Trajectory":
        """Subset by boolean mask or index array (keeps optional fields)."""
        idx = np.asarray(mask_or_index)
        return Trajectory(
            t=self.t[idx], p=self.p[idx], q_wxyz=self.q_wxyz[idx],
            v=None if self.v is None else self.v[idx],
            cov_p=None if self.cov_p is None else self.cov_p[idx],
        )

    def interpolate(self, t_query: np.ndarray) -> "Trajectory":
        """Poses at ``t_query`` (which must lie inside [t[0], t[-1]]).

        Position and velocity are interpolated linearly, attitude by slerp.
        Covariances are not interpolated (dropped).

        Raises:
            ValueError: if a query time lies outside the trajectory.
        """
        tq = np.asarray(t_query, dtype=float).reshape(-1)
        if len(self) == 0:
            raise ValueError("cannot interpolate an empty trajectory")
        if tq.size and (tq.min() < self.t[0] - 1e-12 or tq.max() > self.t[-1] + 1e-12):
            raise ValueError("query times outside the trajectory's time span")
        tq_c = np.clip(tq, self.t[0], self.t[-1])
        p = np.column_stack([np.interp(tq_c, self.t, self.p[:, i]) for i in range(3)])
        v = None
        if self.v is not None:
            v = np.column_stack([np.interp(tq_c, self.t, self.v[:, i]) for i in range(3)])
        if len(self) == 1:
            q = np.repeat(self.q_wxyz, tq.size, axis=0)
        else:
            q = xyzw_to_wxyz(Slerp(self.t, self.rotations)(tq_c).as_quat())
        return Trajectory(t=tq, p=p, q_wxyz=q, v=v)
