"""Synthetic nadir frames for the SatLoc Layer 2 / 3 tests (test helper, not a test module).

A random grey texture (blobs, lines, rectangles on a smooth background) lies on
the ground plane; a frame is rendered by sampling it through the exact
ground-plane homography of a known camera pose
(:func:`vgnav.satloc.nadir.ground_to_image_homography`, checked against
closed-form projection in tests/test_satloc_nadir.py). Distortion is applied
by undistorting every output pixel with OpenCV before the homography.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from vgnav.satloc.nadir import NADIR_BODY_R_CAM, ground_to_image_homography


@dataclass(frozen=True)
class Texture:
    """Grey raster on the ground: pixel (c, r) centre at (e0 + c*gsd, n0 - r*gsd) [m]."""

    image: np.ndarray
    e0: float
    n0: float
    gsd: float


def random_texture(rng: np.random.Generator, size_px: int = 2400, gsd: float = 0.15) -> Texture:
    """Random blobs, lines and rectangles over a smooth background, centred on (0, 0)."""
    low = rng.normal(0.0, 1.0, (size_px // 32 + 2, size_px // 32 + 2)).astype(np.float32)
    img = cv2.resize(low, (size_px, size_px), interpolation=cv2.INTER_CUBIC)
    img = 110.0 + 25.0 * img
    img = np.clip(img, 0, 255).astype(np.uint8)
    area = size_px * size_px
    for _ in range(int(area / 900)):  # blobs (trees, bushes)
        c = tuple(int(x) for x in rng.integers(0, size_px, 2))
        ax = tuple(int(x) for x in rng.integers(3, 14, 2))
        cv2.ellipse(img, c, ax, float(rng.uniform(0, 180)), 0, 360, int(rng.integers(0, 256)), -1, cv2.LINE_AA)
    for _ in range(int(area / 40000)):  # rectangles (buildings, fields)
        c = rng.uniform(0, size_px, 2)
        wh = rng.uniform(8, 60, 2)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(wh[0]), float(wh[1])), float(rng.uniform(0, 90))))
        cv2.fillConvexPoly(img, box.astype(np.int32), int(rng.integers(0, 256)), cv2.LINE_AA)
    for _ in range(int(area / 60000)):  # line segments (roads, tracks)
        a = rng.uniform(0, size_px, 2)
        b = a + rng.uniform(-400, 400, 2)
        a, b = tuple(int(x) for x in a), tuple(int(x) for x in b)
        cv2.line(img, a, b, int(rng.integers(0, 256)), int(rng.integers(2, 7)), cv2.LINE_AA)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    half = (size_px - 1) / 2.0
    return Texture(img, -half * gsd, half * gsd, gsd)


def nadir_attitude(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """world_R_cam of the nadir camera for body yaw / pitch / roll [rad] (ZYX, ENU/FLU)."""
    world_R_body = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    return world_R_body @ NADIR_BODY_R_CAM


def render(tex: Texture, K: np.ndarray, size: tuple[int, int], world_R_cam: np.ndarray, cam_en: np.ndarray,
           height_m: float, dist: np.ndarray | None = None, noise_sigma: float = 0.0,
           rng: np.random.Generator | None = None) -> np.ndarray:
    """Render an exact (w, h) grey frame of ``tex`` from the given pose."""
    w, h = size
    H = ground_to_image_homography(K, world_R_cam, cam_en, height_m)
    # texture pixel (c, r, 1) -> ground (E, N, 1)
    A = np.array([[tex.gsd, 0.0, tex.e0], [0.0, -tex.gsd, tex.n0], [0.0, 0.0, 1.0]])
    pix_to_tex = np.linalg.inv(H @ A)
    if dist is None or not np.any(dist):
        img = cv2.warpPerspective(tex.image, pix_to_tex, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    else:
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pts = np.stack([uu.ravel(), vv.ravel()], 1).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts, K, np.asarray(dist, float), None, None, K,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)).reshape(-1, 2)
        q = np.column_stack([und, np.ones(len(und))]) @ pix_to_tex.T
        mx = (q[:, 0] / q[:, 2]).reshape(h, w).astype(np.float32)
        my = (q[:, 1] / q[:, 2]).reshape(h, w).astype(np.float32)
        img = cv2.remap(tex.image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if noise_sigma > 0:
        assert rng is not None
        img = np.clip(img + rng.normal(0.0, noise_sigma, img.shape), 0, 255).astype(np.uint8)
    return img


def camera_matrix(width: int = 640, height: int = 480, hfov_deg: float = 60.0) -> np.ndarray:
    """Square-pixel K with the principal point at the image centre."""
    f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def render_with_project_renderer(tex: Texture, K: np.ndarray, size: tuple[int, int], world_R_cam: np.ndarray,
                                 cam_en: np.ndarray, height_m: float, dist=(0.0, 0.0, 0.0, 0.0),
                                 noise_sigma: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """The same view through vgnav.vision.render.render_ground (an independent per-pixel ray caster)."""
    from vgnav.vision.camera import PinholeCamera
    from vgnav.vision.render import GroundTexture, render_ground
    cam = PinholeCamera(size[0], size[1], K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(float(d) for d in dist))
    layer = GroundTexture(tex.image, tex.e0 - tex.gsd / 2, tex.n0 + tex.gsd / 2, tex.gsd, 0.0)
    T = np.eye(4)
    T[:3, :3] = world_R_cam
    T[:3, 3] = [cam_en[0], cam_en[1], height_m]
    img = cv2.cvtColor(render_ground([layer], cam, T), cv2.COLOR_BGR2GRAY)
    if noise_sigma > 0:
        assert rng is not None
        img = np.clip(img + rng.normal(0.0, noise_sigma, img.shape), 0, 255).astype(np.uint8)
    return img
