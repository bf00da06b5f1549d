"""Painter of the procedural terrain: a layout rasterised into a BGR texture and a land-cover label raster.

:func:`paint` / :func:`paint_bands` rasterise the parcels of a
:class:`~vgnav.sim.terrain_spec.TerrainSpec` into parcel ids, shade every pixel
with its surface model (:mod:`vgnav.sim.terrain_surfaces`), then draw road
markings, sun shadows and the objects (buildings with shaded roofs, pools, cars,
tree crowns) and add leaf / roof grain. Work is done band by band and strip by
strip so memory stays bounded for large textures.

Frames and rasters: world ENU [m], ground = plane U = 0; north-up rasters, row 0
the north edge, column 0 the west edge, pixel (c, r) centre = (east0 + (c + .5) gsd,
north0 - (r + .5) gsd); gsd in m/px; images uint8 BGR, labels uint8
:class:`~vgnav.sim.terrain_spec.LandCover`.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from vgnav.errors import VgnavError
from vgnav.sim.terrain_spec import (
    _SCALE, _SHIFT, ANG, LandCover, Surface, TerrainSpec, _fixed, _grid_shape, _raster_parcels, _rect, _rot,
    _to_px,
)
from vgnav.sim.terrain_surfaces import _SURFACES, _Noise, _Px

__all__ = ["paint", "paint_bands"]

# Leaf / roof grain added to drawn objects, by label.
_OBJECT_GRAIN = {LandCover.TREES: 0.22, LandCover.BUILDING: 0.05}


# ----------------------------------------------------------------------------- painter
def _strips(H: int, rows: int):
    for r0 in range(0, H, rows):
        yield r0, min(H, r0 + rows)


def _rect_px(spec, gsd, e, n, L, W, ang, grow=0.0):
    return _fixed(spec.extent_en, gsd, _rect(0, 0, L + 2 * grow, W + 2 * grow, ang) + [e, n])


def _draw_markings(img: np.ndarray, spec: TerrainSpec, gsd: float) -> None:
    """Painted lines as thin anti-aliased quads (exact under band clipping, sub-pixel widths)."""
    for pts, width, bgr, dash, gap in spec.markings:
        pts = np.asarray(pts, float)
        if dash <= 0:
            a, b = pts[:-1], pts[1:]
        else:
            s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
            starts = np.arange(0.0, s[-1] - dash, dash + gap)
            a = np.column_stack([np.interp(starts, s, pts[:, k]) for k in (0, 1)])
            b = np.column_stack([np.interp(starts + dash, s, pts[:, k]) for k in (0, 1)])
        if len(a) == 0:
            continue
        _, ra = _to_px(spec.extent_en, gsd, a[:, 0], a[:, 1])
        _, rb = _to_px(spec.extent_en, gsd, b[:, 0], b[:, 1])
        near = (np.maximum(ra, rb) > -3) & (np.minimum(ra, rb) < img.shape[0] + 3)
        a, b = a[near], b[near]
        d = b - a
        d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
        nrm = np.column_stack([-d[:, 1], d[:, 0]]) * (0.5 * max(width, 0.7 * gsd))
        quads = np.stack([a + nrm, b + nrm, b - nrm, a - nrm], axis=1)
        fixed = _fixed(spec.extent_en, gsd, quads.reshape(-1, 2)).reshape(-1, 4, 2)
        for q in fixed:
            cv2.fillConvexPoly(img, q, bgr, cv2.LINE_AA, _SHIFT)


def _draw_shadows(spec: TerrainSpec, gsd: float, shape) -> np.ndarray:
    mask = np.zeros(shape, np.uint8)
    sh = spec.shadow_vector()
    for b in spec.buildings:
        foot = _rect(0, 0, b[2], b[3], b[4]) + b[:2]
        hull = cv2.convexHull(_fixed(spec.extent_en, gsd, np.vstack([foot, foot + sh * b[5]])))
        cv2.fillConvexPoly(mask, hull, 255, cv2.LINE_AA, _SHIFT)
    for c in spec.cars:
        poly = _rect_px(spec, gsd, *(c[:2] + sh * 0.9), c[2], c[3], c[4])
        cv2.fillConvexPoly(mask, poly, 200, cv2.LINE_AA, _SHIFT)
    t = spec.trees
    centres = _fixed(spec.extent_en, gsd, t[:, :2] + sh * t[:, 3:4]).tolist()
    radii = np.rint(t[:, 2] / gsd * _SCALE).astype(int).tolist()
    for c, r in zip(centres, radii):
        cv2.circle(mask, c, r, 235, -1, cv2.LINE_AA, _SHIFT)
    return mask


def _draw_objects(img: np.ndarray, labels: np.ndarray, spec: TerrainSpec, gsd: float) -> None:
    sd = spec.sun_dir()
    slope = math.radians(32.0)
    for b in spec.buildings:
        e, n, L, W, ang, _h, flat = b[:7]
        col = b[7:10]
        outline = _rect_px(spec, gsd, e, n, L, W, ang)
        cv2.fillConvexPoly(labels, outline, int(LandCover.BUILDING), cv2.LINE_8, _SHIFT)
        if flat > 0.5:
            cv2.fillConvexPoly(img, outline, tuple(col * 0.78), cv2.LINE_AA, _SHIFT)
            inner = _rect_px(spec, gsd, e, n, L, W, ang, -0.6)
            cv2.fillConvexPoly(img, inner, tuple(col), cv2.LINE_AA, _SHIFT)
            if L > 25.0:  # skylight rows on industrial roofs
                R = _rot(ang)
                for u in np.arange(-L / 2 + 4.0, L / 2 - 3.0, 6.0):
                    c2 = R @ [u, 0.0] + [e, n]
                    cv2.fillConvexPoly(img, _rect_px(spec, gsd, c2[0], c2[1], 1.4, W * 0.75, ang),
                                       tuple(np.minimum(col * 1.18, 255)), cv2.LINE_AA, _SHIFT)
            continue
        R = _rot(ang)
        for side in (1.0, -1.0):
            nrm = R @ [0.0, side]
            cos_sun = math.sin(slope) * (nrm[0] * sd[0] + nrm[1] * sd[1]) + math.cos(slope) * sd[2]
            lam = 0.45 + 0.6 * max(0.0, cos_sun)  # Lambert shading of this roof half
            half = np.array([[-L / 2, 0], [L / 2, 0], [L / 2, side * W / 2], [-L / 2, side * W / 2]])
            half = half @ R.T + [e, n]
            cv2.fillConvexPoly(img, _fixed(spec.extent_en, gsd, half), tuple(np.minimum(col * lam, 255)),
                               cv2.LINE_AA, _SHIFT)
    for p in spec.pools:
        cv2.fillConvexPoly(img, _rect_px(spec, gsd, *p, 0.5), (200, 205, 200), cv2.LINE_AA, _SHIFT)
        inner = _rect_px(spec, gsd, *p)
        cv2.fillConvexPoly(img, inner, (205, 172, 70), cv2.LINE_AA, _SHIFT)
        cv2.fillConvexPoly(labels, inner, int(LandCover.WATER), cv2.LINE_8, _SHIFT)
    for c in spec.cars:
        cv2.fillConvexPoly(img, _rect_px(spec, gsd, *c[:5]), tuple(c[5:8]), cv2.LINE_AA, _SHIFT)
        glass = _rect_px(spec, gsd, *c[:2], 1.2, 1.5, c[4])
        cv2.fillConvexPoly(img, glass, tuple(c[5:8] * 0.6), cv2.LINE_AA, _SHIFT)
    s_h = sd[:2] / max(np.hypot(*sd[:2]), 1e-9)
    t = spec.trees
    r = t[:, 2:3]
    centre = _fixed(spec.extent_en, gsd, t[:, :2]).tolist()
    lit = _fixed(spec.extent_en, gsd, t[:, :2] + s_h * 0.3 * r).tolist()
    rad = np.rint(r[:, 0] / gsd * _SCALE).astype(int).tolist()
    rad_lit = np.rint(0.62 * r[:, 0] / gsd * _SCALE).astype(int).tolist()
    dark = np.minimum(t[:, 4:7] * 0.82, 255).tolist()
    light = np.minimum(t[:, 4:7] * 1.08, 255).tolist()
    tree_label = int(LandCover.TREES)
    for k in range(len(t)):
        cv2.circle(labels, centre[k], rad[k], tree_label, -1, cv2.LINE_8, _SHIFT)
        cv2.circle(img, centre[k], rad[k], dark[k], -1, cv2.LINE_AA, _SHIFT)
        cv2.circle(img, lit[k], rad_lit[k], light[k], -1, cv2.LINE_AA, _SHIFT)


def _paint_band(spec: TerrainSpec, gsd: float, noise: _Noise, shape: tuple[int, int],
                strip_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Paint ``spec`` (its extent = the band, objects already culled) on an (h, W) grid."""
    e0, _, _, n1 = spec.extent_en
    H, W = shape
    pid = _raster_parcels(spec, gsd, shape)
    labels = spec.label[pid]
    img = np.empty((H, W, 3), np.uint8)
    grain = np.empty((H, W), np.int8)
    E = (e0 + (np.arange(W) + 0.5) * gsd)
    E32 = E.astype(np.float32)
    cs = np.column_stack([np.cos(spec.params[:, ANG]), np.sin(spec.params[:, ANG])]).astype(np.float32)
    for r0, r1 in _strips(H, strip_rows):
        N = (n1 - (np.arange(r0, r1) + 0.5) * gsd)
        e_f, n_f = np.tile(E32, r1 - r0), np.repeat(N.astype(np.float32), W)
        q = [noise.grid(k, E, N).ravel() for k in range(len(_Noise.SCALES))]
        grain[r0:r1] = (np.clip(0.6 * q[4] + 0.4 * q[3], -1, 1) * 127).reshape(r1 - r0, W)
        p_s = pid[r0:r1].ravel()
        surf = spec.surface[p_s]
        out = np.empty((p_s.size, 3), np.float32)
        present = np.flatnonzero(np.bincount(surf, minlength=len(Surface)))
        for s in present:
            idx = np.flatnonzero(surf == s) if present.size > 1 else np.arange(p_s.size)
            p = p_s[idx]
            x = _Px(e_f[idx], n_f[idx], spec.params[p], spec.colours[p], cs[p], [qi[idx] for qi in q],
                    gsd, spec, noise)
            out[idx] = _SURFACES[Surface(int(s))](x)
        np.clip(out, 0, 255, out=out)
        img[r0:r1] = out.reshape(r1 - r0, W, 3)
    del pid
    _draw_markings(img, spec, gsd)
    shadow = _draw_shadows(spec, gsd, (H, W))
    dark = np.array([0.42, 0.5, 0.56], np.float32) / 255.0
    for r0, r1 in _strips(H, strip_rows):
        m = shadow[r0:r1, :, None].astype(np.float32)
        img[r0:r1] = img[r0:r1] * (1.0 - m * dark)
    del shadow
    _draw_objects(img, labels, spec, gsd)
    amp = np.zeros(256, np.float32)
    for lab, a in _OBJECT_GRAIN.items():
        amp[int(lab)] = a / 127.0
    for r0, r1 in _strips(H, strip_rows):
        g = (amp[labels[r0:r1]] * grain[r0:r1])[..., None]
        img[r0:r1] = np.clip(img[r0:r1] * (1.0 + g), 0, 255)
    return img, labels


