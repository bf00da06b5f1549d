"""The north-up ENU map pyramid with everything Layer 1 queries need, precomputed and cached.

:meth:`MapPyramid.build` resamples a :class:`~vgnav.maps.tiles.MapSource` (lat/lon tiles)
into one north-up raster in the local ENU frame at a chosen ground sampling distance
(GSD [m/px]): each output pixel centre (E, N, U=0) goes to lat/lon through
:meth:`vgnav.geo.LocalFrame.to_geodetic` (pyproj) and is sampled bilinearly from the tile
holding it (tiles much finer than the GSD are box-filtered first, no aliasing). Coarser
levels halve the resolution (Gaussian ``pyrDown``) while the raster is large enough.

Per level it precomputes (so a query never touches the map pixels again):

* SIFT keypoints + descriptors on the CLAHE-equalised level (contrastThreshold 0.01 by
  default), sorted by row for fast box queries;
* an *orientation-histogram integral*: gradient magnitude split into ``hist_bins``
  unsigned orientation bins (linear bin interpolation), summed over
  ``hist_stride`` x ``hist_stride`` pixel blocks and integrated (summed-area table).
  The orientation histogram of ANY block-aligned rectangle is 4 look-ups per bin, so a
  HOG-like descriptor of any window (any footprint size) costs O(cells);
* a summed-area table of each block's valid (map-covered) pixel count.

Geometry (all levels): level ``k`` has GSD ``gsd * 2**k`` and the same outer top-left
corner ``(east0, north0)``; pixel (c, r) (OpenCV centre convention) has its centre at
ENU ``(east0 + (c + 0.5) * gsd_k, north0 - (r + 0.5) * gsd_k)``; row 0 is the north edge.
This matches ``vgnav.vision.render.GroundTexture``.

Cache: ``cache_dir/vgnav_map_<key>.npz`` where ``key`` hashes the tiles (file bytes and
corners), the frame origin, the GSD, the bounds and the config; written atomically and
loaded back instead of rebuilding. A corrupt or stale cache file is rebuilt.

The resampling into the ENU raster (:func:`resample_source`, :func:`source_bounds_en`)
lives in :mod:`vgnav.maps.resample`; both are importable from here too.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vgnav.geo import LocalFrame
from vgnav.io.atomic import atomic_path
from vgnav.maps.resample import resample_source, source_bounds_en
from vgnav.maps.tiles import MapSource

__all__ = ["PyramidConfig", "MapLevel", "MapPyramid", "clahe", "sift_features",
           "orientation_blocks", "summed_area", "CACHE_VERSION"]

#: Bumped whenever the cached content or its meaning changes.
CACHE_VERSION = 1


@dataclass(frozen=True)
class PyramidConfig:
    """Options of the map pyramid (also used for the view side, so both match).

    Attributes:
        max_levels: most levels built (level 0 included).
        min_level_px: a coarser level is built only if its smaller side keeps this many px.
        hist_bins: unsigned gradient-orientation bins over [0, 180) deg.
        hist_stride: block size [px] of the orientation-histogram integral (window
            positions and sizes are multiples of it).
        grad_sigma: Gaussian pre-smoothing before gradients [px] (0: none).
        grad_power: gradient magnitudes are raised to this power before binning
            (< 1 damps dominant edges such as roads).
        sift_contrast_threshold: OpenCV SIFT contrastThreshold (low: more features on
            weakly textured ground).
        sift_edge_threshold: OpenCV SIFT edgeThreshold.
        sift_max_features: SIFT features kept per level (0: all).
        clahe_clip: CLAHE clip limit before SIFT.
        clahe_tile_px: CLAHE tile size [px] (tiles of fixed ground size, any raster size).
    """

    max_levels: int = 4
    min_level_px: int = 96
    hist_bins: int = 8
    hist_stride: int = 4
    grad_sigma: float = 1.0
    grad_power: float = 0.5
    sift_contrast_threshold: float = 0.01
    sift_edge_threshold: float = 10.0
    sift_max_features: int = 0
    clahe_clip: float = 2.0
    clahe_tile_px: int = 64


# ---------------------------------------------------------------- shared front-end pieces

def clahe(gray: np.ndarray, clip: float, tile_px: int) -> np.ndarray:
    """CLAHE with tiles of about ``tile_px`` pixels (uint8 in, uint8 out)."""
    h, w = gray.shape
    grid = (max(1, round(w / tile_px)), max(1, round(h / tile_px)))
    return cv2.createCLAHE(clipLimit=float(clip), tileGridSize=grid).apply(gray)


def sift_features(gray: np.ndarray, mask: np.ndarray | None, cfg: PyramidConfig,
                  max_features: int = 0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """SIFT on the CLAHE-equalised image.

    Args:
        gray: (H, W) uint8.
        mask: (H, W) bool/uint8 where keypoints may lie (None: everywhere).
        cfg: CLAHE and SIFT settings.
        max_features: strongest features kept (0: all).

    Returns:
        ``(xy (N,2) float32 [px], size (N,) float32, angle (N,) float32 [deg],
        response (N,) float32, descriptors (N,128) uint8)``.
    """
    eq = clahe(gray, cfg.clahe_clip, cfg.clahe_tile_px)
    sift = cv2.SIFT_create(int(max_features), 3, float(cfg.sift_contrast_threshold),
                           float(cfg.sift_edge_threshold), 1.6)
    m = None if mask is None else mask.astype(np.uint8) * 255
    kps, desc = sift.detectAndCompute(eq, m)
    n = len(kps)
    if n == 0 or desc is None:
        z = np.zeros(0, np.float32)
        return np.zeros((0, 2), np.float32), z, z.copy(), z.copy(), np.zeros((0, 128), np.uint8)
    xy = np.array([k.pt for k in kps], np.float32)
    size = np.array([k.size for k in kps], np.float32)
    angle = np.array([k.angle for k in kps], np.float32)
    resp = np.array([k.response for k in kps], np.float32)
    d = np.clip(np.round(desc), 0, 255).astype(np.uint8)
    return xy, size, angle, resp, d


def orientation_blocks(gray: np.ndarray, valid: np.ndarray | None, cfg: PyramidConfig
                       ) -> np.ndarray:
    """Per-block orientation histograms of the gradient.

    Gradients are central differences after a Gaussian of ``grad_sigma``; magnitudes
    (raised to ``grad_power``) are split linearly between the two nearest of
    ``hist_bins`` unsigned orientation bins (bin k centred on k * 180 / bins deg, gradient
    angle measured from the +x image axis) and summed over ``hist_stride``-pixel blocks
    (the remainder rows/columns are dropped). Gradients touching invalid pixels are 0.

    Args:
        gray: (H, W) uint8 or float image.
        valid: (H, W) bool mask of real data (None: all valid).
        cfg: histogram settings.

    Returns:
        (H // stride, W // stride, bins) float32.
    """
    s, nb = cfg.hist_stride, cfg.hist_bins
    f = gray.astype(np.float32)
    if cfg.grad_sigma > 0:
        f = cv2.GaussianBlur(f, (0, 0), cfg.grad_sigma)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=1)
    mag = cv2.magnitude(gx, gy)
    if cfg.grad_power != 1.0:
        mag = np.power(mag, cfg.grad_power, dtype=np.float32)
    if valid is not None:
        ok = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8),
                       iterations=max(1, int(math.ceil(2 * cfg.grad_sigma))) + 1)
        mag *= ok
    ang = np.arctan2(gy, gx)
    pos = (np.mod(ang, np.pi) * (nb / np.pi)).astype(np.float32)   # bin k centred on k*180/nb deg
    lo = np.floor(pos)
    w_hi = pos - lo
    b_lo = np.mod(lo.astype(np.int32), nb)
    b_hi = np.mod(b_lo + 1, nb)
    h, w = gray.shape
    hs, ws = h // s, w // s
    out = np.empty((hs, ws, nb), np.float32)
    m_lo, m_hi = mag * (1.0 - w_hi), mag * w_hi
    for k in range(nb):
        mk = np.where(b_lo == k, m_lo, 0.0) + np.where(b_hi == k, m_hi, 0.0)
        out[:, :, k] = mk[:hs * s, :ws * s].reshape(hs, s, ws, s).sum(axis=(1, 3))
    return out


def summed_area(blocks: np.ndarray) -> np.ndarray:
    """Summed-area table with a zero first row/column: ``S[i, j] = sum(blocks[:i, :j])``.

    Float64 (the sums of a large map exceed float32's exact range)."""
    b = np.asarray(blocks, np.float64)
    shape = (b.shape[0] + 1, b.shape[1] + 1) + b.shape[2:]
    out = np.zeros(shape, np.float64)
    out[1:, 1:] = b.cumsum(0).cumsum(1)
    return out


# ---------------------------------------------------------------- levels and the pyramid

@dataclass(frozen=True, eq=False)
class MapLevel:
    """One pyramid level and its precomputed query structures.

    Attributes:
        index: level number (0 = finest).
        gsd: pixel size [m/px].
        east0, north0: ENU of the outer top-left corner [m].
        gray: (H, W) uint8 map image.
        valid: (H, W) bool, True where the map has data.
        kp_xy: (N, 2) float32 SIFT keypoints [px], sorted by row (y).
        kp_size, kp_angle, kp_response: (N,) float32 SIFT keypoint attributes.
        kp_desc: (N, 128) uint8 SIFT descriptors.
        hist_sat: (H//s + 1, W//s + 1, bins) float64 orientation-histogram summed-area table.
        valid_sat: (H//s + 1, W//s + 1) float64 summed-area table of valid pixels per block.
        stride: block size s [px].
    """

    index: int
    gsd: float
    east0: float
    north0: float
    gray: np.ndarray
    valid: np.ndarray
    kp_xy: np.ndarray
    kp_size: np.ndarray
    kp_angle: np.ndarray
    kp_response: np.ndarray
    kp_desc: np.ndarray
    hist_sat: np.ndarray
    valid_sat: np.ndarray
    stride: int

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` [px]."""
        return int(self.gray.shape[0]), int(self.gray.shape[1])

    def pixel_to_en(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates (col, row) -> (N, 2) ENU (east, north) [m]."""
        p = np.asarray(xy, float).reshape(-1, 2)
        return np.column_stack([self.east0 + (p[:, 0] + 0.5) * self.gsd,
                                self.north0 - (p[:, 1] + 0.5) * self.gsd])

    def en_to_pixel(self, en: np.ndarray) -> np.ndarray:
        """(N, 2) ENU (east, north) [m] -> (N, 2) pixel coordinates (col, row)."""
        p = np.asarray(en, float).reshape(-1, 2)
        return np.column_stack([(p[:, 0] - self.east0) / self.gsd - 0.5,
                                (self.north0 - p[:, 1]) / self.gsd - 0.5])

    def keypoints_in_box(self, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        """Indices of keypoints with ``x0 <= x < x1`` and ``y0 <= y < y1`` [px]."""
        ys = self.kp_xy[:, 1]
        a, b = np.searchsorted(ys, [y0, y1])
        xs = self.kp_xy[a:b, 0]
        return a + np.flatnonzero((xs >= x0) & (xs < x1))

    def valid_fraction(self, bx0: np.ndarray, by0: np.ndarray, bw: int, bh: int) -> np.ndarray:
        """Share of valid pixels in block-aligned windows (block units; arrays broadcast)."""
        v = self.valid_sat
        tot = v[by0 + bh, bx0 + bw] - v[by0, bx0 + bw] - v[by0 + bh, bx0] + v[by0, bx0]
        return tot / float(bw * bh * self.stride * self.stride)


def _level_from_gray(index: int, gsd: float, east0: float, north0: float, gray: np.ndarray,
                     valid: np.ndarray, cfg: PyramidConfig) -> MapLevel:
    mask = cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=4) > 0
    xy, size, angle, resp, desc = sift_features(gray, mask, cfg, cfg.sift_max_features)
    order = np.argsort(xy[:, 1], kind="stable")
    s = cfg.hist_stride
    hs, ws = gray.shape[0] // s, gray.shape[1] // s
    vblocks = valid[:hs * s, :ws * s].reshape(hs, s, ws, s).sum(axis=(1, 3))
    return MapLevel(index, gsd, east0, north0, gray, valid, xy[order], size[order], angle[order],
                    resp[order], desc[order], summed_area(orientation_blocks(gray, valid, cfg)),
                    summed_area(vblocks), s)


@dataclass(frozen=True, eq=False)
class MapPyramid:
    """North-up ENU map raster with coarser levels and precomputed query structures.

    Attributes:
        frame: the local ENU frame.
        levels: level 0 (GSD ``gsd``) then coarser ones (GSD doubling).
        color: (H, W, 3) uint8 BGR level-0 raster (for display).
        bounds_en: ``(e_min, n_min, e_max, n_max)`` [m] the raster was built for.
        source_digest: hash of the map source (tile bytes + corners).
        config: the settings used.
    """

    frame: LocalFrame
    levels: tuple[MapLevel, ...]
    color: np.ndarray
    bounds_en: tuple[float, float, float, float]
    source_digest: str
    config: PyramidConfig = field(default_factory=PyramidConfig)

    @property
    def gsd(self) -> float:
        """Level-0 pixel size [m/px]."""
        return self.levels[0].gsd

    @property
    def east0(self) -> float:
        """ENU east of the outer top-left corner [m] (all levels)."""
        return self.levels[0].east0

    @property
    def north0(self) -> float:
        """ENU north of the outer top-left corner [m] (all levels)."""
        return self.levels[0].north0

    def pixel_to_en(self, xy: np.ndarray, level: int = 0) -> np.ndarray:
        """(N, 2) pixel (col, row) of ``level`` -> (N, 2) ENU (east, north) [m]."""
        return self.levels[level].pixel_to_en(xy)

    def en_to_pixel(self, en: np.ndarray, level: int = 0) -> np.ndarray:
        """(N, 2) ENU (east, north) [m] -> (N, 2) pixel (col, row) of ``level``."""
        return self.levels[level].en_to_pixel(en)

    def pixel_to_latlon(self, xy: np.ndarray, level: int = 0) -> np.ndarray:
        """(N, 2) pixel -> (N, 2) WGS84 (lat, lon) [deg] of the ground point (U = 0), pyproj."""
        en = self.pixel_to_en(xy, level)
        lat, lon, _ = self.frame.to_geodetic(en[:, 0], en[:, 1], np.zeros(len(en)))
        return np.column_stack([lat, lon])

    def latlon_to_pixel(self, latlon: np.ndarray, level: int = 0) -> np.ndarray:
        """(N, 2) WGS84 (lat, lon) [deg] at the origin's height -> (N, 2) pixel, pyproj."""
        ll = np.asarray(latlon, float).reshape(-1, 2)
        e, n, _ = self.frame.to_enu(ll[:, 0], ll[:, 1], np.full(len(ll), self.frame.origin.alt))
        return self.en_to_pixel(np.column_stack([e, n]), level)

    def level_for_gsd(self, gsd: float, max_upsample: float = 1.25) -> int:
        """Finest level whose GSD is at least ``gsd / max_upsample`` (the coarsest if none)."""
        for lv in self.levels:
            if lv.gsd * max_upsample >= gsd:
                return lv.index
        return self.levels[-1].index

    # ------------------------------------------------------------ build / cache

    @staticmethod
    def cache_key(source: MapSource, frame: LocalFrame, gsd: float,
                  bounds_en: tuple[float, float, float, float] | None,
                  config: PyramidConfig) -> str:
        """Hex key identifying a build (tiles, frame origin, GSD, bounds, config, version)."""
        o = frame.origin
        text = json.dumps({"v": CACHE_VERSION, "src": source.digest(),
                           "origin": [repr(float(o.lat)), repr(float(o.lon)), repr(float(o.alt))],
                           "gsd": repr(float(gsd)),
                           "bounds": (None if bounds_en is None
                                      else [repr(float(b)) for b in bounds_en]),
                           "cfg": asdict(config)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    @classmethod
    def build(cls, source: MapSource, frame: LocalFrame, gsd: float,
              bounds_en: tuple[float, float, float, float] | None = None,
              cache_dir: str | Path | None = None,
              config: PyramidConfig | None = None) -> "MapPyramid":
        """Resample ``source`` and precompute the query structures (or load them from cache).

        Args:
            source: the satellite map.
            frame: local ENU frame of the flight.
            gsd: level-0 pixel size [m/px] (the paper's satellite GSD is about 0.52).
            bounds_en: ``(e_min, n_min, e_max, n_max)`` [m] to cover (default: all tiles).
            cache_dir: folder for the npz cache (created if missing; None: no cache).
            config: pyramid settings.

        Returns:
            The pyramid.

        Raises:
            ValueError: non-positive GSD, empty bounds, or a raster under 16 px a side.
        """
        cfg = config or PyramidConfig()
        if not (math.isfinite(gsd) and gsd > 0):
            raise ValueError(f"gsd must be a positive number of m/px, got {gsd!r}")
        cache_file = None
        if cache_dir is not None:
            key = cls.cache_key(source, frame, gsd, bounds_en, cfg)
            cache_file = Path(cache_dir) / f"vgnav_map_{key}.npz"
            if cache_file.is_file():
                try:
                    return cls.load(cache_file, frame=frame)
                except (OSError, ValueError, KeyError):
                    pass  # corrupt or stale: rebuild and overwrite
        bounds = tuple(float(b) for b in (bounds_en or source_bounds_en(source, frame)))
        if not (bounds[2] > bounds[0] and bounds[3] > bounds[1]):
            raise ValueError(f"bounds_en {bounds} must be (e_min, n_min, e_max, n_max) with "
                             "e_max > e_min and n_max > n_min")
        color, valid = resample_source(source, frame, gsd, bounds)
        if min(valid.shape) < 16:
            raise ValueError(f"map raster of {valid.shape[1]}x{valid.shape[0]} px at {gsd} m/px "
                             "is too small (need 16 px a side)")
        gray = cv2.cvtColor(color, cv2.COLOR_BGR2GRAY)
        east0, north0 = bounds[0], bounds[3]
        levels = [_level_from_gray(0, gsd, east0, north0, gray, valid, cfg)]
        g, v, lg = gray, valid, gsd
        while len(levels) < cfg.max_levels and min(g.shape) // 2 >= cfg.min_level_px:
            h2, w2 = g.shape[0] // 2, g.shape[1] // 2
            g = cv2.pyrDown(g[:2 * h2, :2 * w2])
            v = v[:2 * h2, :2 * w2].reshape(h2, 2, w2, 2).all(axis=(1, 3))
            lg *= 2.0
            levels.append(_level_from_gray(len(levels), lg, east0, north0, g, v, cfg))
        pyr = cls(frame, tuple(levels), color, bounds,  # type: ignore[arg-type]
                  source.digest(), cfg)
        if cache_file is not None:
            cache_file.parent.mkdir(parents=True, exist_ok=True)
            pyr.save(cache_file)
        return pyr

    def save(self, path: str | Path) -> Path:
        """Write the pyramid to an ``.npz`` file atomically (loadable by :meth:`load`)."""
        path = Path(path)
        o = self.frame.origin
        meta = {"version": CACHE_VERSION, "origin": [o.lat, o.lon, o.alt],
                "bounds_en": list(self.bounds_en), "source_digest": self.source_digest,
                "config": asdict(self.config),
                "levels": [{"index": lv.index, "gsd": lv.gsd, "east0": lv.east0,
                            "north0": lv.north0, "stride": lv.stride} for lv in self.levels]}
        arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps(meta)), "color": self.color}
        for lv in self.levels:
            for name in ("gray", "valid", "kp_xy", "kp_size", "kp_angle", "kp_response",
                         "kp_desc", "hist_sat", "valid_sat"):
                arrays[f"l{lv.index}_{name}"] = getattr(lv, name)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path, frame: LocalFrame | None = None) -> "MapPyramid":
        """Read a pyramid written by :meth:`save`.

        Args:
            path: the ``.npz`` file.
            frame: expected frame; a file built about another origin is rejected.

        Raises:
            ValueError: wrong version, other origin, or malformed content.
            OSError: unreadable file.
        """
        with np.load(Path(path), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("version") != CACHE_VERSION:
                raise ValueError(f"map cache version {meta.get('version')} != {CACHE_VERSION}")
            lat, lon, alt = meta["origin"]
            if frame is None:
                frame = LocalFrame(lat, lon, alt)
            else:
                o = frame.origin
                if (o.lat, o.lon, o.alt) != (lat, lon, alt):
                    raise ValueError("map cache was built about another origin")
            levels = []
            for m in meta["levels"]:
                i = m["index"]
                arr = {n: z[f"l{i}_{n}"] for n in ("gray", "valid", "kp_xy", "kp_size", "kp_angle",
                                                     "kp_response", "kp_desc", "hist_sat",
                                                     "valid_sat")}
                levels.append(MapLevel(i, float(m["gsd"]), float(m["east0"]), float(m["north0"]),
                                       stride=int(m["stride"]), **arr))
            color = z["color"]
        return cls(frame, tuple(levels), color, tuple(meta["bounds_en"]), meta["source_digest"],
                   PyramidConfig(**meta["config"]))
