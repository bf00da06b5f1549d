"""Layout generation for the procedural survey terrain (:func:`generate_layout`).

Draws a :class:`~vgnav.sim.terrain_spec.TerrainSpec`: a rotated grid of section
roads, a highway, a river, blocks of farmland split into fields, villages,
industrial estates, orchards, solar farms, forests, scrub and lakes, plus
buildings, trees, parked cars and road markings, each with its (summer)
appearance: parcel surface model, parameters and BGR colours. Objects standing
on water or roads are dropped at the end.

Frames: world ENU [m]; block-local (u, v) coordinates are ENU rotated by the
grid angle (``(u, v) @ _rot(angle).T`` -> (E, N)). Lengths in metres, angles in
radians counter-clockwise from east.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vgnav.sim.terrain_spec import (
    District, LandCover, Surface, TerrainConfig, TerrainSpec, _check_extent, _raster_parcels, _rect, _rot, _to_px,
)

__all__ = ["generate_layout"]


# ----------------------------------------------------------------------------- palettes (BGR)
_CROPS = np.array([[70, 168, 205], [62, 142, 96], [48, 118, 58], [40, 198, 222],
                   [58, 152, 82], [64, 132, 98], [74, 160, 116], [80, 150, 150]], np.float32)
_SOILS = np.array([[62, 88, 118], [84, 112, 142], [50, 66, 88], [96, 124, 150]], np.float32)
_ROOFS = np.array([[62, 82, 168], [52, 62, 104], [112, 112, 118], [72, 72, 78], [58, 96, 150],
                   [150, 145, 140]], np.float32)
_CARS = np.array([[230, 230, 230], [30, 30, 30], [140, 140, 140], [40, 40, 170], [150, 80, 30],
                  [200, 200, 205]], np.float32)
_TREE = np.array([48, 98, 56], np.float32)


class _Builder:
    """Collects parcels, shapes and objects while the layout is drawn."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.surface: list[int] = []
        self.label: list[int] = []
        self.params: list[np.ndarray] = []
        self.colours: list[np.ndarray] = []
        self.shapes: list = []
        self.buildings: list = []
        self.trees: list = []
        self.cars: list = []
        self.pools: list = []
        self.markings: list = []
        self.corridors: list[tuple[np.ndarray, float]] = []  # (polyline (K, 2), half width) to keep clear

    def clear(self, e: float, n: float, reach: float) -> bool:
        """True when a disc of radius ``reach`` at (e, n) stays off every corridor (river, highway)."""
        p = np.array([e, n])
        for pts, half in self.corridors:
            a, d = pts[:-1], np.diff(pts, axis=0)
            t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
            if np.min(np.hypot(*(a + t[:, None] * d - p).T)) < half + reach:
                return False
        return True

    def parcel(self, surface: Surface, label: LandCover, cols, angle=0.0, a=0.0, b=0.0, c=0.0,
               amp=0.0, phase=0.0, height=0.0) -> int:
        cols = np.asarray(cols, np.float32).reshape(-1, 3)
        cols = np.vstack([cols, np.repeat(cols[-1:], 3 - cols.shape[0], 0)])[:3]
        bri = 1.0 + 0.06 * self.rng.standard_normal()
        self.surface.append(int(surface))
        self.label.append(int(label))
        self.params.append(np.array([angle, a, b, c, amp, phase, height, bri], np.float32))
        self.colours.append(cols)
        return len(self.surface) - 1

    def poly(self, pid: int, pts) -> None:
        self.shapes.append((pid, 0, np.asarray(pts, float), 0.0))

    def line(self, pid: int, pts, width: float) -> None:
        self.shapes.append((pid, 1, np.asarray(pts, float), float(width)))

    def tree(self, e, n, r) -> None:
        """A tree: crown radius r [m], crown centre 1.3-2.2 r high, a varied green."""
        rng = self.rng
        tone = _TREE * rng.uniform(0.8, 1.2) + rng.normal(0, 6, 3)
        self.trees.append([e, n, r, r * rng.uniform(1.3, 2.2), *tone])


