"""Nadir-camera ground-plane geometry and tracking helpers shared by SatLoc Layers 2 and 3.

Frames: world ENU [m]; body FLU; camera OpenCV (x right, y down, z along the
optical axis). ``world_R_cam`` rotates camera vectors into the world frame.
The ground is the horizontal plane ``U = u_cam - height`` below the camera
(``height`` > 0: the camera's height above the ground [m], from the barometer).

The *virtual nadir view* is a camera at the same centre looking straight down,
north up: its axes in the world are x = East, y = South, z = Down
(:data:`WORLD_R_VNADIR`). A ray of the real camera is rotated into it and
divided by its z: ``m = (x/z, y/z)`` (dimensionless). A ground point seen along
``m`` lies at the horizontal offset ``(E, N) = height * (m_x, -m_y)`` from the
camera's nadir point (:func:`vnadir_to_ground`). Two virtual nadir views of the
same plane differ only by a scale and a translation (no rotation, no
perspective), which is what Layers 2 and 3 exploit.

Pixel convention: OpenCV (the centre of pixel (0, 0) is at (0, 0)). ``dist``
is radtan ``(k1, k2, p1, p2)`` in OpenCV order.
"""

from __future__ import annotations

from enum import Enum

import cv2
import numpy as np

#: body_R_cam of the nadir camera: camera z = body -z (down), image x = body -y
#: (right), image y (down) = body -x, so the image top points body-forward.
NADIR_BODY_R_CAM = np.array([[0.0, -1.0, 0.0],
                             [-1.0, 0.0, 0.0],
                             [0.0, 0.0, -1.0]])
NADIR_BODY_R_CAM.setflags(write=False)

#: world_R_vnadir: axes of the north-up virtual nadir camera in world ENU.
WORLD_R_VNADIR = np.array([[1.0, 0.0, 0.0],
                           [0.0, -1.0, 0.0],
                           [0.0, 0.0, -1.0]])
WORLD_R_VNADIR.setflags(write=False)

#: A ray must point at least this far below the horizon (z component in the
#: virtual nadir frame, unit ray) to meet the ground.
_MIN_DOWN = 0.05


def focal_px(K: np.ndarray) -> float:
    """Mean focal length sqrt(fx * fy) [px] of a 3x3 camera matrix."""
    K = np.asarray(K, float)
    return float(np.sqrt(K[0, 0] * K[1, 1]))


def ground_sampling_distance(K: np.ndarray, height_m: float) -> float:
    """Ground sampling distance at the image centre of a nadir view [m/px]."""
    return float(height_m) / focal_px(K)


