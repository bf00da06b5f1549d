"""The simulated satellite map: another season's rendition of the survey ground, written as tiles.

A map identical to the camera views would make absolute localisation trivially
easy, so :func:`satellite_rendition` repaints the terrain's layout
(:class:`vgnav.sim.terrain.TerrainSpec`) as it would look at another time:
crop fields harvested, ploughed or sown (per field, with probability
``season_shift``), vegetation hues shifted toward straw/brown, per-parcel
brightness changes, turbid water, some roofs and most parked cars changed, a
different sun (so every shadow points elsewhere), then haze, blur, sensor noise
and JPEG compression. It is painted at ``gsd / k`` (k = the integer nearest to
map GSD / terrain GSD) and area-averaged k x k, so its grid is exactly aligned
with the terrain's: the top-left outer corner is the same ENU point. A user
map (a terrain without a layout) gets only global colour changes, an exact
prefiltered resampling and the same degradations.

:func:`write_satellite_tiles` writes north-up WGS84 tiles + ``tiles.csv``
(``Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long``;
corners are the *outer* corners of the tile's top-left and bottom-right pixels;
filenames quoted). The lat/lon grid is not the ENU grid (meridian convergence,
scale), so every tile pixel centre is converted with pyproj
(:class:`vgnav.geo.LocalFrame`, ellipsoidal height = the origin's) to ENU and
the ENU raster is sampled there (bilinear). Geometric accuracy: pyproj's round
trip (~1e-8 m) plus the height convention (the ellipsoid point at the origin's
height lies up to d^2/2R below the tangent plane U = 0, 0.2 m at 1.6 km; its
horizontal displacement from the plane point on the same normal is ~1e-4 m);
the colour is a bilinear interpolation between the four nearest map pixels.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vgnav.errors import VgnavError
from vgnav.io.atomic import replace_dir
from vgnav.geo import LocalFrame
from vgnav.sim.terrain import (
    AMP, BRI, PA, PB, PC, Surface, TerrainScene, TerrainSpec, paint_bands,
)

__all__ = ["TILES_CSV", "TILES_HEADER", "SatMapConfig", "TileRecord", "map_yaml_block",
           "satellite_rendition", "seasonal_spec", "write_satellite_map", "write_satellite_tiles"]

TILES_CSV = "tiles.csv"
TILES_HEADER = "Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long"

_STRAW = np.array([105, 170, 200], np.float32)
_BROWN = np.array([60, 92, 128], np.float32)
_YOUNG = np.array([70, 150, 105], np.float32)
_AUTUMN = np.array([[40, 120, 190], [45, 95, 150], [50, 150, 185], [60, 80, 110]], np.float32)
_HAZE = np.array([205, 190, 178], np.float32)


@dataclass(frozen=True)
class SatMapConfig:
    """How the satellite map differs from the views.

    Attributes:
        gsd: map ground sampling distance [m/px] (the paper's satellite: ~0.52).
        season_shift: in [0, 1]: the probability that a field changed state (harvested,
            ploughed, sown), the strength of the vegetation hue/dryness shift and of the
            other per-land-cover colour changes.
        sun_azimuth_deg, sun_elevation_deg: the map's sun (compass azimuth toward it).
        brightness_jitter: std of the per-parcel log-brightness change.
        haze: blend toward a bluish haze colour, in [0, 1).
        blur_sigma: Gaussian blur [map px] (optics + processing).
        noise_sigma: additive Gaussian noise [grey levels].
        jpeg_quality: JPEG round trip quality (1-100), 0 = none.
        tile_px: tile size [px] for :func:`write_satellite_map`.
    """

    gsd: float = 0.52
    season_shift: float = 0.6
    sun_azimuth_deg: float = 215.0
    sun_elevation_deg: float = 36.0
    brightness_jitter: float = 0.12
    haze: float = 0.12
    blur_sigma: float = 0.7
    noise_sigma: float = 1.5
    jpeg_quality: int = 70
    tile_px: int = 512

    def __post_init__(self) -> None:
        checks = [("gsd", math.isfinite(self.gsd) and self.gsd > 0, "a positive number of m/px"),
                  ("season_shift", 0.0 <= self.season_shift <= 1.0, "in [0, 1]"),
                  ("sun_elevation_deg", 5.0 <= self.sun_elevation_deg <= 90.0, "in [5, 90] deg"),
                  ("brightness_jitter", 0.0 <= self.brightness_jitter <= 1.0, "in [0, 1]"),
                  ("haze", 0.0 <= self.haze < 1.0, "in [0, 1)"),
                  ("blur_sigma", self.blur_sigma >= 0.0, ">= 0"),
                  ("noise_sigma", self.noise_sigma >= 0.0, ">= 0"),
                  ("jpeg_quality", 0 <= int(self.jpeg_quality) <= 100, "0 (off) or 1-100"),
                  ("tile_px", int(self.tile_px) >= 16, ">= 16 px")]
        for name, ok, what in checks:
            if not ok:
                raise VgnavError(f"SatMapConfig.{name} must be {what}, got {getattr(self, name)!r}")


# ----------------------------------------------------------------------------- season
def _hue_shift(cols: np.ndarray, shift: float) -> np.ndarray:
    """Move green hues of BGR colours (..., 3) by ``shift`` OpenCV hue units (2 deg each; negative =
    toward yellow), never past yellow (hue 22); other hues are kept."""
    flat = np.clip(cols.reshape(-1, 1, 3), 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(flat, cv2.COLOR_BGR2HSV).astype(np.int16)
    h = hsv[..., 0]
    green = (h >= 30) & (h <= 90)
    hsv[..., 0] = np.where(green, np.clip(h + int(round(shift)), 22, 90), h)
    out = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2BGR).astype(np.float32)
    return out.reshape(cols.shape)


def seasonal_spec(spec: TerrainSpec, rng: np.random.Generator,
                  cfg: SatMapConfig = SatMapConfig()) -> TerrainSpec:
    """The same layout at another season and time of day (geometry unchanged)."""
    s = cfg.season_shift
    surface = spec.surface.copy()
    params = spec.params.copy()
    cols = spec.colours.copy()
    for p in range(len(surface)):
        kind = Surface(int(surface[p]))
        change = rng.random() < s
        if kind is Surface.ROWS and change:
            roll = rng.random()
            if roll < 0.45:      # harvested: stubble with windrows along the rows
                surface[p] = Surface.STUBBLE
                cols[p, 0] = _STRAW * rng.uniform(0.85, 1.1)
                params[p, PA] = rng.uniform(5.0, 9.0)
            elif roll < 0.8:     # ploughed
                surface[p] = Surface.FURROWS
                cols[p, 0], cols[p, 1] = cols[p, 1], cols[p, 1] * 0.7
                params[p, PA] = rng.uniform(0.8, 1.6)
            else:                # another crop in the rotation
                cols[p, 0] = _YOUNG * rng.uniform(0.85, 1.15)
                params[p, AMP] = rng.uniform(0.25, 0.6)
                params[p, PA] = rng.uniform(0.75, 2.8)
        elif kind in (Surface.STUBBLE, Surface.FURROWS) and change:
            surface[p] = Surface.ROWS  # sown: young rows over the soil
            params[p, PB] = params[p, PB] if params[p, PB] > 0 else rng.choice([18.0, 24.0])
            soil = cols[p, 1] if kind is Surface.STUBBLE else cols[p, 0]
            cols[p] = [_YOUNG * rng.uniform(0.85, 1.15), soil, _YOUNG]
            params[p, AMP] = rng.uniform(0.2, 0.55)
            params[p, PA] = rng.uniform(0.75, 2.8)
            params[p, PC] = rng.uniform(0.3, 1.0)
        elif kind is Surface.GRASS:
            dry = s * rng.uniform(0.3, 0.8)
            cols[p, :2] = cols[p, :2] * (1 - dry) + _STRAW * dry
            params[p, PA] = rng.choice([0.0, 0.0, 5.0, 8.0])
        elif kind is Surface.WATER:
            cols[p, 0] = cols[p, 0] * (1 - 0.5 * s) + np.array([90, 110, 80], np.float32) * 0.5 * s
        if Surface(int(surface[p])) in (Surface.ROWS, Surface.GRASS, Surface.ORCHARD, Surface.FOREST_FLOOR):
            cols[p] = _hue_shift(cols[p], -12.0 * s * rng.uniform(0.5, 1.2))
    params[:, BRI] *= np.exp(rng.normal(0.0, cfg.brightness_jitter, len(params))).astype(np.float32)
    trees = spec.trees.copy()
    if len(trees):
        autumn = rng.random(len(trees)) < 0.5 * s
        trees[:, 4:7] = _hue_shift(trees[:, 4:7].astype(np.float32), -10.0 * s)
        trees[autumn, 4:7] = _AUTUMN[rng.integers(len(_AUTUMN), size=int(autumn.sum()))] * rng.uniform(
            0.8, 1.1, (int(autumn.sum()), 1))
    buildings = spec.buildings.copy()
    if len(buildings):
        buildings[:, 7:10] *= rng.uniform(0.9, 1.1, (len(buildings), 1))
        reroof = rng.random(len(buildings)) < 0.1 * s
        buildings[reroof, 7:10] = rng.uniform(60, 190, (int(reroof.sum()), 3))
    cars = spec.cars[rng.random(len(spec.cars)) < 0.5].copy()     # other cars, other places
    if len(cars):
        cars[:, 5:8] = rng.uniform(20, 235, (len(cars), 3))
    markings = [(p, w, tuple(0.8 * np.asarray(c) + 20), d, g) for p, w, c, d, g in spec.markings]  # faded
    return dataclasses.replace(spec, surface=surface, params=params, colours=cols, trees=trees,
                               buildings=buildings, cars=cars, markings=markings,
                               sun_azimuth_deg=cfg.sun_azimuth_deg, sun_elevation_deg=cfg.sun_elevation_deg)


def _resample_exact(image: np.ndarray, src_gsd: float, dst_gsd: float) -> np.ndarray:
    """Prefiltered resampling keeping the outer top-left corner (dst pixel c -> src (c + .5) s - .5)."""
    s = dst_gsd / src_gsd
    h, w = image.shape[:2]
    out_w, out_h = int(w / s + 1e-9), int(h / s + 1e-9)
    if out_w < 1 or out_h < 1:
        raise VgnavError(f"map gsd {dst_gsd} m/px leaves no pixel of a {w}x{h} px image at {src_gsd} m/px")
    if s > 1.0:
        sigma = 0.5 * math.sqrt(s * s - 1.0)
        image = cv2.GaussianBlur(image, (0, 0), sigma)
    M = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5]])
    return cv2.warpAffine(image, M, (out_w, out_h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _degrade(img: np.ndarray, rng: np.random.Generator, cfg: SatMapConfig) -> np.ndarray:
    """Haze and colour balance, blur, sensor noise, JPEG round trip (row strips: bounded memory)."""
    gain = rng.normal(1.0, 0.03, 3).astype(np.float32) * (1.0 - cfg.haze)
    offset = (_HAZE * cfg.haze).astype(np.float32) + 0.5
    out = np.empty_like(img)
    for r0 in range(0, img.shape[0], 256):
        out[r0:r0 + 256] = np.clip(img[r0:r0 + 256] * gain + offset, 0, 255)
    if cfg.blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), cfg.blur_sigma)
    if cfg.noise_sigma > 0:
        for r0 in range(0, out.shape[0], 256):
            part = out[r0:r0 + 256]
            noise = rng.standard_normal(part.shape, dtype=np.float32) * np.float32(cfg.noise_sigma)
            out[r0:r0 + 256] = np.clip(part + noise + 0.5, 0, 255)
    if cfg.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(cfg.jpeg_quality)])
        if not ok:  # pragma: no cover - OpenCV always encodes uint8 BGR
            raise VgnavError("JPEG encoding of the satellite rendition failed")
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


def satellite_rendition(terrain: TerrainScene, rng: np.random.Generator,
                        cfg: SatMapConfig = SatMapConfig()) -> tuple[np.ndarray, float, float, float]:
    """A different-looking, geometrically aligned map of the terrain.

    Returns:
        (image (H, W, 3) uint8 BGR north-up, east0, north0 [m] of its outer top-left
        corner (= the terrain's), gsd [m/px] = ``cfg.gsd``).
    """
    tex = terrain.texture
    if terrain.spec is not None:
        k = max(1, int(round(cfg.gsd / tex.gsd)))
        parts = []  # painted at gsd / k, area-averaged k x k band by band (bands hold k | rows)
        season = seasonal_spec(terrain.spec, rng, cfg)
        for _, band, _ in paint_bands(season, cfg.gsd / k, rng, band_rows=256 * k):
            h, w = (band.shape[0] // k) * k, (band.shape[1] // k) * k
            if h and w:
                parts.append(cv2.resize(band[:h, :w], (w // k, h // k), interpolation=cv2.INTER_AREA)
                             if k > 1 else band[:h, :w])
        if not parts:
            raise VgnavError(f"map gsd {cfg.gsd} m/px leaves no pixel of the terrain")
        img = np.vstack(parts)
        east0, north0 = terrain.spec.extent_en[0], terrain.spec.extent_en[3]
    else:
        img = _resample_exact(tex.image, tex.gsd, cfg.gsd)
        img = _hue_shift(img, -12.0 * cfg.season_shift).astype(np.uint8)
        east0, north0 = tex.east0, tex.north0
    return _degrade(img, rng, cfg), float(east0), float(north0), float(cfg.gsd)


# ----------------------------------------------------------------------------- tiles
@dataclass(frozen=True)
class TileRecord:
    """One tile: file name, outer corner lat/lon [deg WGS84] and size [px]."""

    filename: str
    top_left_lat: float
    top_left_lon: float
    bottom_right_lat: float
    bottom_right_lon: float
    width: int
    height: int


def _latlon_grid(image_shape, east0: float, north0: float, gsd: float, frame: LocalFrame):
    """Inner north-up lat/lon box of the ENU raster and its pixel size [deg] at ~``gsd``."""
    h, w = image_shape[:2]
    e0, e1, n1, n0 = east0, east0 + w * gsd, north0, north0 - h * gsd
    t = np.linspace(0.0, 1.0, 65)
    lat_n, _, _ = frame.to_geodetic(e0 + t * (e1 - e0), np.full_like(t, n1), 0.0)
    lat_s, _, _ = frame.to_geodetic(e0 + t * (e1 - e0), np.full_like(t, n0), 0.0)
    _, lon_w, _ = frame.to_geodetic(np.full_like(t, e0), n0 + t * (n1 - n0), 0.0)
    _, lon_e, _ = frame.to_geodetic(np.full_like(t, e1), n0 + t * (n1 - n0), 0.0)
    lat_max, lat_min, lon_min, lon_max = lat_n.min(), lat_s.max(), lon_w.max(), lon_e.min()
    # Degrees per metre at the box centre, measured through pyproj.
    lat_c, lon_c, d = 0.5 * (lat_max + lat_min), 0.5 * (lon_min + lon_max), 1e-4
    alt = frame.origin.alt
    ea, na, _ = frame.to_enu(np.array([lat_c - d, lat_c + d, lat_c, lat_c]),
                             np.array([lon_c, lon_c, lon_c - d, lon_c + d]), alt)
    m_lat = math.hypot(ea[1] - ea[0], na[1] - na[0]) / (2 * d)
    m_lon = math.hypot(ea[3] - ea[2], na[3] - na[2]) / (2 * d)
    dlat, dlon = gsd / m_lat, gsd / m_lon
    rows, cols = int((lat_max - lat_min) / dlat), int((lon_max - lon_min) / dlon)
    if rows < 1 or cols < 1:
        raise VgnavError("the map is too small to hold one north-up lat/lon pixel")
    return float(lat_max), float(lon_min), dlat, dlon, rows, cols


def write_satellite_tiles(out_dir: str | Path, image: np.ndarray, east0: float, north0: float, gsd: float,
                          frame: LocalFrame, tile_px: int = 512, *,
                          overwrite: bool = False) -> list[TileRecord]:
    """Write the ENU map as north-up WGS84 PNG tiles and ``tiles.csv``, atomically.

    Args:
        out_dir: the tiles folder to create (must not exist, or hold a ``tiles.csv`` when
            ``overwrite``).
        image: (H, W, 3) uint8 BGR north-up ENU raster; pixel (c, r) centre at
            (east0 + (c + .5) gsd, north0 - (r + .5) gsd) [m].
        east0, north0, gsd: its georeference in ``frame``'s ENU [m, m/px].
        frame: the flight's local frame (origin = the flight's geodetic origin).
        tile_px: tile size [px]; the last row/column of tiles is smaller.
        overwrite: replace an existing tiles folder.

    Returns:
        The tiles in csv order (row-major from the north-west).

    Raises:
        VgnavError: ``out_dir`` exists (and may not be replaced), bad image or tile size.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or min(img.shape[:2]) < 2:
        raise VgnavError("satellite image must be uint8 (H, W, 3) with H, W >= 2, "
                         f"got {img.dtype} {img.shape}")
    if int(tile_px) < 16:
        raise VgnavError(f"tile_px must be >= 16, got {tile_px}")
    if not (math.isfinite(gsd) and gsd > 0):
        raise VgnavError(f"gsd must be a positive number of m/px, got {gsd}")
    out = Path(out_dir)
    if out.exists():
        if not out.is_dir():
            raise VgnavError(f"{out}: exists and is not a directory; cannot write map tiles there")
        if any(out.iterdir()) and not overwrite:
            raise VgnavError(f"{out}: directory exists and is not empty; choose another folder or overwrite")
        if any(out.iterdir()) and not (out / TILES_CSV).is_file():
            raise VgnavError(f"{out}: refusing to overwrite a non-empty folder without {TILES_CSV}")
    lat0, lon0, dlat, dlon, rows, cols = _latlon_grid(img.shape, east0, north0, gsd, frame)
    T = int(tile_px)
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.absolute().parent))
    records = []
    try:
        os.chmod(tmp, 0o755)
        alt = frame.origin.alt
        for i, r0 in enumerate(range(0, rows, T)):
            for j, c0 in enumerate(range(0, cols, T)):
                r1, c1 = min(rows, r0 + T), min(cols, c0 + T)
                lat = lat0 - (np.arange(r0, r1) + 0.5) * dlat
                lon = lon0 + (np.arange(c0, c1) + 0.5) * dlon
                la, lo = np.meshgrid(lat, lon, indexing="ij")
                e, n, _ = frame.to_enu(la, lo, alt)
                mx = ((e - east0) / gsd - 0.5).astype(np.float32)
                my = ((north0 - n) / gsd - 0.5).astype(np.float32)
                tile = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                name = f"tile_{i:03d}_{j:03d}.png"
                if not cv2.imwrite(str(tmp / name), tile):
                    raise VgnavError(f"{out / name}: could not write the tile")
                records.append(TileRecord(name, lat0 - r0 * dlat, lon0 + c0 * dlon,
                                          lat0 - r1 * dlat, lon0 + c1 * dlon, c1 - c0, r1 - r0))
        with open(tmp / TILES_CSV, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(TILES_HEADER + "\n")
            for t in records:
                fh.write(f'"{t.filename}",{t.top_left_lat!r},{t.top_left_lon!r},'
                         f'{t.bottom_right_lat!r},{t.bottom_right_lon!r}\n')
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return records


def write_satellite_map(out_dir: str | Path, terrain: TerrainScene, frame: LocalFrame,
                        rng: np.random.Generator, cfg: SatMapConfig = SatMapConfig(), *,
                        overwrite: bool = False) -> list[TileRecord]:
    """:func:`satellite_rendition` of ``terrain`` written by :func:`write_satellite_tiles`
    (``cfg.tile_px``)."""
    image, east0, north0, gsd = satellite_rendition(terrain, rng, cfg)
    return write_satellite_tiles(out_dir, image, east0, north0, gsd, frame, cfg.tile_px, overwrite=overwrite)


def map_yaml_block(rel_path: str | Path) -> dict:
    """The ``flight.yaml`` entry (for ``Flight.extra``) pointing at a tiles folder, relative to the flight."""
    p = Path(rel_path)
    if p.is_absolute() or ".." in p.parts:
        raise VgnavError(f"map path must be relative to the flight directory and inside it, got {rel_path}")
    return {"map": {"path": p.as_posix(), "format": "tiles"}}