def _crop_parcel(B: _Builder, angle: float, uniform: bool) -> int:
    rng = B.rng
    ang = angle + (0.0 if rng.random() < 0.6 else math.pi / 2)
    soil = _SOILS[rng.integers(len(_SOILS))]
    kind = rng.random()
    if uniform:
        return B.parcel(Surface.ROWS, LandCover.CROP, [_CROPS[0] * rng.uniform(0.92, 1.05), soil, _CROPS[0]],
                        ang, a=rng.uniform(0.7, 1.0), b=rng.choice([24.0, 30.0, 36.0]), c=0.15,
                        amp=0.92, phase=rng.uniform(0, 30))
    if kind < 0.6:
        crop = _CROPS[rng.integers(len(_CROPS))]
        return B.parcel(Surface.ROWS, LandCover.CROP, [crop, soil, _CROPS[rng.integers(len(_CROPS))]], ang,
                        a=rng.uniform(0.75, 2.8), b=rng.choice([18.0, 20.0, 24.0, 28.0]),
                        c=rng.uniform(0.3, 1.0), amp=rng.uniform(0.45, 0.9), phase=rng.uniform(0, 30))
    if kind < 0.78:
        return B.parcel(Surface.FURROWS, LandCover.BARE_SOIL, [soil, soil * 0.7], ang,
                        a=rng.uniform(0.8, 1.6))
    if kind < 0.9:
        return B.parcel(Surface.STUBBLE, LandCover.CROP, [[110, 178, 208], soil], ang,
                        a=rng.uniform(5.0, 9.0), b=rng.choice([18.0, 24.0]), phase=rng.uniform(0, 30))
    return B.parcel(Surface.GRASS, LandCover.GRASS, [[62, 140, 96], [92, 150, 160]], ang,
                    a=rng.choice([0.0, 0.0, 6.0]))


def _farmland(B: _Builder, u0, u1, v0, v1, angle, cfg: TerrainConfig, uniform: bool) -> None:
    rng = B.rng
    verge = B.parcel(Surface.GRASS, LandCover.GRASS, [[66, 130, 100], [96, 146, 150]], angle)
    B.poly(verge, _rect((u0 + u1) / 2, (v0 + v1) / 2, u1 - u0, v1 - v0, angle))
    track = B.parcel(Surface.DIRT, LandCover.TRACK, [[108, 140, 165]])
    cells = [(u0, u1, v0, v1, 0)]
    leaves = []
    while cells:
        a0, a1, b0, b1, depth = cells.pop()
        limit = rng.uniform(*cfg.field_size)
        if uniform or max(a1 - a0, b1 - b0) < limit or depth > 6:
            leaves.append((a0, a1, b0, b1))
            continue
        f = rng.uniform(0.35, 0.65)
        if a1 - a0 > b1 - b0:
            s = a0 + f * (a1 - a0)
            cells += [(a0, s, b0, b1, depth + 1), (s, a1, b0, b1, depth + 1)]
            line = np.array([[s, b0], [s, b1]])
        else:
            s = b0 + f * (b1 - b0)
            cells += [(a0, a1, b0, s, depth + 1), (a0, a1, s, b1, depth + 1)]
            line = np.array([[a0, s], [a1, s]])
        roll = rng.random()
        if roll < 0.35:
            B.line(track, line @ _rot(angle).T, rng.uniform(3.0, 4.5))
        elif roll < 0.6:
            _tree_row(B, line @ _rot(angle).T, rng.uniform(4.0, 7.0), (1.8, 3.2))
    for a0, a1, b0, b1 in leaves:
        pid = _crop_parcel(B, angle, uniform)
        inset = rng.uniform(0.8, 2.0)
        B.poly(pid, _rect((a0 + a1) / 2, (b0 + b1) / 2, a1 - a0 - 2 * inset, b1 - b0 - 2 * inset, angle))
        if not uniform and rng.random() < 0.15:
            e, n = _rot(angle) @ [rng.uniform(a0, a1), rng.uniform(b0, b1)]
            B.tree(e, n, rng.uniform(3.0, 5.0))