def undistort_normalized(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Pixels -> normalised image coordinates (x/z, y/z) with distortion removed.

    Args:
        uv: (N, 2) pixel coordinates [px].
        K: 3x3 camera matrix.
        dist: radtan (k1, k2, p1, p2) or None for none.

    Returns:
        (N, 2) normalised coordinates (dimensionless).
    """
    uv = np.asarray(uv, np.float64).reshape(-1, 1, 2)
    if uv.shape[0] == 0:
        return np.zeros((0, 2))
    K = np.asarray(K, np.float64)
    d = np.zeros(4) if dist is None else np.asarray(dist, np.float64).reshape(-1)
    if not np.any(d):
        xy = uv.reshape(-1, 2)
        return np.column_stack([(xy[:, 0] - K[0, 2]) / K[0, 0] - K[0, 1] * (xy[:, 1] - K[1, 2]) / (K[0, 0] * K[1, 1]),
                                (xy[:, 1] - K[1, 2]) / K[1, 1]])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10)
    return cv2.undistortPoints(uv, K, d, None, None, None, crit).reshape(-1, 2)


def distort_project(rays_cam: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Camera-frame rays (N, 3) with z > 0 -> distorted pixel coordinates (N, 2)."""
    r = np.asarray(rays_cam, np.float64).reshape(-1, 3)
    if r.shape[0] == 0:
        return np.zeros((0, 2))
    d = np.zeros(4) if dist is None else np.asarray(dist, np.float64).reshape(-1)
    uv, _ = cv2.projectPoints(r.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(K, np.float64), d)
    return uv.reshape(-1, 2)


def normalized_to_vnadir(xn: np.ndarray, world_R_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotate normalised rays of a camera into the north-up virtual nadir view.

    Args:
        xn: (N, 2) normalised image coordinates of the real camera.
        world_R_cam: 3x3 attitude of the real camera.

    Returns:
        ``(m, ok)``: (N, 2) virtual nadir coordinates and an (N,) bool mask of
        the rays that point below the horizon (others are set to NaN).
    """
    xn = np.asarray(xn, np.float64).reshape(-1, 2)
    vn_R_cam = WORLD_R_VNADIR.T @ np.asarray(world_R_cam, np.float64)
    rays = xn @ vn_R_cam[:, :2].T + vn_R_cam[:, 2]
    norm = np.linalg.norm(rays, axis=1)
    ok = rays[:, 2] > _MIN_DOWN * np.maximum(norm, 1e-300)
    m = np.full((xn.shape[0], 2), np.nan)
    m[ok] = rays[ok, :2] / rays[ok, 2:3]
    return m, ok


def vnadir_to_normalized(m: np.ndarray, world_R_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`normalized_to_vnadir`: virtual nadir coords -> rays of the real camera.

    Returns:
        ``(rays_cam, ok)``: (N, 3) camera-frame rays and the mask of rays in
        front of the real camera (z > 0).
    """
    m = np.asarray(m, np.float64).reshape(-1, 2)
    cam_R_vn = np.asarray(world_R_cam, np.float64).T @ WORLD_R_VNADIR
    rays = m @ cam_R_vn[:, :2].T + cam_R_vn[:, 2]
    return rays, rays[:, 2] > 1e-9


def vnadir_to_ground(m: np.ndarray, height_m: float | np.ndarray) -> np.ndarray:
    """Virtual nadir coordinates -> horizontal ground offset (E, N) from the nadir point [m]."""
    m = np.asarray(m, np.float64).reshape(-1, 2)
    h = np.asarray(height_m, np.float64).reshape(-1, 1)
    return h * np.column_stack([m[:, 0], -m[:, 1]])


def ground_to_vnadir(g_en: np.ndarray, height_m: float | np.ndarray) -> np.ndarray:
    """Horizontal ground offset (E, N) from the nadir point [m] -> virtual nadir coordinates."""
    g = np.asarray(g_en, np.float64).reshape(-1, 2)
    h = np.asarray(height_m, np.float64).reshape(-1, 1)
    return np.column_stack([g[:, 0], -g[:, 1]]) / h


def pixel_to_ground(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None, world_R_cam: np.ndarray,
                    height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Intersect pixel rays with the ground plane ``height_m`` below the camera.

    Args:
        uv: (N, 2) distorted pixel coordinates [px].
        K, dist: intrinsics (radtan distortion, OpenCV order).
        world_R_cam: 3x3 camera attitude.
        height_m: camera height above the ground [m], > 0.

    Returns:
        ``(g, ok)``: (N, 2) ground points as (E, N) offsets from the camera's
        nadir point [m] (NaN where the ray misses the ground) and the mask.
    """
    m, ok = normalized_to_vnadir(undistort_normalized(uv, K, dist), world_R_cam)
    return vnadir_to_ground(m, height_m), ok


def ground_to_image_homography(K: np.ndarray, world_R_cam: np.ndarray, cam_en: np.ndarray,
                               height_m: float) -> np.ndarray:
    """Homography from ground coordinates (E, N, 1) to undistorted pixels (u, v, 1).

    The camera centre is at horizontal position ``cam_en`` (E, N) [m] and
    ``height_m`` above the ground plane; the ground point (E, N) is the world
    point (E, N, u_cam - height_m). ``H = K cam_R_world [e1, e2, -c]`` with
    ``c = (E_cam, N_cam, height_m)`` in a frame whose origin is on the ground.

    Returns:
        3x3 homography (defined up to scale; not normalised).
    """
    c = np.array([float(cam_en[0]), float(cam_en[1]), float(height_m)])
    cam_R_world = np.asarray(world_R_cam, np.float64).T
    M = np.column_stack([cam_R_world[:, 0], cam_R_world[:, 1], -cam_R_world @ c])
    return np.asarray(K, np.float64) @ M


def vnadir_pixels(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None,
                  world_R_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distorted pixels -> virtual-nadir pixels ``f * m`` and the below-horizon mask."""
    m, ok = normalized_to_vnadir(undistort_normalized(uv, K, dist), world_R_cam)
    return focal_px(K) * m, ok


def predict_pixels(uv_from: np.ndarray, K: np.ndarray, dist: np.ndarray | None, world_R_from: np.ndarray,
                   world_R_to: np.ndarray, h_from: float, h_to: float, d_en: np.ndarray) -> np.ndarray:
    """Where ground points seen at ``uv_from`` appear after the camera moved by ``d_en`` (E, N) [m].

    Returns (N, 2) float32 pixel predictions (the input position where a ray misses).
    """
    m1, ok1 = normalized_to_vnadir(undistort_normalized(uv_from, K, dist), world_R_from)
    g = vnadir_to_ground(np.where(ok1[:, None], m1, 0.0), h_from) - np.asarray(d_en, float).reshape(1, 2)
    rays, ok2 = vnadir_to_normalized(ground_to_vnadir(g, h_to), world_R_to)
    ok = ok1 & ok2
    out = np.asarray(uv_from, np.float64).reshape(-1, 2).copy()
    if np.any(ok):
        out[ok] = distort_project(rays[ok], K, dist)
    return out.astype(np.float32)


def relative_rotation(world_R_cam_from: np.ndarray, world_R_cam_to: np.ndarray) -> np.ndarray:
    """``from_R_to``: attitude of the later camera expressed in the earlier camera frame."""
    return np.asarray(world_R_cam_from, np.float64).T @ np.asarray(world_R_cam_to, np.float64)


def body_to_cam_rotation(from_R_to_body: np.ndarray, body_R_cam: np.ndarray = NADIR_BODY_R_CAM) -> np.ndarray:
    """Convert a body relative rotation (e.g. gyro-integrated) into the camera frame.

    ``cam1_R_cam2 = cam_R_body @ body1_R_body2 @ body_R_cam`` for a rigidly
    mounted camera.
    """
    bRc = np.asarray(body_R_cam, np.float64)
    return bRc.T @ np.asarray(from_R_to_body, np.float64) @ bRc


def lever_arm_shift(world_R_cam_from: np.ndarray, world_R_cam_to: np.ndarray,
                    body_R_cam: np.ndarray, cam_in_body: np.ndarray) -> np.ndarray:
    """Camera minus body displacement caused by rotating a lever arm [m], world (3,).

    With the camera centre at ``cam_in_body`` in the body frame,
    ``p_cam = p_body + world_R_body r``, so
    ``d_body = d_cam - (world_R_body(to) - world_R_body(from)) r``; this
    returns the subtracted term.
    """
    bRc = np.asarray(body_R_cam, np.float64)
    r = np.asarray(cam_in_body, np.float64).reshape(3)
    wRb1 = np.asarray(world_R_cam_from, np.float64) @ bRc.T
    wRb2 = np.asarray(world_R_cam_to, np.float64) @ bRc.T
    return (wRb2 - wRb1) @ r


def is_rotation(R: np.ndarray, tol: float = 1e-6) -> bool:
    """True if ``R`` is a finite 3x3 rotation matrix (orthonormal, det +1)."""
    try:
        R = np.asarray(R, np.float64)
    except (TypeError, ValueError):
        return False
    return bool(R.shape == (3, 3) and np.all(np.isfinite(R))
                and np.allclose(R.T @ R, np.eye(3), atol=tol) and np.linalg.det(R) > 0)


def grid_occupancy(uv: np.ndarray, width: int, height: int, k: int) -> float:
    """Share of the cells of a k x k grid over the image that hold at least one point."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    if not np.any(inside) or k < 1:
        return 0.0
    cx = np.minimum((uv[inside, 0] * k / width).astype(int), k - 1)
    cy = np.minimum((uv[inside, 1] * k / height).astype(int), k - 1)
    return float(np.unique(cy * k + cx).size) / float(k * k)


class RejectReason(Enum):
    """Why a SatLoc Layer 2 / 3 step produced no measurement."""

    FIRST_FRAME = "first frame: no reference frame yet"
    BAD_INPUT = "invalid time, attitude or height"
    TIME_GAP = "time step not positive or longer than the configured maximum"
    TEXTURELESS = "too few corners in the reference frame (no texture)"
    TOO_FEW_TRACKS = "too few features survived tracking / matching"
    DEGENERATE_MODEL = "robust fit failed or is geometrically implausible"
    LOW_CONFIDENCE = "confidence below the configured minimum"


def track_forward_backward(img_from: np.ndarray, img_to: np.ndarray, p_from: np.ndarray, p_to_guess: np.ndarray | None,
                           win: int, levels: int, iters: int = 20, eps: float = 0.03
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pyramidal Lucas-Kanade from one frame to the next and back again.

    Args:
        img_from, img_to: grey uint8 frames (OpenCV 5.1's Python binding takes no prebuilt pyramids).
        p_from: (N, 2) float32 points in the earlier frame [px].
        p_to_guess: (N, 2) predicted positions in the later frame (None: no motion).
            The backward pass starts from the mirrored guess
            ``p_to + (p_from - p_to_guess)``.
        win, levels: LK window [px] and pyramid levels.

    Returns:
        ``(p_to, fb_err, ok)``: tracked points (N, 2), forward-backward error
        ``|p_from - back(forward(p_from))|`` [px] (inf where a pass failed) and
        the mask of points whose both passes succeeded.
    """
    p0 = np.ascontiguousarray(p_from, np.float32).reshape(-1, 1, 2)
    n = p0.shape[0]
    if n == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0), np.zeros(0, bool)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iters, eps)
    flags = 0
    if p_to_guess is not None:
        guess = np.ascontiguousarray(p_to_guess, np.float32).reshape(-1, 1, 2)
        p1 = guess.copy()
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW
    else:
        guess = p0
        p1 = p0.copy()
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(img_from, img_to, p0, p1, winSize=(win, win), maxLevel=levels,
                                          criteria=crit, flags=flags)
    back = (p1 + (p0 - guess)).astype(np.float32)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(img_to, img_from, p1, back, winSize=(win, win), maxLevel=levels,
                                            criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1)
    err = np.linalg.norm((back - p0).reshape(-1, 2), axis=1).astype(np.float64)
    err[~ok | ~np.isfinite(err)] = np.inf
    ok &= np.isfinite(err)
    return p1.reshape(-1, 2), err, ok


def sample_patches(gray: np.ndarray, pts: np.ndarray, size: int) -> np.ndarray:
    """Bilinear ``size x size`` patches centred on subpixel points.

    Args:
        gray: (H, W) uint8 image.
        pts: (N, 2) centres [px].
        size: patch side [px] (odd).

    Returns:
        (N, size * size) float32 intensities in [0, 1]; pixels outside the
        image replicate the border.
    """
    p = np.asarray(pts, np.float32).reshape(-1, 2)
    r = (size - 1) / 2.0
    off = np.arange(size, dtype=np.float32) - r
    ox, oy = np.meshgrid(off, off)
    mx = (p[:, 0:1] + ox.reshape(1, -1)).astype(np.float32)
    my = (p[:, 1:2] + oy.reshape(1, -1)).astype(np.float32)
    if p.shape[0] == 0:
        return np.zeros((0, size * size), np.float32)
    out = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.astype(np.float32) / 255.0


def patch_similarity(gray_from: np.ndarray, p_from: np.ndarray, gray_to: np.ndarray, p_to: np.ndarray,
                     size: int) -> tuple[np.ndarray, np.ndarray]:
    """Photometric agreement of tracked patches.

    Returns:
        ``(ssd, ncc)``: per point, the sum of squared differences divided by the
        patch area (intensities in [0, 1], i.e. the mean squared difference) and
        the normalised cross-correlation in [-1, 1] (0 where a patch is flat).
    """
    a = sample_patches(gray_from, p_from, size).astype(np.float64)
    b = sample_patches(gray_to, p_to, size).astype(np.float64)
    ssd = np.mean((a - b) ** 2, axis=1).astype(np.float64)
    a0 = a - a.mean(axis=1, keepdims=True)
    b0 = b - b.mean(axis=1, keepdims=True)
    den = np.sqrt(np.sum(a0 * a0, axis=1) * np.sum(b0 * b0, axis=1))
    ncc = np.where(den > 1e-12, np.sum(a0 * b0, axis=1) / np.maximum(den, 1e-12), 0.0)
    return ssd, ncc


def repredict_previous(prev_frame, world_R_cam_prev: np.ndarray | None, height_prev_m: float | None) -> None:
    """Replace a stored previous frame's attitude and height by values re-predicted from the
    *current* estimate (None or invalid values keep the stored ones).

    An estimator in the loop updates between frames; comparing the new frame with the
    attitude stored at the previous one would turn each update's attitude change into a
    false motion (height x angle). ``prev_frame`` needs ``world_R_cam`` and ``height``.
    """
    if world_R_cam_prev is not None and is_rotation(world_R_cam_prev, 1e-5):
        prev_frame.world_R_cam = np.asarray(world_R_cam_prev, np.float64)
    if height_prev_m is not None and np.isfinite(height_prev_m) and height_prev_m > 0:
        prev_frame.height = float(height_prev_m)
