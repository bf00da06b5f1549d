"""Projection, undistortion and pose-Jacobian helpers of the landmark pose solvers.

Poses use GTSAM's right perturbation ``world_T_cam * Exp(xi)`` with the tangent
ordered [rot, trans]; pixels follow OpenCV (radtan k1, k2, p1, p2).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 1e-10)


def _check_intrinsics(K: np.ndarray, dist: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    Km = np.asarray(K, dtype=float)
    ok = Km.shape == (3, 3) and math.isfinite(float(Km.sum()))
    if ok:
        (fx, _, _), (r10, fy, _), (r20, r21, r22) = Km.tolist()
        ok = fx > 0 and fy > 0 and r10 == 0 and r20 == 0 and r21 == 0 and r22 == 1
    if not ok:
        raise ValueError(f"K must be a 3x3 camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                         f"with fx, fy > 0, got {K!r}")
    d = np.zeros(4) if dist is None else np.asarray(dist, dtype=float).reshape(-1)
    if d.shape not in ((4,), (5,)) or not math.isfinite(float(d.sum())):
        raise ValueError(f"dist must be 4 (k1, k2, p1, p2) or 5 (+ k3) finite coefficients, got {dist!r}")
    return Km, d


def undistort_points(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Distorted pixels (N, 2) -> normalised undistorted coordinates (N, 2) (x = X/Z, y = Y/Z)."""
    Km, d = _check_intrinsics(K, dist)
    return _undistort(np.ascontiguousarray(uv, dtype=float).reshape(-1, 2), Km, d)


def _undistort(p: np.ndarray, Km: np.ndarray, d: np.ndarray) -> np.ndarray:
    if not d.any():
        y = (p[:, 1] - Km[1, 2]) / Km[1, 1]
        x = (p[:, 0] - Km[0, 2] - Km[0, 1] * y) / Km[0, 0]
        return np.column_stack([x, y])
    return cv2.undistortPoints(p.reshape(-1, 1, 2), Km, d, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)


def _distort(p_c: np.ndarray, d: np.ndarray):
    """Normalised coordinates and radtan distortion of camera-frame points (N, 3)."""
    z = p_c[:, 2]
    x = p_c[:, 0] / z
    y = p_c[:, 1] / z
    k1, k2, p1, p2 = d.tolist()[:4]
    k3 = float(d[4]) if d.shape[0] > 4 else 0.0
    xx = x * x
    yy = y * y
    xy = x * y
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + (2.0 * p1) * xy + p2 * (r2 + 2.0 * xx)
    yd = y * radial + p1 * (r2 + 2.0 * yy) + (2.0 * p2) * xy
    return x, y, r2, radial, xd, yd