def _tree_row(B: _Builder, pts: np.ndarray, spacing: float, radius: tuple[float, float]) -> None:
    rng = B.rng
    d = pts[1] - pts[0]
    length = float(np.hypot(*d))
    for s in np.arange(rng.uniform(0, spacing), length, spacing):
        if rng.random() < 0.85:
            p = pts[0] + d * s / length + rng.normal(0, 0.8, 2)
            B.tree(p[0], p[1], rng.uniform(*radius))


def _village(B: _Builder, u0, u1, v0, v1, angle) -> None:
    rng = B.rng
    garden = B.parcel(Surface.GRASS, LandCover.GRASS, [[64, 146, 92], [80, 150, 130]], angle, a=0.0)
    B.poly(garden, _rect((u0 + u1) / 2, (v0 + v1) / 2, u1 - u0, v1 - v0, angle))
    street = B.parcel(Surface.ASPHALT, LandCover.ROAD, [[96, 96, 100]])
    R = _rot(angle)
    spacing = rng.uniform(70.0, 95.0)
    v_lines = np.arange(v0 + spacing / 2, v1 - 20.0, spacing)
    for v in v_lines:
        pts = np.array([[u0, v], [u1, v]]) @ R.T
        B.line(street, pts, 6.0)
        B.markings.append((pts, 0.12, (215, 215, 215), 3.0, 6.0))
        for side in (-1.0, 1.0):
            lot = rng.uniform(18.0, 26.0)
            for u in np.arange(u0 + 12.0, u1 - 12.0, lot):
                if rng.random() < 0.12:
                    continue
                L, Wd = rng.uniform(9.0, 15.0), rng.uniform(8.0, 11.5)
                cv = v + side * (3.0 + rng.uniform(5.0, 8.0) + Wd / 2)
                e, n = R @ [u + lot / 2, cv]
                if not B.clear(e, n, 0.5 * math.hypot(L, Wd) + 1.0):
                    continue
                col = _ROOFS[rng.integers(len(_ROOFS))] * rng.uniform(0.9, 1.1)
                B.buildings.append([e, n, L, Wd, angle + rng.normal(0, 0.03), rng.uniform(5, 8),
                                    float(rng.random() < 0.15), *col])
                back = v + side * (3.0 + 14.0 + Wd + rng.uniform(2, 10))
                if rng.random() < 0.12:  # a pool, or garden trees
                    e, n = R @ [u + lot / 2, back]
                    B.pools.append([e, n, rng.uniform(6, 10), rng.uniform(3.5, 5), angle])
                    continue
                for _ in range(rng.integers(0, 3)):
                    e, n = R @ [u + rng.uniform(2, lot - 2), back + rng.normal(0, 3)]
                    B.tree(e, n, rng.uniform(2.0, 4.0))


def _industrial(B: _Builder, u0, u1, v0, v1, angle) -> None:
    rng = B.rng
    yard = B.parcel(Surface.PAVED, LandCover.PAVED, [[150, 152, 155]], angle, a=rng.uniform(4.0, 6.0))
    B.poly(yard, _rect((u0 + u1) / 2, (v0 + v1) / 2, u1 - u0, v1 - v0, angle))
    lot_pid = B.parcel(Surface.ASPHALT, LandCover.ROAD, [[88, 88, 92]])
    R = _rot(angle)
    u = u0 + 15.0
    while u < u1 - 40.0:
        L = rng.uniform(30.0, 90.0)
        Wd = rng.uniform(20.0, 50.0)
        if u + L > u1 - 15.0:
            break
        v = v0 + 15.0
        while v < v1 - 30.0:
            if v + Wd > v1 - 15.0:
                break
            e, n = R @ [u + L / 2, v + Wd / 2]
            if not B.clear(e, n, 0.5 * math.hypot(L, Wd) + 2.0):
                pass
            elif rng.random() < 0.65:
                B.buildings.append([e, n, L, Wd, angle, rng.uniform(7, 14), 1.0,
                                    *(np.array([188, 188, 184]) * rng.uniform(0.85, 1.08))])
            else:
                _parking(B, lot_pid, u + L / 2, v + Wd / 2, L, Wd, angle)
            v += Wd + rng.uniform(12.0, 25.0)
        u += L + rng.uniform(12.0, 25.0)


