"""Resampling a lat/lon tile map source into one north-up raster in the local ENU frame.

Moved out of :mod:`vgnav.maps.pyramid` (which builds the pyramid levels on top of
:func:`resample_source` and re-exports :func:`resample_source` and
:func:`source_bounds_en`).

Each output pixel centre (E, N, U=0) goes to lat/lon through
:meth:`vgnav.geo.LocalFrame.to_geodetic` (pyproj) and is sampled bilinearly from the
tile holding it (tiles much finer than the GSD are box-filtered first with
:func:`vgnav.maps.tiles.area_prefilter`, no aliasing); tiles are painted in order, a
later one overwriting an earlier one where both cover a pixel. The raster is north-up:
pixel (c, r) (OpenCV centre convention) has its centre at ENU
``(e_min + (c + 0.5) * gsd, n_max - (r + 0.5) * gsd)`` [m]; row 0 is the north edge.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vgnav.geo import LocalFrame
from vgnav.maps.tiles import MapSource, area_prefilter

__all__ = ["resample_source", "source_bounds_en"]

_ROW_CHUNK = 256  # output rows resampled per pyproj call


def _tile_enu_box(frame: LocalFrame, tile) -> tuple[float, float, float, float]:
    """ENU box (e_min, n_min, e_max, n_max) [m] of a tile's border (sampled, pyproj)."""
    lat0, lon0, lat1, lon1 = tile.corners
    s = np.linspace(0.0, 1.0, 9)
    lat = np.concatenate([np.full_like(s, lat0), np.full_like(s, lat1), lat0 + s * (lat1 - lat0),
                          lat0 + s * (lat1 - lat0)])
    lon = np.concatenate([lon0 + s * (lon1 - lon0), lon0 + s * (lon1 - lon0), np.full_like(s, lon0),
                          np.full_like(s, lon1)])
    e, n, _ = frame.to_enu(lat, lon, np.full_like(lat, frame.origin.alt))
    return float(e.min()), float(n.min()), float(e.max()), float(n.max())


def resample_source(source: MapSource, frame: LocalFrame, gsd: float,
                    bounds_en: tuple[float, float, float, float]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Resample the tiles into a north-up ENU raster (see the module docstring).

    Args:
        source: the tiles (painted in order).
        frame: local ENU frame.
        gsd: output pixel size [m/px].
        bounds_en: ``(e_min, n_min, e_max, n_max)`` [m]; the raster's outer top-left corner
            is ``(e_min, n_max)`` and it has ``ceil(extent / gsd)`` pixels per axis.

    Returns:
        ``(color (H, W, 3) uint8 BGR, valid (H, W) bool)``.
    """
    e_min, n_min, e_max, n_max = bounds_en
    w = int(math.ceil((e_max - e_min) / gsd - 1e-9))
    h = int(math.ceil((n_max - n_min) / gsd - 1e-9))
    color = np.zeros((h, w, 3), np.uint8)
    valid = np.zeros((h, w), bool)
    for tile in source.tiles:
        te0, tn0, te1, tn1 = _tile_enu_box(frame, tile)
        c0 = max(0, int(math.floor((te0 - e_min) / gsd)) - 2)
        c1 = min(w, int(math.ceil((te1 - e_min) / gsd)) + 2)
        r0 = max(0, int(math.floor((n_max - tn1) / gsd)) - 2)
        r1 = min(h, int(math.ceil((n_max - tn0) / gsd)) + 2)
        if c0 >= c1 or r0 >= r1:
            continue
        tw, th = tile.size
        native = min((te1 - te0) / tw, (tn1 - tn0) / th)
        src, fx, fy = area_prefilter(tile.bgr().astype(np.float32), gsd / native)
        cols = e_min + (np.arange(c0, c1) + 0.5) * gsd
        for ra in range(r0, r1, _ROW_CHUNK):
            rb = min(r1, ra + _ROW_CHUNK)
            rows = n_max - (np.arange(ra, rb) + 0.5) * gsd
            ee, nn = np.meshgrid(cols, rows)
            lat, lon, _ = frame.to_geodetic(ee, nn, np.zeros_like(ee))
            tc, tr = tile.latlon_to_pixel(lat, lon)
            inside = (tc >= -0.5) & (tc <= tw - 0.5) & (tr >= -0.5) & (tr <= th - 0.5)
            if not inside.any():
                continue
            mx = ((tc + 0.5) / fx - 0.5).astype(np.float32)
            my = ((tr + 0.5) / fy - 0.5).astype(np.float32)
            sampled = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            block = color[ra:rb, c0:c1]
            block[inside] = np.clip(np.rint(sampled[inside]), 0, 255).astype(np.uint8)
            valid[ra:rb, c0:c1] |= inside
    return color, valid


def source_bounds_en(source: MapSource, frame: LocalFrame) -> tuple[float, float, float, float]:
    """ENU box ``(e_min, n_min, e_max, n_max)`` [m] around all tiles."""
    boxes = np.array([_tile_enu_box(frame, t) for t in source.tiles])
    return (float(boxes[:, 0].min()), float(boxes[:, 1].min()), float(boxes[:, 2].max()),
            float(boxes[:, 3].max()))
