"""Procedural nadir ground for the survey flight: a land-cover layout painted into a texture.

:func:`build_terrain` draws a :class:`TerrainSpec` (the *layout*: a rotated grid of
section roads, a highway, a river, blocks of farmland split into fields, villages,
industrial estates, orchards, solar farms, forests, scrub and lakes, plus
buildings, trees, parked cars and road markings, each with its appearance) and
paints it with :func:`paint` into a north-up BGR raster and a :class:`LandCover`
label raster on the same grid. Surfaces are closed-form functions of the ENU
position (crop rows, tramlines, furrows, windrows, orchard and solar grids,
value noise sampled from world-anchored lattices), so the same layout can be
painted at any ground sampling distance: the satellite rendition
(:mod:`vgnav.sim.satmap_sim`) repaints it with another season and sun.
Repetitive, genuinely hard areas are there on purpose: large uniform fields
(block-sized, faint rows, regular tramlines), orchards and solar farms.

Frames and rasters: world ENU [m], ground = plane U = 0. Raster row 0 is the north
edge, column 0 the west edge; pixel (c, r) centre = (east0 + (c + .5) gsd,
north0 - (r + .5) gsd) (the :class:`vgnav.vision.render.GroundTexture` convention).
Sun azimuth: compass degrees (clockwise from north) of the direction *to* the sun.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np

from vgnav.errors import VgnavError
from vgnav.vision.camera import PinholeCamera
from vgnav.vision.render import GroundTexture, render_ground

__all__ = ["DEFAULT_TERRAIN_GSD", "District", "LandCover", "Surface", "SurveyTerrainFactory", "TerrainConfig",
           "TerrainScene", "TerrainSpec", "build_terrain", "generate_layout", "paint", "paint_bands",
           "path_extent", "view_radius"]

DEFAULT_TERRAIN_GSD = 0.26
"""Texture GSD [m/px]: half the 0.52 m/px satellite map (exact 2x area resampling); a 640 px
view at 100-300 m sees 0.15-0.5 m/px (the renderer's mip levels take over above 0.26)."""

_SHIFT = 3                # fixed-point bits for cv2 drawing (1/8 px)
_SCALE = float(1 << _SHIFT)


class LandCover(enum.IntEnum):
    """Values of the label raster (uint8)."""

    UNKNOWN = 0
    WATER = 1
    CROP = 2
    BARE_SOIL = 3
    GRASS = 4
    ORCHARD = 5
    SOLAR = 6
    FOREST = 7      # forest floor between crowns
    TREES = 8       # tree crowns
    BUILDING = 9
    ROAD = 10       # asphalt: roads, streets, parking
    TRACK = 11      # dirt tracks and sand
    SCRUB = 12
    PAVED = 13      # concrete yards


class Surface(enum.IntEnum):
    """How a parcel is painted (its texture model); a season change may swap it."""

    ROWS = 0
    FURROWS = 1
    STUBBLE = 2
    GRASS = 3
    SCRUB = 4
    ORCHARD = 5
    SOLAR = 6
    FOREST_FLOOR = 7
    PAVED = 8
    ASPHALT = 9
    DIRT = 10
    WATER = 11


class District(enum.IntEnum):
    """Block types between the section roads (index of ``TerrainConfig.district_weights``)."""

    FARMLAND = 0
    VILLAGE = 1
    INDUSTRIAL = 2
    ORCHARD = 3
    SOLAR = 4
    FOREST = 5
    SCRUB = 6
    LAKE = 7


# Columns of TerrainSpec.params.
ANG, PA, PB, PC, AMP, PHS, HGT, BRI = range(8)


@dataclass(frozen=True)
class TerrainConfig:
    """Layout options (lengths in metres).

    Attributes:
        block_size: range of the section-road spacing [m].
        field_size: fields are split until their longer side is below a draw from this range [m].
        grid_angle_max_deg: the section grid is rotated by up to this from east [deg].
        district_weights: relative frequency of each :class:`District` (in its order);
            every type with a weight first gets one block wholly inside the extent
            (when there are enough), the other blocks are drawn by weight.
        uniform_field_share: share of farmland blocks left as one large uniform field.
        highway, river: draw a four-lane highway / a meandering river across the area.
        sun_azimuth_deg, sun_elevation_deg: the views' sun (compass azimuth toward the sun).
        strip_rows: rows painted at a time (bounds the painter's working memory).
        max_pixels: refuse textures larger than this.
    """

    block_size: tuple[float, float] = (260.0, 460.0)
    field_size: tuple[float, float] = (80.0, 220.0)
    grid_angle_max_deg: float = 20.0
    district_weights: tuple[float, ...] = (0.52, 0.1, 0.05, 0.04, 0.04, 0.08, 0.11, 0.06)
    uniform_field_share: float = 0.3
    highway: bool = True
    river: bool = True
    sun_azimuth_deg: float = 140.0
    sun_elevation_deg: float = 52.0
    strip_rows: int = 64
    max_pixels: float = 150e6

    def __post_init__(self) -> None:
        for name in ("block_size", "field_size"):
            lo, hi = getattr(self, name)
            if not (0.0 < lo <= hi and math.isfinite(hi)):
                raise VgnavError(f"TerrainConfig.{name} must be a range 0 < lo <= hi, got {(lo, hi)}")
        w = np.asarray(self.district_weights, float)
        if w.shape != (8,) or np.any(w < 0) or w.sum() <= 0:
            raise VgnavError("TerrainConfig.district_weights needs 8 non-negative weights "
                             f"(farmland, village, industrial, orchard, solar, forest, scrub, lake), got {w}")
        if not 0.0 <= self.uniform_field_share <= 1.0:
            raise VgnavError("TerrainConfig.uniform_field_share must be in [0, 1], "
                             f"got {self.uniform_field_share}")
        if not 5.0 <= self.sun_elevation_deg <= 90.0:
            raise VgnavError("TerrainConfig.sun_elevation_deg must be in [5, 90], "
                             f"got {self.sun_elevation_deg}")
        if self.strip_rows < 8:
            raise VgnavError(f"TerrainConfig.strip_rows must be >= 8, got {self.strip_rows}")


@dataclass(frozen=True, eq=False)
class TerrainSpec:
    """The layout and its appearance, in world ENU metres (paintable at any GSD).

    Attributes:
        extent_en: (east_min, east_max, north_min, north_max) [m].
        surface, label, params, colours: per parcel (P,): :class:`Surface`, :class:`LandCover`,
            (P, 8) float32 [angle rad, a, b, c, amp, phase, height m, brightness], (P, 3, 3) BGR.
        shapes: ``(pid, kind, points (K, 2) ENU, width_m)`` in drawing order; kind 0 = filled
            polygon, 1 = polyline ``width_m`` wide.
        buildings: (M, 10) [e, n, length, width, angle rad, height, flat roof 0/1, b, g, r].
        trees: (T, 7) [e, n, crown radius, crown centre height, b, g, r].
        cars: (C, 8) [e, n, length, width, angle, b, g, r]. pools: (Q, 5) [e, n, length, width, angle].
        markings: ``(points (K, 2), width_m, bgr, dash_m or 0, gap_m)`` painted lines.
        sun_azimuth_deg, sun_elevation_deg: the sun (compass azimuth toward it).
    """

    extent_en: tuple[float, float, float, float]
    surface: np.ndarray
    label: np.ndarray
    params: np.ndarray
    colours: np.ndarray
    shapes: list
    buildings: np.ndarray
    trees: np.ndarray
    cars: np.ndarray
    pools: np.ndarray
    markings: list
    sun_azimuth_deg: float
    sun_elevation_deg: float

    def shadow_vector(self) -> np.ndarray:
        """Horizontal (E, N) shadow displacement per metre of height."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return -np.array([math.sin(az), math.cos(az)]) / math.tan(el)

    def sun_dir(self) -> np.ndarray:
        """Unit ENU vector toward the sun."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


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


def _rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _rect(cu, cv, lu, lv, angle) -> np.ndarray:
    """ENU corners of a rectangle centred at (cu, cv) in a frame rotated by ``angle``."""
    loc = np.array([[-lu, -lv], [lu, -lv], [lu, lv], [-lu, lv]]) / 2.0 + [cu, cv]
    return loc @ _rot(angle).T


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


# ----------------------------------------------------------------------------- rasters
def _check_extent(extent) -> tuple[float, float, float, float]:
    try:
        e0, e1, n0, n1 = (float(x) for x in extent)
    except (TypeError, ValueError):
        raise VgnavError("extent must be (east_min, east_max, north_min, north_max) in metres, "
                         f"got {extent!r}") from None
    if not all(map(math.isfinite, (e0, e1, n0, n1))) or e1 <= e0 or n1 <= n0:
        raise VgnavError(f"extent needs finite east_min < east_max and north_min < north_max, got {extent!r}")
    if max(e1 - e0, n1 - n0) > 12000.0:
        raise VgnavError(f"extent {extent!r} is over 12 km on a side; the procedural terrain is for "
                         "a survey area")
    return e0, e1, n0, n1


def _grid_shape(extent, gsd: float) -> tuple[int, int]:
    e0, e1, n0, n1 = extent
    return int(math.ceil((n1 - n0) / gsd - 1e-6)), int(math.ceil((e1 - e0) / gsd - 1e-6))


def _to_px(extent, gsd: float, e, n):
    """ENU -> (column, row) with pixel centres at integers."""
    return (np.asarray(e) - extent[0]) / gsd - 0.5, (extent[3] - np.asarray(n)) / gsd - 0.5


def _fixed(extent, gsd: float, pts) -> np.ndarray:
    c, r = _to_px(extent, gsd, np.asarray(pts)[:, 0], np.asarray(pts)[:, 1])
    return np.rint(np.column_stack([c, r]) * _SCALE).astype(np.int32)


def _raster_parcels(spec: TerrainSpec, gsd: float, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) uint16 parcel ids on the grid of ``spec.extent_en`` (top-left anchored)."""
    pid = np.zeros(shape or _grid_shape(spec.extent_en, gsd), np.uint16)
    for p, kind, pts, width in spec.shapes:
        q = _fixed(spec.extent_en, gsd, pts)
        if kind == 0:
            cv2.fillPoly(pid, [q], int(p), cv2.LINE_8, _SHIFT)
        else:
            cv2.polylines(pid, [q], False, int(p), max(1, round(width / gsd)), cv2.LINE_8, _SHIFT)
    return pid


class _Noise:
    """World-anchored value noise: uniform lattices at fixed spacings, sampled bicubically."""

    SCALES = (60.0, 15.0, 3.0, 0.9, 0.45)

    def __init__(self, rng: np.random.Generator, extent) -> None:
        e0, e1, n0, n1 = extent
        self.origin = []
        self.lat = []
        for s in self.SCALES:
            pad = 4 * s + 20.0
            self.origin.append((e0 - pad, n1 + pad, s))
            shape = (int((n1 - n0 + 2 * pad) / s) + 2, int((e1 - e0 + 2 * pad) / s) + 2)
            self.lat.append(rng.uniform(-1.0, 1.0, shape).astype(np.float32))

    def _remap(self, k: int, mx: np.ndarray, my: np.ndarray, cubic: bool = True) -> np.ndarray:
        interp = cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR
        return cv2.remap(self.lat[k], mx, my, interp, borderMode=cv2.BORDER_REFLECT)

    def grid(self, k: int, e: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Noise octave ``k`` on the grid of 1-D east (W,) and north (h,) coordinates -> (h, W)."""
        ex, ny, s = self.origin[k]
        shape = (n.size, e.size)
        mx = np.ascontiguousarray(np.broadcast_to(((e - ex) / s).astype(np.float32), shape))
        my = np.ascontiguousarray(np.broadcast_to(((ny - n) / s).astype(np.float32)[:, None], shape))
        return self._remap(k, mx, my, cubic=s > 2.0)  # fine octaves: a texel or two, linear suffices

    def at(self, k: int, e: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Noise octave ``k`` at ENU points (any shape; roughly in [-1, 1])."""
        ex, ny, s = self.origin[k]
        e, n = np.asarray(e), np.asarray(n)
        shape = np.broadcast_shapes(e.shape, n.shape)
        mx = np.broadcast_to((e - ex) / s, shape).astype(np.float32)
        my = np.broadcast_to((ny - n) / s, shape).astype(np.float32)
        if mx.ndim != 2:
            size = mx.size
            width = 4096
            rows = max(1, -(-size // width))
            mx = np.resize(mx.ravel(), (rows, width))
            my = np.resize(my.ravel(), (rows, width))
            return self._remap(k, mx, my).ravel()[:size].reshape(shape)
        return self._remap(k, mx, my)


# ----------------------------------------------------------------------------- surfaces
def _ss(lo, hi, x):
    """Smoothstep from 0 at ``lo`` to 1 at ``hi`` (lo > hi flips it)."""
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _fade(period, gsd: float):
    """Contrast of a periodic pattern: 1 above 4 px per period, 0 at 2 px (no aliasing)."""
    return np.clip(period / (2.0 * gsd) - 1.0, 0.0, 1.0)


@dataclass
class _Px:
    """The pixels of one surface in a strip: ENU (float32, K), parcel params/colours, noise octaves."""

    e: np.ndarray
    n: np.ndarray
    prm: np.ndarray
    col: np.ndarray
    cs: np.ndarray      # (K, 2) cos, sin of the parcel angle
    q: list
    gsd: float
    spec: TerrainSpec
    noise: _Noise

    def uv(self):
        c, s = self.cs[:, 0], self.cs[:, 1]
        return c * self.e + s * self.n, -s * self.e + c * self.n

    def rotate(self, vec):
        """An ENU vector (2,) in each pixel's parcel frame."""
        c, s = self.cs[:, 0], self.cs[:, 1]
        a, b = np.float32(vec[0]), np.float32(vec[1])
        return c * a + s * b, -s * a + c * b

    def shadow_uv(self):
        return self.rotate(self.spec.shadow_vector())

    def shade(self, *w):
        return (self.prm[:, BRI] * (1.0 + sum(wi * qi for wi, qi in zip(w, self.q))))[:, None]


def _tram(v, b, phase):
    b = np.maximum(b, 1.0)
    d = np.abs(np.mod(v + phase, b) - b / 2)
    return _ss(0.35, 0.15, np.abs(d - 0.9))


def _s_rows(x: _Px):
    u, v = x.uv()
    a, var = x.prm[:, PA], x.prm[:, PC]
    row = np.cos(2 * np.pi * v / a) * _fade(a, x.gsd)
    tram = _tram(v, x.prm[:, PB], x.prm[:, PHS])
    n1, n2 = x.q[0], x.q[1]
    cover = np.clip(x.prm[:, AMP] + var * (0.22 * n1 + 0.15 * n2) + 0.2 * row, 0, 1) * (1 - 0.8 * tram)
    crop = x.col[:, 0] + (x.col[:, 2] - x.col[:, 0]) * (0.35 * np.clip(0.5 + var * n1, 0, 1))[:, None]
    return (x.col[:, 1] + (crop - x.col[:, 1]) * cover[:, None]) * x.shade(0, 0, 0.05, 0.06, 0.05)


def _s_furrows(x: _Px):
    u, v = x.uv()
    ridge = np.sin(2 * np.pi * v / x.prm[:, PA]) * _fade(x.prm[:, PA], x.gsd)
    m = np.clip(0.5 + 0.6 * x.q[0] + 0.3 * x.q[1], 0, 1)[:, None]
    soil = x.col[:, 0] + (x.col[:, 1] - x.col[:, 0]) * m
    return soil * (x.shade(0, 0, 0.05, 0.1, 0.07) + 0.14 * ridge[:, None])


def _s_stubble(x: _Px):
    u, v = x.uv()
    a = x.prm[:, PA]
    wr = _ss(1.0, 0.5, np.abs(np.mod(v + x.prm[:, PHS], a) - a / 2))
    tram = _tram(v, x.prm[:, PB], x.prm[:, PHS])
    straw = x.col[:, 0] * (1 + 0.12 * wr)[:, None]
    m = np.clip(0.2 + 0.2 * x.q[1] + 0.15 * x.q[0] + 0.5 * tram, 0, 1)[:, None]
    return (straw + (x.col[:, 1] - straw) * m) * x.shade(0, 0, 0.04, 0.06, 0.06)


def _s_grass(x: _Px):
    u, v = x.uv()
    a = x.prm[:, PA]
    stripe = np.where(a > 0, np.tanh(3 * np.sin(np.pi * u / np.maximum(a, 1e-3))), 0.0)
    m = np.clip(0.35 + 0.5 * x.q[0] + 0.3 * x.q[1], 0, 1)[:, None]
    base = x.col[:, 0] + (x.col[:, 1] - x.col[:, 0]) * m
    return base * (x.shade(0, 0, 0.08, 0.07, 0.06) + 0.05 * stripe[:, None])


def _s_scrub(x: _Px):
    sh = x.spec.shadow_vector()
    bush_noise = x.noise.at(3, x.e * 0.6 + 13.1, x.n * 0.6 - 7.7)
    shad_noise = x.noise.at(3, (x.e - sh[0]) * 0.6 + 13.1, (x.n - sh[1]) * 0.6 - 7.7)
    t = 0.72 - x.prm[:, AMP]
    bush = _ss(t, t + 0.1, bush_noise)[:, None]
    shadow = _ss(t, t + 0.1, shad_noise)[:, None]
    ground = x.col[:, 0] * x.shade(0, 0.05, 0.05, 0.06, 0.04) * (1 - 0.45 * shadow * (1 - bush))
    return ground + (x.col[:, 1] * (1 + 0.12 * x.q[4])[:, None] - ground) * bush


def _hash(i, j, salt):
    """Deterministic pseudo-random [0, 1) per integer lattice cell (i, j float arrays)."""
    h = (i.astype(np.int32) * np.int32(73856093)) ^ (j.astype(np.int32) * np.int32(19349663)) ^ np.int32(salt)
    h = (h.view(np.uint32) * np.uint32(2654435761)) >> np.uint32(8)
    return h.astype(np.float32) * np.float32(1.0 / (1 << 24))


def _crowns(u, v, su, sv, r, miss):
    i, j = np.floor(u / su), np.floor(v / sv)
    du, dv = u - (i + 0.5) * su, v - (j + 0.5) * sv
    rad = r * (0.85 + 0.3 * _hash(i, j, 7))
    present = _hash(i, j, 1) >= miss
    return present, du, dv, rad, np.hypot(du, dv)


def _s_orchard(x: _Px):
    u, v = x.uv()
    su, sv, r, miss, ht = (x.prm[:, k] for k in (PA, PB, PC, AMP, HGT))
    present, du, dv, rad, dist = _crowns(u, v, su, sv, r, miss)
    shu, shv = x.shadow_uv()
    p2, _, _, rad2, dist2 = _crowns(u - shu * ht, v - shv * ht, su, sv, r, miss)
    shadow = (p2 & (dist2 < rad2)).astype(np.float32)[:, None]
    strip = _ss(0.32 * sv, 0.25 * sv, np.abs(dv))[:, None]
    ground = x.col[:, 1] + (x.col[:, 2] - x.col[:, 1]) * strip
    ground = ground * x.shade(0.05, 0, 0.07, 0.07, 0) * (1 - 0.5 * shadow)
    sdu, sdv = x.rotate(x.spec.sun_dir()[:2])
    lit = (du * sdu + dv * sdv) / rad
    crown = x.col[:, 0] * ((0.85 + 0.3 * lit + 0.12 * x.q[4] + 0.08 * x.q[3]) * x.prm[:, BRI])[:, None]
    alpha = (present * np.clip((rad - dist) / max(x.gsd, 0.2), 0, 1))[:, None]
    return ground + (crown - ground) * alpha


def _panels(u, v, pitch, table, width):
    return (np.mod(v, pitch) < width) & (np.mod(u, table) > 0.6)


def _s_solar(x: _Px):
    u, v = x.uv()
    pitch, table, width, ht = (x.prm[:, k] for k in (PA, PB, PC, HGT))
    inside = _panels(u, v, pitch, table, width)
    shu, shv = x.shadow_uv()
    shadow = (_panels(u - shu * ht, v - shv * ht, pitch, table, width) & ~inside).astype(np.float32)[:, None]
    vm = np.mod(v, pitch)
    area = min(1.0, 0.06 / x.gsd)
    lines = np.maximum(_ss(max(x.gsd, 0.1), 0.0, 0.5 - np.abs(np.mod(u, 1.0) - 0.5)),
                       _ss(max(x.gsd, 0.1), 0.0, np.abs(vm - width / 2))) * area
    panel = x.col[:, 0] * (0.9 + 0.2 * vm / width)[:, None] * x.shade(0, 0, 0, 0.03, 0.03)
    panel = panel + (x.col[:, 2] - panel) * lines[:, None]
    ground = x.col[:, 1] * x.shade(0, 0.05, 0.06, 0.06, 0.04) * (1 - 0.55 * shadow)
    return np.where(inside[:, None], panel, ground)


def _s_forest(x: _Px):
    return x.col[:, 0] * x.shade(0, 0.1, 0.15, 0.12, 0.08)


def _s_paved(x: _Px):
    u, v = x.uv()
    a = np.maximum(x.prm[:, PA], 1.0)
    w = max(x.gsd, 0.08)
    joint = np.maximum(_ss(a / 2 - w, a / 2, np.abs(np.mod(u, a) - a / 2)),
                       _ss(a / 2 - w, a / 2, np.abs(np.mod(v, a) - a / 2))) * min(1.0, 0.08 / x.gsd)
    stain = 0.12 * np.clip(x.q[0] - 0.3, 0, 1)
    return x.col[:, 0] * (x.shade(0, 0.05, 0.04, 0.04, 0.03) - (stain + 0.15 * joint)[:, None])


def _s_asphalt(x: _Px):
    return x.col[:, 0] * x.shade(0, 0.04, 0.05, 0.05, 0.04)


def _s_dirt(x: _Px):
    return x.col[:, 0] * x.shade(0, 0.06, 0.08, 0.08, 0.06)


def _s_water(x: _Px):
    return x.col[:, 0] * x.shade(0.04)


_SURFACES = {Surface.ROWS: _s_rows, Surface.FURROWS: _s_furrows, Surface.STUBBLE: _s_stubble,
             Surface.GRASS: _s_grass, Surface.SCRUB: _s_scrub, Surface.ORCHARD: _s_orchard,
             Surface.SOLAR: _s_solar, Surface.FOREST_FLOOR: _s_forest, Surface.PAVED: _s_paved,
             Surface.ASPHALT: _s_asphalt, Surface.DIRT: _s_dirt, Surface.WATER: _s_water}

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


# ----------------------------------------------------------------------------- scene
@dataclass(frozen=True, eq=False)
class TerrainScene:
    """The ground of a survey flight: a north-up texture on U = 0, its labels and layout.

    Attributes:
        texture: the painted ground (:class:`~vgnav.vision.render.GroundTexture`).
        labels: (H, W) uint8 :class:`LandCover` on the texture's grid, or None (user map).
        spec: the layout it was painted from, or None (user map).
    """

    texture: GroundTexture
    labels: np.ndarray | None = None
    spec: TerrainSpec | None = None

    def __post_init__(self) -> None:
        # Build the whole mip chain now: GroundTexture.mip() grows it lazily without a lock,
        # and the camera renders frames from several threads.
        self.texture.mip(32)

    @property
    def layers(self) -> list[GroundTexture]:
        """Ground layers for :func:`vgnav.vision.render.render_ground`."""
        return [self.texture]

    @property
    def extent_en(self) -> tuple[float, float, float, float]:
        return self.texture.extent_en

    @property
    def gsd(self) -> float:
        return self.texture.gsd

    def render(self, camera: PinholeCamera, world_T_cam: np.ndarray, t: float = 0.0,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """Noise-free BGR view of the ground (the scene is static: ``t`` and ``rng`` are unused;
        vignetting and sensor noise belong to the camera model)."""
        return render_ground(self.layers, camera, world_T_cam)

    def label_at(self, east, north) -> np.ndarray:
        """Land cover at ENU points (nearest texel; UNKNOWN outside or without labels)."""
        e, n = np.broadcast_arrays(np.asarray(east, float), np.asarray(north, float))
        out = np.zeros(e.shape, np.uint8)
        if self.labels is None:
            return out
        c, r = self.texture.en_to_pixel(e, n)
        c, r = np.rint(c), np.rint(r)
        h, w = self.labels.shape
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        out[ok] = self.labels[r[ok].astype(int), c[ok].astype(int)]
        return out

    @classmethod
    def from_map_image(cls, image: np.ndarray, east0: float, north0: float, gsd: float) -> TerrainScene:
        """A user-supplied north-up map (BGR or gray uint8) as the ground (no labels, no layout).

        Args:
            image: (H, W, 3) or (H, W) uint8; row 0 = north edge.
            east0, north0: ENU of the outer top-left corner of pixel (0, 0) [m].
            gsd: [m/px].
        """
        return cls(GroundTexture(np.asarray(image), float(east0), float(north0), float(gsd)))


def build_terrain(extent_en: tuple[float, float, float, float], gsd: float = DEFAULT_TERRAIN_GSD,
                  rng: np.random.Generator | None = None,
                  cfg: TerrainConfig = TerrainConfig()) -> TerrainScene:
    """Generate and paint a procedural terrain covering ``extent_en``.

    Args:
        extent_en: (east_min, east_max, north_min, north_max) [m] (see :func:`path_extent`).
        gsd: texture ground sampling distance [m/px].
        rng: the random generator (layout and noise); same seed => identical terrain.
        cfg: layout options.

    Raises:
        VgnavError: bad extent / gsd, or a texture larger than ``cfg.max_pixels``.
    """
    if rng is None:
        raise VgnavError("build_terrain needs an explicit np.random.Generator")
    extent = _check_extent(extent_en)
    if not (math.isfinite(gsd) and gsd > 0):
        raise VgnavError(f"gsd must be a positive number of metres per pixel, got {gsd}")
    H, W = _grid_shape(extent, gsd)
    if H * W > cfg.max_pixels:
        raise VgnavError(f"terrain of {W}x{H} px ({H * W / 1e6:.0f} Mpx) exceeds max_pixels="
                         f"{cfg.max_pixels / 1e6:.0f} Mpx; use a smaller extent or a coarser gsd")
    spec = generate_layout(extent, rng, cfg)
    img, labels = paint(spec, gsd, rng, strip_rows=cfg.strip_rows)
    return TerrainScene(GroundTexture(img, extent[0], extent[3], gsd), labels, spec)


def view_radius(camera: PinholeCamera, height: float, max_tilt_deg: float = 10.0) -> float:
    """Largest horizontal distance [m] from the nadir point to ground seen by a nadir camera.

    Corner rays of ``camera`` at ``height`` [m] above the ground, the optical axis tilted
    up to ``max_tilt_deg`` from vertical in any direction (any yaw).
    """
    corners = np.array([[-0.5, -0.5], [camera.width - 0.5, -0.5], [-0.5, camera.height - 0.5],
                        [camera.width - 0.5, camera.height - 0.5]])
    rays = camera.unproject(corners)
    off = np.hypot(rays[:, 0], rays[:, 1])
    ang = np.arctan(off.max()) + math.radians(max_tilt_deg)
    if ang >= math.radians(85.0):
        raise VgnavError(f"camera corner rays reach {math.degrees(ang):.0f} deg from nadir; "
                         "too wide for a survey")
    return float(height * math.tan(ang))


def path_extent(positions_en: np.ndarray, margin: float) -> tuple[float, float, float, float]:
    """(east_min, east_max, north_min, north_max) [m] of ENU positions (N, >=2), grown by ``margin``."""
    p = np.asarray(positions_en, float)
    if p.ndim != 2 or p.shape[0] == 0 or p.shape[1] < 2 or not np.all(np.isfinite(p[:, :2])):
        raise VgnavError(f"positions must be a finite (N, 2+) array, got shape {p.shape}")
    lo, hi = p[:, :2].min(0) - margin, p[:, :2].max(0) + margin
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


@dataclass(frozen=True, eq=False)
class SurveyTerrainFactory:
    """``scene_factory(ctx, rng)`` for :class:`vgnav.sim.camera_sim.CameraGenerator`: the survey ground.

    Builds the procedural terrain over the flight's horizontal path grown by what the camera
    can see from the highest point (:func:`view_radius`, optical axis tilted up to
    ``max_tilt_deg``), or returns ``user_map`` (``--map``) as it is.

    Attributes:
        camera: the nadir camera (None: grow the path by ``margin_m``).
        config: layout options. gsd: texture GSD [m/px].
        margin_m: margin without a camera [m]. max_tilt_deg: roll/pitch allowance [deg].
        user_map: a :meth:`TerrainScene.from_map_image` scene to render instead.
    """

    camera: PinholeCamera | None = None
    config: TerrainConfig = TerrainConfig()
    gsd: float = DEFAULT_TERRAIN_GSD
    margin_m: float = 400.0
    max_tilt_deg: float = 10.0
    user_map: TerrainScene | None = None

    def extent_for(self, ctx) -> tuple[float, float, float, float]:
        """Ground extent [m] for a :class:`~vgnav.sim.simulate.SimContext` (its truth, duration)."""
        t = np.append(np.arange(0.0, ctx.duration_s, 0.5), ctx.duration_s)
        p = ctx.truth.sample(t).p_W
        margin = (self.margin_m if self.camera is None
                  else view_radius(self.camera, max(float(p[:, 2].max()), 1.0), self.max_tilt_deg))
        return path_extent(p, margin)

    def __call__(self, ctx, rng: np.random.Generator) -> TerrainScene:
        if self.user_map is not None:
            return self.user_map
        return build_terrain(self.extent_for(ctx), self.gsd, rng, self.config)