def _pixels(p_c: np.ndarray, Km: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    _, _, _, _, xd, yd = _distort(p_c, d)
    (fx, s, cx), (_, fy, cy), _ = Km.tolist()
    return fx * xd + s * yd + cx, fy * yd + cy


def project_points(cam_T_world: np.ndarray, world_pts: np.ndarray, K: np.ndarray,
                   dist: np.ndarray | None) -> np.ndarray:
    """Pixels (N, 2) of world points (N, 3) seen by a camera at ``inv(cam_T_world)``.

    The OpenCV radtan model (same as ``cv2.projectPoints``); points behind the
    camera are projected anyway (callers check depth).
    """
    Km, d = _check_intrinsics(K, dist)
    T = np.asarray(cam_T_world, dtype=float)
    p_c = np.asarray(world_pts, dtype=float).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    return np.column_stack(_pixels(p_c, Km, d))


def projection_jacobian(p_cam: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """d(pixel)/d(camera-frame point): (N, 2, 3) for points ``p_cam`` (N, 3), radtan model."""
    Km, d = _check_intrinsics(K, dist)
    ju, jv = _projection_rows(np.asarray(p_cam, dtype=float).reshape(-1, 3), Km, d)
    return np.stack([ju, jv], axis=1)


def _projection_rows(p_c: np.ndarray, Km: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows du/dp_c and dv/dp_c, each (N, 3)."""
    m11, m12, m21, m22, x, y = _projection_terms(p_c, Km, d)
    ju = np.column_stack([m11, m12, -(m11 * x + m12 * y)])
    jv = np.column_stack([m21, m22, -(m21 * x + m22 * y)])
    return ju, jv


def _projection_terms(p_c: np.ndarray, Km: np.ndarray, d: np.ndarray):
    """``M = K[:2, :2] d[xd, yd]/d[x, y] / z`` entries (each (N,)) and x, y: then
    d pixel / d p_c = M [[1, 0, -x], [0, 1, -y]]."""
    x, y, r2, radial, _, _ = _distort(p_c, d)
    k1, k2, p1, p2 = d.tolist()[:4]
    k3 = float(d[4]) if d.shape[0] > 4 else 0.0
    drad2 = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))   # 2 d(radial)/d(r2)
    cross = x * y * drad2 + 2.0 * (p1 * x + p2 * y)      # dxd/dy = dyd/dx
    dxd_dx = radial + x * x * drad2 + 2.0 * p1 * y + 6.0 * p2 * x
    dyd_dy = radial + y * y * drad2 + 6.0 * p1 * y + 2.0 * p2 * x
    (fx, s, _), (_, fy, _), _ = Km.tolist()
    inv_z = 1.0 / p_c[:, 2]
    m11 = (fx * dxd_dx + s * cross) * inv_z
    m12 = (fx * cross + s * dyd_dy) * inv_z
    m21 = (fy * cross) * inv_z
    m22 = (fy * dyd_dy) * inv_z
    return m11, m12, m21, m22, x, y


def _skew(v: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) cross-product matrix."""
    x, y, z = np.asarray(v, dtype=float).reshape(3).tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _reprojection_jacobian(world_T_cam: np.ndarray, world_pts: np.ndarray, Km: np.ndarray,
                           d: np.ndarray) -> np.ndarray:
    T = np.asarray(world_T_cam, dtype=float)
    R = T[:3, :3]
    p_c = (np.asarray(world_pts, dtype=float).reshape(-1, 3) - T[:3, 3]) @ R
    m11, m12, m21, m22, x, y = _projection_terms(p_c, Km, d)
    z = p_c[:, 2]
    # Right perturbation: p_c -> p_c + [p_c]x omega - nu. For a row r = (r0, r1, r2) of
    # d pixel/d p_c, d/d omega = r x p_c = z (r1 - r2 y, r2 x - r0, r0 y - r1 x) and with
    # r = (m_1, m_2, -(m_1 x + m_2 y)): r2 = -(m_1 x + m_2 y).
    J = np.empty((p_c.shape[0], 2, 6))
    for row, (ma, mb) in enumerate(((m11, m12), (m21, m22))):
        r2 = -(ma * x + mb * y)
        J[:, row, 0] = z * (mb - r2 * y)
        J[:, row, 1] = z * (r2 * x - ma)
        J[:, row, 2] = z * (ma * y - mb * x)
        J[:, row, 3] = -ma
        J[:, row, 4] = -mb
        J[:, row, 5] = -r2
    return J.reshape(-1, 6)


def reprojection_jacobian(world_T_cam: np.ndarray, world_pts: np.ndarray, K: np.ndarray,
                          dist: np.ndarray | None) -> np.ndarray:
    """(2N, 6) Jacobian of the pixels w.r.t. ``xi`` in ``world_T_cam * Exp(xi)``, xi = [rot, trans].

    Rows are u0, v0, u1, v1, ...; with the right perturbation a camera-frame point
    moves as ``p_c -> p_c + [p_c]x omega - nu`` to first order.
    """
    Km, d = _check_intrinsics(K, dist)
    return _reprojection_jacobian(world_T_cam, world_pts, Km, d)


def pose_covariance(world_T_cam: np.ndarray, world_pts: np.ndarray, K: np.ndarray,
                    dist: np.ndarray | None, sigma_px: float) -> np.ndarray:
    """``sigma^2 (J^T J)^-1``: covariance of ``xi`` in ``world_T_cam * Exp(xi)`` [rot rad, trans m].

    Args:
        world_T_cam: (4, 4) camera pose in the world.
        world_pts: (N, 3) world points used by the solve.
        K, dist: intrinsics (3x3 [px]; radtan k1, k2, p1, p2).
        sigma_px: standard deviation of each pixel coordinate [px].

    Raises:
        ValueError: if the points do not determine the pose (J^T J singular).
    """
    Km, d = _check_intrinsics(K, dist)
    return _pose_covariance(world_T_cam, world_pts, Km, d, sigma_px)


def _pose_covariance(world_T_cam, world_pts, Km, d, sigma_px: float) -> np.ndarray:
    if not (math.isfinite(sigma_px) and sigma_px > 0):
        raise ValueError(f"sigma_px must be positive, got {sigma_px!r}")
    J = _reprojection_jacobian(world_T_cam, world_pts, Km, d)
    H = J.T @ J
    # Scale-free singularity test: rotation and translation have different units.
    sc = 1.0 / np.sqrt(np.maximum(np.diag(H), 1e-300))
    Hn = H * sc[:, None] * sc[None, :]
    try:
        L = np.linalg.cholesky(Hn)
    except np.linalg.LinAlgError:
        raise ValueError("the points do not determine the pose (singular information matrix)") from None
    if not float(np.diag(L).min()) > 1e-7:
        raise ValueError("the points do not determine the pose (singular information matrix)")
    Li = np.linalg.inv(L)
    cov = (sigma_px * sigma_px) * (Li.T @ Li) * sc[:, None] * sc[None, :]
    return 0.5 * (cov + cov.T)


# --------------------------------------------------------------------------- measurement


def adjoint(T: np.ndarray) -> np.ndarray:
    """(6, 6) adjoint of a rigid transform in GTSAM Pose3 tangent order [rot, trans]."""
    R = T[:3, :3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = _skew(T[:3, 3]) @ R
    return Ad