def _parking(B: _Builder, pid: int, cu, cv, L, Wd, angle) -> None:
    rng = B.rng
    R = _rot(angle)
    B.poly(pid, _rect(cu, cv, L, Wd, angle))
    stall, depth = 2.6, 5.0
    for row_v in np.arange(cv - Wd / 2 + 1.0, cv + Wd / 2 - depth, 2 * depth + 6.0):
        for side, v_base in ((1.0, row_v), (-1.0, row_v + 2 * depth)):
            for u in np.arange(cu - L / 2 + 1.0, cu + L / 2 - stall, stall):
                B.markings.append((np.array([[u, v_base], [u, v_base + side * depth]]) @ R.T,
                                   0.12, (225, 225, 225), 0.0, 0.0))
                if rng.random() < 0.55:
                    e, n = R @ [u + stall / 2, v_base + side * depth / 2]
                    B.cars.append([e, n, 4.5, 1.8, angle + math.pi / 2 + rng.normal(0, 0.04),
                                   *_CARS[rng.integers(len(_CARS))], pid])


def _block(B: _Builder, kind: District, u0, u1, v0, v1, angle, cfg: TerrainConfig) -> None:
    rng = B.rng
    cu, cv, lu, lv = (u0 + u1) / 2, (v0 + v1) / 2, u1 - u0, v1 - v0
    if kind is District.FARMLAND:
        _farmland(B, u0, u1, v0, v1, angle, cfg, rng.random() < cfg.uniform_field_share)
    elif kind is District.VILLAGE:
        _village(B, u0, u1, v0, v1, angle)
    elif kind is District.INDUSTRIAL:
        _industrial(B, u0, u1, v0, v1, angle)
    elif kind is District.ORCHARD:  # grass headland, regular tree grid
        head = B.parcel(Surface.GRASS, LandCover.GRASS, [[70, 138, 104], [90, 146, 140]], angle)
        B.poly(head, _rect(cu, cv, lu, lv, angle))
        ang = angle + (0.0 if rng.random() < 0.5 else math.pi / 2)
        sp = rng.uniform(4.5, 7.0)
        orch = B.parcel(Surface.ORCHARD, LandCover.ORCHARD, [_TREE * 1.05, [70, 140, 100], [64, 92, 120]],
                        ang, a=sp * rng.uniform(0.7, 1.0), b=sp, c=sp * rng.uniform(0.28, 0.38), amp=0.03,
                        height=rng.uniform(2.0, 3.5))
        B.poly(orch, _rect(cu, cv, lu - 14.0, lv - 14.0, angle))
    elif kind is District.SOLAR:  # east-west panel rows facing south
        gravel = B.parcel(Surface.SCRUB, LandCover.SCRUB, [[135, 152, 168], [70, 96, 92]], amp=0.05)
        B.poly(gravel, _rect(cu, cv, lu, lv, angle))
        pitch = rng.uniform(7.0, 10.0)
        panel = B.parcel(Surface.SOLAR, LandCover.SOLAR, [[92, 58, 40], [140, 150, 162], [170, 170, 170]],
                         0.0, a=pitch, b=rng.uniform(24.0, 40.0), c=pitch * rng.uniform(0.45, 0.6),
                         height=1.3)
        B.poly(panel, _rect(cu, cv, lu - 20.0, lv - 20.0, angle))
        track = B.parcel(Surface.DIRT, LandCover.TRACK, [[120, 146, 168]])
        B.line(track, np.array([[cu, v0 + 10], [cu, v1 - 10]]) @ _rot(angle).T, 5.0)
    elif kind is District.FOREST:
        floor = B.parcel(Surface.FOREST_FLOOR, LandCover.FOREST, [[40, 64, 52]])
        B.poly(floor, _rect(cu, cv, lu, lv, angle))
        R = _rot(angle)
        sp = rng.uniform(4.5, 6.0)
        gu, gv = np.meshgrid(np.arange(u0 + 4, u1 - 4, sp), np.arange(v0 + 4, v1 - 4, sp))
        pts = np.column_stack([gu.ravel(), gv.ravel()]) + rng.uniform(-0.45, 0.45, (gu.size, 2)) * sp
        keep = rng.random(len(pts)) < 0.9
        for e, n in pts[keep] @ R.T:
            B.tree(e, n, rng.uniform(2.2, 4.0))
    elif kind is District.SCRUB:
        scrub = B.parcel(Surface.SCRUB, LandCover.SCRUB, [[128, 160, 186], [62, 92, 88]],
                         amp=rng.uniform(0.1, 0.3))
        B.poly(scrub, _rect(cu, cv, lu, lv, angle))
        for _ in range(rng.integers(3, 12)):
            e, n = _rot(angle) @ [rng.uniform(u0, u1), rng.uniform(v0, v1)]
            B.tree(e, n, rng.uniform(2.0, 4.0))
    else:  # District.LAKE: a lake in a meadow
        meadow = B.parcel(Surface.GRASS, LandCover.GRASS, [[68, 138, 98], [94, 150, 150]], angle)
        B.poly(meadow, _rect(cu, cv, lu, lv, angle))
        radius = 0.38 * min(lu, lv) * rng.uniform(0.7, 1.0)
        centre = _rot(angle) @ [cu, cv]
        while radius > 25.0 and not B.clear(centre[0], centre[1], radius + 8.0):
            radius *= 0.8  # keep the lake off the river and the highway
        if radius <= 25.0:
            return
        phi = np.linspace(0, 2 * math.pi, 96, endpoint=False)
        k = np.arange(2, 6)
        amps, phases = rng.normal(0, 0.12, 4) / k, rng.uniform(0, 6, 4)
        wob = (amps[:, None] * np.sin(k[:, None] * phi + phases[:, None])).sum(0)
        rr = radius * (1 + wob) * np.array([[1.0], [rng.uniform(0.6, 1.0)]])
        pts = (np.stack([rr[0] * np.cos(phi), rr[1] * np.sin(phi)], 1) + [cu, cv]) @ _rot(angle).T
        sand = B.parcel(Surface.DIRT, LandCover.TRACK, [[125, 160, 180]])
        B.line(sand, np.vstack([pts, pts[:1]]), 6.0)
        water = B.parcel(Surface.WATER, LandCover.WATER, [[78, 64, 34]])
        B.poly(water, pts)
        for p in pts[::3]:
            if rng.random() < 0.5:
                q = p + (p - pts.mean(0)) / np.hypot(*(p - pts.mean(0))) * rng.uniform(6, 15)
                B.tree(q[0], q[1], rng.uniform(2.0, 4.0))


