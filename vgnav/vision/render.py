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


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(r0, r1, c0, c1) of the True cells, or None."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask[rows[0]:rows[-1] + 1].any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _layer_window(layer: GroundTexture, camera: PinholeCamera, T: np.ndarray, box: tuple[int, int, int, int]
                  ) -> tuple[int, int, int, int] | None:
    """Image window that can show ``layer`` (within ``box``), from its projected corners."""
    e0, e1, n0, n1 = layer.extent_en
    corners = np.array([[e0, n0], [e1, n0], [e0, n1], [e1, n1]], float)
    p = np.column_stack([corners, np.full(4, layer.height)])
    p_cam = (p - T[:3, 3]) @ T[:3, :3]
    if np.any(p_cam[:, 2] <= camera.near):
        return box  # the layer reaches behind the camera: no cheap bound
    xn = p_cam[:, :2] / p_cam[:, 2:3]
    u = camera.fx * xn[:, 0] + camera.cx
    v = camera.fy * xn[:, 1] + camera.cy
    pad = 0.05 * max(camera.width, camera.height) + 2.0 if camera.has_distortion else 2.0
    r0, r1 = max(box[0], int(np.floor(v.min() - pad))), min(box[1], int(np.ceil(v.max() + pad)) + 1)
    c0, c1 = max(box[2], int(np.floor(u.min() - pad))), min(box[3], int(np.ceil(u.max() + pad)) + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    return r0, r1, c0, c1


def render_ground(layers: Sequence[GroundTexture], camera: PinholeCamera, world_T_cam: np.ndarray, *,
                  sky_bgr=(235, 206, 160), background_bgr=None) -> np.ndarray:
    """Render the ground layers as seen by ``camera`` at ``world_T_cam``.

    Args:
        layers: textures, painted in order (later over earlier).
        camera: intrinsics (distortion included) and culling planes.
        world_T_cam: (4, 4) camera pose in the world (OpenCV camera axes).
        sky_bgr: colour where the ray misses the ground (or meets it beyond ``far``).
        background_bgr: colour of ground outside every layer (default: the first
            layer's mean colour).

    Returns:
        (height, width, 3) uint8 BGR image.
    """
    if not layers:
        raise VgnavError("render_ground needs at least one ground texture")
    T = _check_pose(world_T_cam)
    R, c = T[:3, :3], T[:3, 3]
    xn, yn = pixel_rays(camera)
    out = np.empty((camera.height, camera.width, 3), np.uint8)
    out[:] = np.asarray(sky_bgr, np.uint8)
    # World up-component of each pixel's ray (camera z component = 1).
    dz = np.float32(R[2, 0]) * xn + np.float32(R[2, 1]) * yn + np.float32(R[2, 2])
    if background_bgr is None:
        background_bgr = layers[0].mean_bgr
    sqrt_f = math.sqrt(camera.fx * camera.fy)
    cache: dict[float, tuple] = {}
    for li, layer in enumerate(layers):
        h_rel = float(layer.height - c[2])
        if h_rel not in cache:
            if h_rel == 0.0:
                cache[h_rel] = None
            else:
                # depth = h_rel / dz in [near, far]  <=>  dz between h_rel/near and h_rel/far
                lo, hi = sorted((h_rel / camera.near, h_rel / camera.far))
                hits = (dz >= np.float32(lo)) & (dz <= np.float32(hi))
                cache[h_rel] = (hits, _bbox(hits))
        entry = cache[h_rel]
        if entry is None or entry[1] is None:
            continue
        hits, box = entry
        if li == 0:
            np.copyto(out, np.asarray(background_bgr, np.float32).astype(np.uint8), where=hits[..., None])
        win = _layer_window(layer, camera, T, box)
        if win is None:
            continue
        r0, r1, c0, c1 = win
        sl = (slice(r0, r1), slice(c0, c1))
        dzw = dz[sl]
        depth = np.float32(h_rel) / dzw
        x, y = xn[sl], yn[sl]
        E = np.float32(c[0]) + depth * (np.float32(R[0, 0]) * x + np.float32(R[0, 1]) * y + np.float32(R[0, 2]))
        N = np.float32(c[1]) + depth * (np.float32(R[1, 0]) * x + np.float32(R[1, 1]) * y + np.float32(R[1, 2]))
        col, row = layer.en_to_pixel(E, N)
        th, tw = layer.image.shape[:2]
        inside = hits[sl] & (col >= -0.5) & (col <= tw - 0.5) & (row >= -0.5) & (row <= th - 0.5)
        sub = _bbox(inside)
        if sub is None:
            continue
        # Texels per pixel: sqrt(footprint area)/gsd, area = h^2 / (fx fy |dz|^3): one log2 per pixel.
        k = math.log2(abs(h_rel) / (layer.gsd * sqrt_f))
        with np.errstate(divide="ignore", invalid="ignore"):
            lvl = np.rint(np.float32(k) - np.float32(1.5) * np.log2(np.abs(dzw)))
        level = np.clip(lvl, 0, 12).astype(np.int8)
        level[~inside] = -1
        present = np.flatnonzero(np.bincount(level[inside].ravel(), minlength=13))
        for L in present:
            sel = level == L
            b = _bbox(sel)
            rs, cs = slice(b[0], b[1]), slice(b[2], b[3])
            tex = layer.mip(int(L))
            f = layer.image.shape[1] / tex.shape[1] if L > 0 else 1.0
            # cv2.pyrDown puts texel i of level L at level-0 coordinate 2**L * i.
            mx, my = (col[rs, cs], row[rs, cs]) if f == 1.0 else (col[rs, cs] / f, row[rs, cs] / f)
            patch = cv2.remap(tex, mx.astype(np.float32, copy=False), my.astype(np.float32, copy=False),
                              cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            dst = out[r0 + b[0]:r0 + b[1], c0 + b[2]:c0 + b[3]]
            np.copyto(dst, patch, where=sel[rs, cs][..., None])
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
