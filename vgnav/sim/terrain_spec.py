"""Data model of the procedural survey terrain and its raster geometry.

The land-cover / surface / district enums, the layout options
(:class:`TerrainConfig`), the layout itself (:class:`TerrainSpec`, paintable at
any GSD) and the small geometry helpers the layout generator
(:mod:`vgnav.sim.terrain_layout`) and the painter (:mod:`vgnav.sim.terrain_paint`)
share: rotated rectangles, extent checks, ENU -> pixel mapping, fixed-point
vertices for OpenCV drawing and the parcel-id raster.

Frames and rasters: world ENU [m], ground = plane U = 0. Raster row 0 is the north
edge, column 0 the west edge; pixel (c, r) centre = (east0 + (c + .5) gsd,
north0 - (r + .5) gsd). Angles in radians counter-clockwise from east; sun azimuth
in compass degrees (clockwise from north) toward the sun.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import cv2
import numpy as np

from vgnav.errors import VgnavError

__all__ = ["AMP", "ANG", "BRI", "HGT", "PA", "PB", "PC", "PHS", "District", "LandCover", "Surface",
           "TerrainConfig", "TerrainSpec"]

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


def _rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _rect(cu, cv, lu, lv, angle) -> np.ndarray:
    """ENU corners of a rectangle centred at (cu, cv) in a frame rotated by ``angle``."""
    loc = np.array([[-lu, -lv], [lu, -lv], [lu, lv], [-lu, lv]]) / 2.0 + [cu, cv]
    return loc @ _rot(angle).T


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