def _meander(rng, extent, step: float) -> np.ndarray:
    """A river centre line crossing the whole extent: heading = mean + meander sine + slow wander."""
    e0, e1, n0, n1 = extent
    diag = math.hypot(e1 - e0, n1 - n0)
    n = int(2.5 * diag / step) + 2
    s = np.arange(n) * step
    wander = np.cumsum(rng.normal(0.0, 0.01, n))
    wander -= np.linspace(0.0, wander[-1], n)
    hd = rng.uniform(0, 2 * math.pi) + rng.uniform(0.4, 0.8) * np.sin(2 * math.pi * s / rng.uniform(250, 500)
                                                                        + rng.uniform(0, 6)) + wander
    pts = np.cumsum(np.column_stack([np.cos(hd), np.sin(hd)]) * step, 0)
    centre = np.array([(e0 + e1) / 2, (n0 + n1) / 2]) + rng.uniform(-0.2, 0.2, 2) * [e1 - e0, n1 - n0]
    return pts - pts[n // 2] + centre


def _grid_lines(rng, lo, hi, spacing: tuple[float, float]) -> np.ndarray:
    out = [lo - rng.uniform(0, spacing[0])]
    while out[-1] < hi:
        out.append(out[-1] + rng.uniform(*spacing))
    return np.array(out)


def generate_layout(extent_en: tuple[float, float, float, float], rng: np.random.Generator,
                    cfg: TerrainConfig = TerrainConfig()) -> TerrainSpec:
    """Draw the layout (geometry and summer appearance) covering ``extent_en`` [m]."""
    e0, e1, n0, n1 = _check_extent(extent_en)
    B = _Builder(rng)
    B.parcel(Surface.SCRUB, LandCover.SCRUB, [[128, 160, 186], [62, 92, 88]], amp=0.15)  # pid 0: background
    angle = math.radians(rng.uniform(-cfg.grid_angle_max_deg, cfg.grid_angle_max_deg))
    corners = np.array([[e0, n0], [e1, n0], [e1, n1], [e0, n1]]) @ _rot(angle)  # -> (u, v)
    us = _grid_lines(rng, corners[:, 0].min(), corners[:, 0].max(), cfg.block_size)
    vs = _grid_lines(rng, corners[:, 1].min(), corners[:, 1].max(), cfg.block_size)
    R = _rot(angle)
    blocks, inside, dist = [], [], []
    for i, j in np.ndindex(len(us) - 1, len(vs) - 1):  # the cells that overlap the extent
        c = np.array([[us[i], vs[j]], [us[i + 1], vs[j]], [us[i + 1], vs[j + 1]], [us[i], vs[j + 1]]]) @ R.T
        if c[:, 0].max() > e0 and c[:, 0].min() < e1 and c[:, 1].max() > n0 and c[:, 1].min() < n1:
            blocks.append((i, j))
            inside.append(c[:, 0].min() >= e0 and c[:, 0].max() <= e1
                          and c[:, 1].min() >= n0 and c[:, 1].max() <= n1)
            dist.append(float(np.hypot(*(c.mean(0) - [(e0 + e1) / 2, (n0 + n1) / 2]))))
    # Every district type with a weight goes first to a block wholly inside (random ones),
    # else to the blocks nearest the centre; the others are drawn by weight.
    inside_idx = np.flatnonzero(inside)
    order = list(rng.permutation(inside_idx)) + sorted(set(range(len(blocks))) - set(inside_idx.tolist()),
                                                        key=lambda k: dist[k])
    w = np.asarray(cfg.district_weights, float)
    kinds = np.asarray(rng.choice(8, size=len(blocks), p=w / w.sum()))
    for k, kind in zip(order, rng.permutation(np.flatnonzero(w > 0))):
        kinds[k] = kind
    river = _meander(rng, (e0, e1, n0, n1), 10.0) if cfg.river else None
    width = rng.uniform(10.0, 18.0)
    if river is not None:
        B.corridors.append((river, width / 2 + 5.0))
    if cfg.highway:
        a = angle + math.radians(rng.uniform(30, 60)) * rng.choice([-1, 1])
        s = np.arange(-1.0, 1.0, 0.01) * math.hypot(e1 - e0, n1 - n0)
        off = 25.0 * np.sin(s / rng.uniform(300, 600) + rng.uniform(0, 6))
        c0 = np.array([(e0 + e1) / 2, (n0 + n1) / 2]) + rng.uniform(-0.25, 0.25, 2) * [e1 - e0, n1 - n0]
        d, nrm = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        highway = c0 + s[:, None] * d + off[:, None] * nrm
        B.corridors.append((highway, 7.5))
    half = 4.0
    for k, (i, j) in enumerate(blocks):
        _block(B, District(int(kinds[k])), us[i] + half, us[i + 1] - half, vs[j] + half, vs[j + 1] - half,
               angle, cfg)
    if river is not None:
        bank = B.parcel(Surface.GRASS, LandCover.GRASS, [[72, 128, 110], [100, 140, 150]])
        water = B.parcel(Surface.WATER, LandCover.WATER, [[84, 74, 44]])
        B.line(bank, river, width + 10.0)
        B.line(water, river, width)
    street = B.parcel(Surface.ASPHALT, LandCover.ROAD, [[100, 100, 104]])
    dirt = B.parcel(Surface.DIRT, LandCover.TRACK, [[112, 142, 166]])
    v_lo, v_hi, u_lo, u_hi = vs[0], vs[-1], us[0], us[-1]
    segs = [np.array([[u, v_lo], [u, v_hi]]) for u in us] + [np.array([[u_lo, v], [u_hi, v]]) for v in vs]
    for seg in segs:
        pts = seg @ R.T
        if rng.random() < 0.7:
            B.line(street, pts, 7.0)
            B.markings.append((pts, 0.12, (220, 220, 220), 3.0, 9.0))
        else:
            B.line(dirt, pts, 4.0)
    if cfg.highway:
        hw = B.parcel(Surface.ASPHALT, LandCover.ROAD, [[82, 82, 86]])
        pts = highway
        B.line(hw, pts, 15.0)
        tang = np.gradient(pts, axis=0)
        nv = np.column_stack([-tang[:, 1], tang[:, 0]]) / np.hypot(tang[:, 0], tang[:, 1])[:, None]
        yellow, white = (40, 190, 225), (225, 225, 225)
        for o, colour, dash in ((0.15, yellow, 0.0), (-0.15, yellow, 0.0), (7.0, white, 0.0),
                                (-7.0, white, 0.0), (3.6, white, 3.0), (-3.6, white, 3.0)):
            B.markings.append((pts + o * nv, 0.15, colour, dash, 9.0))
    return _finish(B, (e0, e1, n0, n1), cfg)


def _finish(B: _Builder, extent, cfg: TerrainConfig) -> TerrainSpec:
    """Pack the builder; drop objects standing on water or roads (cars: on water)."""
    def arr(x, k):
        return np.asarray(x, float).reshape(-1, k)
    spec = TerrainSpec(extent, np.asarray(B.surface, np.uint8), np.asarray(B.label, np.uint8),
                       np.asarray(B.params, np.float32), np.asarray(B.colours, np.float32), B.shapes,
                       arr(B.buildings, 10), arr(B.trees, 7), arr(B.cars, 9), arr(B.pools, 5), B.markings,
                       cfg.sun_azimuth_deg, cfg.sun_elevation_deg)
    res = 1.0  # distance [m] to the nearest road / water pixel on a 1 m raster
    pid = _raster_parcels(spec, res)
    surf = spec.surface[pid]
    water = surf == Surface.WATER
    road = np.isin(surf, [Surface.ASPHALT, Surface.DIRT])
    dist_any = cv2.distanceTransform((~(water | road)).astype(np.uint8), cv2.DIST_L2, 5) * res
    dist_water = cv2.distanceTransform((~water).astype(np.uint8), cv2.DIST_L2, 5) * res

    def keep(dist, obj, reach_of):
        """Objects inside the extent (30 m slack) farther than reach_of(obj) [m] from any masked pixel."""
        obj = obj[(obj[:, 0] > extent[0] - 30) & (obj[:, 0] < extent[1] + 30)
                  & (obj[:, 1] > extent[2] - 30) & (obj[:, 1] < extent[3] + 30)]
        c, r = _to_px(extent, res, obj[:, 0], obj[:, 1])
        c = np.clip(np.rint(c).astype(int), 0, dist.shape[1] - 1)
        r = np.clip(np.rint(r).astype(int), 0, dist.shape[0] - 1)
        return obj[dist[r, c] > reach_of(obj)]

    def half_diag(o):
        return 0.5 * np.hypot(o[:, 2], o[:, 3]) + 1.0
    object.__setattr__(spec, "buildings", keep(dist_any, spec.buildings, half_diag))
    object.__setattr__(spec, "trees", keep(dist_any, spec.trees, lambda o: 0.8 * o[:, 2]))
    object.__setattr__(spec, "pools", keep(dist_any, spec.pools, half_diag))
    cars = keep(dist_water, spec.cars, lambda o: 3.0)
    c, r = _to_px(extent, res, cars[:, 0], cars[:, 1])
    c = np.clip(np.rint(c).astype(int), 0, pid.shape[1] - 1)
    r = np.clip(np.rint(r).astype(int), 0, pid.shape[0] - 1)
    object.__setattr__(spec, "cars", cars[pid[r, c] == cars[:, 8]][:, :8])  # only on their own lot
    return spec