def _cull(spec: TerrainSpec, band) -> TerrainSpec:
    """``spec`` restricted to the objects (and their shadows) that can touch the band's rows."""
    lo, hi = band[2], band[3]
    sh = float(np.hypot(*spec.shadow_vector()))

    def near(obj, reach):
        return obj[(obj[:, 1] + reach > lo) & (obj[:, 1] - reach < hi)]
    b, t, c, p = spec.buildings, spec.trees, spec.cars, spec.pools
    return dataclasses.replace(
        spec, extent_en=band,
        buildings=near(b, 0.5 * np.hypot(b[:, 2], b[:, 3]) + sh * b[:, 5] + 1.0),
        trees=near(t, t[:, 2] * (1.0 + 0.3) + sh * t[:, 3] + 1.0),
        cars=near(c, 4.0 + sh), pools=near(p, 0.5 * np.hypot(p[:, 2], p[:, 3]) + 1.0))


def paint_bands(spec: TerrainSpec, gsd: float, rng: np.random.Generator, *, strip_rows: int = 64,
                band_rows: int = 1024):
    """Paint the layout at ``gsd`` [m/px] band by band (bounded memory).

    Yields:
        (row0, image (h, W, 3) uint8 BGR, labels (h, W) uint8) for consecutive bands of
        ``band_rows`` rows of the full north-up grid (top-left outer corner at
        (east_min, north_max) of ``spec.extent_en``).
    """
    if not (math.isfinite(gsd) and gsd > 0):
        raise VgnavError(f"gsd must be a positive number of metres per pixel, got {gsd}")
    e0, e1, _, n1 = spec.extent_en
    H, W = _grid_shape(spec.extent_en, gsd)
    noise = _Noise(rng, spec.extent_en)
    margin = 8  # rows painted beyond each band and dropped: OpenCV's clipped fills differ at the edge
    for r0 in range(0, H, band_rows):
        r1 = min(H, r0 + band_rows)
        p0, p1 = max(0, r0 - margin), min(H, r1 + margin)
        band = _cull(spec, (e0, e1, n1 - p1 * gsd, n1 - p0 * gsd))
        img, labels = _paint_band(band, gsd, noise, (p1 - p0, W), strip_rows)
        yield r0, img[r0 - p0:r1 - p0], labels[r0 - p0:r1 - p0]


def paint(spec: TerrainSpec, gsd: float, rng: np.random.Generator, *,
          strip_rows: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Paint the layout at ``gsd`` [m/px].

    Returns:
        (image (H, W, 3) uint8 BGR, labels (H, W) uint8 :class:`LandCover`), north-up,
        top-left outer corner at (east_min, north_max) of ``spec.extent_en``.
    """
    if not (math.isfinite(gsd) and gsd > 0):
        raise VgnavError(f"gsd must be a positive number of metres per pixel, got {gsd}")
    H, W = _grid_shape(spec.extent_en, gsd)
    img = np.empty((H, W, 3), np.uint8)
    labels = np.empty((H, W), np.uint8)
    for r0, im, lab in paint_bands(spec, gsd, rng, strip_rows=strip_rows):
        img[r0:r0 + im.shape[0]] = im
        labels[r0:r0 + im.shape[0]] = lab
    return img, labels
