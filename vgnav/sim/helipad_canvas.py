"""Raster primitives for the landing scene's ground layers.

:class:`_Canvas` is a uint8 BGR north-up raster with the ENU <-> texel mapping of
:class:`~vgnav.vision.render.GroundTexture` (texel centres at integers, row 0 the
north edge, ``east0``/``north0`` the outer top-left corner [m], ``gsd`` [m/px]) and
anti-aliased (supersampled) convex-polygon fills, shading and polylines. Also:
multi-scale value noise, the lakebed palette, rotated rectangles in ENU, the
sun's shadow offset and the dash layout of the helipad outlines.

Frames and units: world ENU [m]; yaw [rad] counter-clockwise from east; colours BGR.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

_SS = 4  # supersampling per texel axis when painting polygons


# --------------------------------------------------------------------------- painting helpers


class _Canvas:
    """A uint8 BGR north-up raster with ENU <-> texel mapping and anti-aliased polygon fills."""

    def __init__(self, image: np.ndarray, east0: float, north0: float, gsd: float) -> None:
        self.img, self.east0, self.north0, self.gsd = image, east0, north0, gsd

    def to_px(self, en: np.ndarray) -> np.ndarray:
        """(K, 2) ENU (E, N) -> (K, 2) texel (col, row), texel centres at integers."""
        en = np.asarray(en, float).reshape(-1, 2)
        return np.column_stack([(en[:, 0] - self.east0) / self.gsd - 0.5,
                                (self.north0 - en[:, 1]) / self.gsd - 0.5])

    def coverage(self, poly_en: np.ndarray) -> tuple[int, int, np.ndarray] | None:
        """Fraction of each texel inside a convex polygon: (row0, col0, alpha patch) or None."""
        p = self.to_px(poly_en)
        h, w = self.img.shape[:2]
        c0, r0 = max(int(math.floor(p[:, 0].min())), 0), max(int(math.floor(p[:, 1].min())), 0)
        c1, r1 = min(int(math.ceil(p[:, 0].max())) + 1, w), min(int(math.ceil(p[:, 1].max())) + 1, h)
        if c1 <= c0 or r1 <= r0:
            return None
        off = (np.arange(_SS) + 0.5) / _SS - 0.5
        xs = (np.arange(c0, c1)[:, None] + off[None, :]).reshape(-1)
        ys = (np.arange(r0, r1)[:, None] + off[None, :]).reshape(-1)
        X, Y = xs[None, :], ys[:, None]
        area = np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
        sign = 1.0 if area >= 0 else -1.0
        inside = np.ones((ys.size, xs.size), bool)
        for k in range(p.shape[0]):
            (x0, y0), (x1, y1) = p[k], p[(k + 1) % p.shape[0]]
            inside &= sign * ((x1 - x0) * (Y - y0) - (y1 - y0) * (X - x0)) >= 0.0
        alpha = inside.reshape(r1 - r0, _SS, c1 - c0, _SS).mean(axis=(1, 3), dtype=np.float32)
        return r0, c0, alpha

    def fill(self, poly_en: np.ndarray, bgr: Sequence[float], opacity: float = 1.0) -> None:
        """Paint a convex polygon in ``bgr``."""
        cov = self.coverage(poly_en)
        if cov is None:
            return
        r0, c0, a = cov
        a = (a * opacity)[..., None]
        patch = self.img[r0:r0 + a.shape[0], c0:c0 + a.shape[1]]
        patch[...] = np.rint(patch * (1.0 - a) + np.asarray(bgr, np.float32) * a).astype(np.uint8)

    def shade(self, poly_en: np.ndarray, factor: float) -> None:
        """Multiply the colours inside a convex polygon by ``factor`` (a shadow)."""
        cov = self.coverage(poly_en)
        if cov is None:
            return
        r0, c0, a = cov
        a = a[..., None]
        patch = self.img[r0:r0 + a.shape[0], c0:c0 + a.shape[1]]
        patch[...] = np.rint(patch * (1.0 - a * (1.0 - factor))).astype(np.uint8)

    def polyline(self, pts_en: np.ndarray, delta: float, thickness_px: int = 1) -> None:
        """Darken (delta < 0) or lighten along an anti-aliased polyline."""
        px = self.to_px(pts_en)
        h, w = self.img.shape[:2]
        pad = thickness_px + 2
        c0, r0 = max(int(px[:, 0].min()) - pad, 0), max(int(px[:, 1].min()) - pad, 0)
        c1, r1 = min(int(px[:, 0].max()) + pad + 1, w), min(int(px[:, 1].max()) + pad + 1, h)
        if c1 <= c0 or r1 <= r0:
            return
        layer = np.zeros((r1 - r0, c1 - c0), np.uint8)
        p = np.rint((px - [c0, r0]) * 16).astype(np.int32)
        cv2.polylines(layer, [p], False, 255, thickness_px, cv2.LINE_AA, shift=4)
        ys, xs = np.nonzero(layer)
        patch = self.img[r0:r1, c0:c1]
        a = layer[ys, xs, None].astype(np.float32) * np.float32(delta / 255.0)
        patch[ys, xs] = np.clip(patch[ys, xs] + a, 0, 255).astype(np.uint8)


def _noise(shape: tuple[int, int], cells_px: Sequence[float], amps: Sequence[float],
           rng: np.random.Generator) -> np.ndarray:
    """Multi-scale smooth value noise (float32, zero mean); octave k has feature size cells_px[k] [px].

    Built coarse to fine: each octave's random grid is added to the upsampled sum of the
    coarser ones, and the total is upsampled once to ``shape`` (cost ~ one full-size resize).
    """
    h, w = shape
    acc = None
    for k in np.argsort(np.asarray(cells_px, float))[::-1]:
        cell = float(cells_px[k])
        gh, gw = max(int(math.ceil(h / cell)) + 3, 4), max(int(math.ceil(w / cell)) + 3, 4)
        acc = (np.zeros((gh, gw), np.float32) if acc is None
               else cv2.resize(acc, (gw, gh), interpolation=cv2.INTER_CUBIC))
        acc += np.float32(amps[k]) * rng.standard_normal((gh, gw), dtype=np.float32)
    return cv2.resize(acc, (w, h), interpolation=cv2.INTER_CUBIC)


def _lakebed(gray: np.ndarray) -> np.ndarray:
    """Pale tan lakebed colours (uint8 BGR) from a gray level array."""
    return cv2.merge([cv2.convertScaleAbs(gray, alpha=t) for t in (0.86, 0.93, 1.0)])


def _rect(cx: float, cy: float, length: float, width: float, yaw: float,
          x0: float | None = None, x1: float | None = None, y0: float | None = None,
          y1: float | None = None) -> np.ndarray:
    """Rectangle (4, 2) in ENU: local x in [x0, x1] (default +-length/2) along ``yaw``, y likewise."""
    x0 = -length / 2 if x0 is None else x0
    x1 = length / 2 if x1 is None else x1
    y0 = -width / 2 if y0 is None else y0
    y1 = width / 2 if y1 is None else y1
    loc = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    c, s = math.cos(yaw), math.sin(yaw)
    return loc @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


_SUN = np.array([0.35, -0.25])  # shadow offset per metre of object height (sun in the north-west)


def _dash_layout(length: float, corner: float, dash: float, gap: float) -> list[tuple[float, float]]:
    """Painted intervals along an edge: corner dashes at both ends, equal dashes between, gaps stretched."""
    inner = length - 2.0 * corner
    m = max(int(round((inner - gap) / (dash + gap))), 0)
    g = (inner - m * dash) / (m + 1)
    out = [(0.0, corner)]
    s = corner + g
    for _ in range(m):
        out.append((s, s + dash))
        s += dash + g
    out.append((length - corner, length))
    return out
