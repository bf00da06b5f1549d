"""Exact rendering of a textured ground plane into a pinhole camera.

Every output pixel (distorted, as the real camera sees it) is unprojected to its
ray, intersected with the horizontal plane U = ``height`` of each
:class:`GroundTexture`, and the texture is sampled there (bilinear, from a mip
level chosen per pixel by the pixel's ground footprint, so distant ground does
not alias). That is the plane-induced homography, evaluated per pixel so lens
distortion needs no second resampling. Pixels whose ray misses the plane, or
meets it beyond the far plane, show the sky; ground outside every layer shows
``background_bgr``.

A ground point therefore appears exactly where :meth:`PinholeCamera.project`
puts it (tests check this to a small fraction of a pixel).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from vgnav.errors import VgnavError
from vgnav.vision.camera import PinholeCamera

__all__ = ["GroundTexture", "render_ground", "project_world", "ground_intersection", "pixel_rays"]


@dataclass(frozen=True, eq=False)
class GroundTexture:
    """A north-up raster lying on the horizontal plane U = ``height``.

    Attributes:
        image: (H, W, 3) uint8 BGR or (H, W) uint8 gray; row 0 = north edge,
            column 0 = west edge.
        east0, north0: ENU of the outer top-left corner of pixel (0, 0) [m].
        gsd: ground sampling distance [m/px]; pixel (c, r) centre is at
            (east0 + (c + .5) gsd, north0 - (r + .5) gsd).
        height: U of the plane [m].
    """

    image: np.ndarray
    east0: float
    north0: float
    gsd: float
    height: float = 0.0
    _mips: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
            raise VgnavError(f"ground texture must be uint8 (H, W) or (H, W, 3), got {img.dtype} {img.shape}")
        if not (math.isfinite(self.gsd) and self.gsd > 0):
            raise VgnavError(f"ground texture gsd must be positive, got {self.gsd}")
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        object.__setattr__(self, "image", np.ascontiguousarray(img))

    @property
    def extent_en(self) -> tuple[float, float, float, float]:
        """(east_min, east_max, north_min, north_max) [m]."""
        h, w = self.image.shape[:2]
        return (self.east0, self.east0 + w * self.gsd, self.north0 - h * self.gsd, self.north0)

    def mip(self, level: int) -> np.ndarray:
        """The texture reduced 2**level times (built on first use, then kept)."""
        if not self._mips:
            self._mips.append(self.image)
        while len(self._mips) <= level:
            prev = self._mips[-1]
            if min(prev.shape[:2]) < 2:
                break
            self._mips.append(cv2.pyrDown(prev))
        return self._mips[min(level, len(self._mips) - 1)]

    @functools.cached_property
    def mean_bgr(self) -> np.ndarray:
        """Mean colour (3,) [0..255]."""
        return np.asarray(cv2.mean(self.image)[:3], np.float32)

    def en_to_pixel(self, east: np.ndarray, north: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ENU (E, N) -> texture (column, row), pixel centres at integers."""
        return (east - self.east0) / self.gsd - 0.5, (self.north0 - north) / self.gsd - 0.5


@functools.lru_cache(maxsize=8)
def pixel_rays(camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised (x, y) of every pixel, two (h, w) float32 arrays (cached per camera)."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    xd = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy], axis=-1)
    xn = camera.undistort(xd.reshape(-1, 2)).reshape(camera.height, camera.width, 2)
    x, y = xn[..., 0].astype(np.float32), xn[..., 1].astype(np.float32)
    x.flags.writeable = False
    y.flags.writeable = False
    return x, y


def _check_pose(world_T_cam: np.ndarray) -> np.ndarray:
    T = np.asarray(world_T_cam, float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise VgnavError(f"world_T_cam must be a finite 4x4 transform, got shape {T.shape}")
    return T


def _sky(camera: PinholeCamera, dz: np.ndarray, sky_bgr) -> np.ndarray:
    """Sky colour, slightly darker toward the zenith (dz = world-up component of the ray)."""
    base = np.asarray(sky_bgr, np.float32)
    shade = np.clip(1.0 - 0.25 * np.clip(dz, 0.0, 1.0), 0.7, 1.0)[..., None]
    return (base * shade).astype(np.uint8)


def render_ground(layers: Sequence[GroundTexture], camera: PinholeCamera, world_T_cam: np.ndarray, *,
                  sky_bgr=(235, 206, 160), background_bgr=None) -> np.ndarray:
    """Render the ground layers as seen by ``camera`` at ``world_T_cam``.

    Args:
        layers: textures, painted in order (later over earlier).
        camera: intrinsics (distortion included) and culling planes.
        world_T_cam: (4, 4) camera pose in the world (OpenCV camera axes).
        sky_bgr: colour where the ray misses the ground.
        background_bgr: colour of ground outside every layer (default: the first
            layer's mean colour).

    Returns:
        (height, width, 3) uint8 BGR image.
    """
    if not layers:
        raise VgnavError("render_ground needs at least one ground texture")
    T = _check_pose(world_T_cam)
    R, c = T[:3, :3].astype(np.float32), T[:3, 3]
    xn, yn = pixel_rays(camera)
    # World direction of each pixel's ray (camera z component = 1).
    dx = R[0, 0] * xn + R[0, 1] * yn + R[0, 2]
    dy = R[1, 0] * xn + R[1, 1] * yn + R[1, 2]
    dz = R[2, 0] * xn + R[2, 1] * yn + R[2, 2]
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    out = _sky(camera, dz / norm, sky_bgr)
    if background_bgr is None:
        background_bgr = layers[0].mean_bgr
    sqrt_f = math.sqrt(camera.fx * camera.fy)
    for li, layer in enumerate(layers):
        h_rel = np.float32(layer.height - c[2])
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = h_rel / dz                  # camera-z distance to the plane [m]
        hits = np.isfinite(depth) & (depth >= camera.near) & (depth <= camera.far)
        if not hits.any():
            continue
        E = np.float32(c[0]) + depth * dx
        N = np.float32(c[1]) + depth * dy
        col, row = layer.en_to_pixel(E, N)
        th, tw = layer.image.shape[:2]
        inside = hits & (col >= -0.5) & (col <= tw - 0.5) & (row >= -0.5) & (row <= th - 0.5)
        if li == 0:
            ground = hits & ~inside
            out[ground] = np.asarray(background_bgr, np.float32).astype(np.uint8)
        if not inside.any():
            continue
        # Texels per pixel: sqrt(footprint area)/gsd, area = h^2 / (fx fy |dz|^3) (dz with camera z = 1).
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = abs(float(h_rel)) / (layer.gsd * sqrt_f * np.abs(dz) ** 1.5)
            level = np.clip(np.rint(np.log2(np.maximum(scale, 1.0))), 0, 12).astype(np.int8)
        level[~inside] = -1
        for L in np.unique(level[inside]):
            sel = level == L
            rows = np.flatnonzero(sel.any(axis=1))
            cols = np.flatnonzero(sel.any(axis=0))
            r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
            tex = layer.mip(int(L))
            f = layer.image.shape[1] / tex.shape[1] if int(L) > 0 else 1.0
            mx = ((col[r0:r1, c0:c1] + 0.5) / f - 0.5).astype(np.float32)
            my = ((row[r0:r1, c0:c1] + 0.5) / f - 0.5).astype(np.float32)
            patch = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            m = sel[r0:r1, c0:c1]
            out[r0:r1, c0:c1][m] = patch[m]
    return out


def project_world(camera: PinholeCamera, world_T_cam: np.ndarray, pts_world: np.ndarray,
                  margin_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Project world points; returns pixels (N, 2) (NaN where culled) and the in-view mask (N,)."""
    T = _check_pose(world_T_cam)
    p = np.asarray(pts_world, float).reshape(-1, 3)
    p_cam = (p - T[:3, 3]) @ T[:3, :3]
    ok = camera.in_view(p_cam, margin_px)
    uv = np.full((p.shape[0], 2), np.nan)
    if ok.any():
        uv[ok] = camera.project(p_cam[ok])
    return uv, ok


def ground_intersection(camera: PinholeCamera, world_T_cam: np.ndarray, uv: np.ndarray,
                        height: float = 0.0) -> np.ndarray:
    """World points (N, 3) where the pixels' rays meet the plane U = height (NaN where they do not)."""
    T = _check_pose(world_T_cam)
    rays = camera.unproject(np.asarray(uv, float).reshape(-1, 2)) @ T[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (height - T[2, 3]) / rays[:, 2]
    lam = np.where(lam > 0, lam, np.nan)
    return T[:3, 3] + lam[:, None] * rays
