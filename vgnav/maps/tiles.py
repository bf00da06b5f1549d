"""Satellite map tiles: a folder of PNG/JPEG rasters listed in ``tiles.csv``.

The layout is the one common UAV geo-localisation tools use::

    MAP/tiles.csv     Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long
    MAP/<Filename>    one PNG or JPEG image per row (tiles may have different pixel sizes)

Each tile is a latitude/longitude-aligned raster (plate carrée): row 0 is its north edge,
column 0 its west edge, and ``Top_left`` / ``Bottom_right`` are the WGS84 latitude and
longitude [deg] of the *outer* corners of the top-left and bottom-right pixels. Inside a
tile, latitude and longitude are linear in the pixel coordinates. (Web-Mercator tiles are
linear in Mercator y, not in latitude; over one 256-512 px zoom-18 tile the difference is
far below a millimetre, but a single multi-kilometre Mercator image should be split.)
Tiles must not cross the antimeridian. Where tiles overlap, later rows win.

Pixel coordinates follow OpenCV: the centre of pixel (col, row) is at (col, row), so the
tile spans [-0.5, W - 0.5] x [-0.5, H - 0.5].

Reading reuses :mod:`vgnav.io.csvio` (quoted file names, errors naming file:line: field);
writing is atomic (:mod:`vgnav.io.atomic`): ``tiles.csv`` appears only when every image
is written. :func:`tiles_from_enu_raster` cuts a north-up ENU raster (e.g. a simulator's
map rendition) into lat/lon-aligned tiles through pyproj.
"""

from __future__ import annotations

import enum
import hashlib
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.geo import LocalFrame
from vgnav.io.atomic import atomic_path
from vgnav.io.csvio import Column, Kind, StampOrder, check_range, read_table, write_table

__all__ = ["MapFormat", "MapTile", "MapSource", "TILES_CSV", "TILES_HEADER", "read_tiles",
           "write_tiles", "tiles_from_enu_raster", "decode_image", "area_prefilter"]

#: Name of the index file inside a tile folder.
TILES_CSV = "tiles.csv"
#: The header line written (and expected, ignoring case/spaces/``#``) in ``tiles.csv``.
TILES_HEADER = "Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long"

_COLUMNS = (Column("Filename", Kind.TEXT), Column("Top_left_lat"), Column("Top_left_lon"),
            Column("Bottom_right_lat"), Column("Bottom_right_long"))
_IMAGE_EXT = {".png": ".png", ".jpg": ".jpg", ".jpeg": ".jpg"}


class MapFormat(enum.Enum):
    """How a satellite map is stored (``flight.yaml`` ``map.format``)."""

    TILES = "tiles"      # folder with tiles.csv + PNG/JPEG images
    GEOTIFF = "geotiff"  # one north-up EPSG:4326 GeoTIFF (optional 'geotiff' extra)


@dataclass(frozen=True, eq=False)
class MapTile:
    """One lat/lon-aligned raster.

    Attributes:
        name: file name relative to the map folder (as in ``tiles.csv``).
        image: (H, W, 3) uint8 BGR or (H, W) uint8 gray; row 0 = north edge.
        top_left_lat, top_left_lon: outer north-west corner [deg].
        bottom_right_lat, bottom_right_lon: outer south-east corner [deg].
        digest: SHA-256 (hex) of the source file's bytes; empty for an in-memory tile
            (:meth:`content_digest` then hashes the pixels).
    """

    name: str
    image: np.ndarray
    top_left_lat: float
    top_left_lon: float
    bottom_right_lat: float
    bottom_right_lon: float
    digest: str = ""

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
            raise ValueError(f"tile '{self.name}': image must be (H, W) or (H, W, 3) uint8, "
                             f"got {img.shape} {img.dtype}")
        if img.shape[0] < 1 or img.shape[1] < 1:
            raise ValueError(f"tile '{self.name}': empty image")
        lat0, lon0, lat1, lon1 = (float(v) for v in self.corners)
        if not all(np.isfinite([lat0, lon0, lat1, lon1])):
            raise ValueError(f"tile '{self.name}': corners must be finite")
        if not (-90.0 <= lat1 < lat0 <= 90.0 and -180.0 <= lon0 < lon1 <= 180.0):
            raise ValueError(f"tile '{self.name}': top-left ({lat0}, {lon0}) must be north-west "
                             f"of bottom-right ({lat1}, {lon1}) within lat [-90, 90], "
                             "lon [-180, 180]")

    @property
    def corners(self) -> tuple[float, float, float, float]:
        """``(top_left_lat, top_left_lon, bottom_right_lat, bottom_right_lon)`` [deg]."""
        return (self.top_left_lat, self.top_left_lon, self.bottom_right_lat,
                self.bottom_right_lon)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` [px]."""
        return int(self.image.shape[1]), int(self.image.shape[0])

    def bgr(self) -> np.ndarray:
        """The image as (H, W, 3) uint8 BGR."""
        img = np.asarray(self.image)
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img

    def latlon_to_pixel(self, lat: np.ndarray, lon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous pixel ``(col, row)`` (OpenCV centre convention) of lat/lon [deg]."""
        w, h = self.size
        col = (np.asarray(lon, float) - self.top_left_lon) / (self.bottom_right_lon
                                                              - self.top_left_lon) * w - 0.5
        row = (self.top_left_lat - np.asarray(lat, float)) / (self.top_left_lat
                                                              - self.bottom_right_lat) * h - 0.5
        return col, row

    def pixel_to_latlon(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(lat, lon)`` [deg] of continuous pixel coordinates (inverse of latlon_to_pixel)."""
        w, h = self.size
        lon = self.top_left_lon + (np.asarray(col, float) + 0.5) / w * (self.bottom_right_lon
                                                                         - self.top_left_lon)
        lat = self.top_left_lat - (np.asarray(row, float) + 0.5) / h * (self.top_left_lat
                                                                         - self.bottom_right_lat)
        return lat, lon

    def content_digest(self) -> str:
        """SHA-256 of the file bytes (or of the pixels) and the corners: identifies the tile."""
        h = hashlib.sha256()
        if self.digest:
            h.update(self.digest.encode())
        else:
            img = np.ascontiguousarray(self.image)
            h.update(repr(img.shape).encode())
            h.update(img.tobytes())
        h.update(repr(tuple(float(c) for c in self.corners)).encode())
        return h.hexdigest()


@dataclass(frozen=True, eq=False)
class MapSource:
    """A georeferenced satellite map: its tiles (in painting order) and where it came from.

    Attributes:
        tiles: the rasters; later tiles are painted over earlier ones where they overlap.
        format: how it was stored.
        path: the folder / file it was read from (None when built in memory).
    """

    tiles: tuple[MapTile, ...]
    format: MapFormat = MapFormat.TILES
    path: Path | None = None

    def __post_init__(self) -> None:
        if not self.tiles:
            raise ValueError("a map source needs at least one tile")
        object.__setattr__(self, "tiles", tuple(self.tiles))

    def latlon_bounds(self) -> tuple[float, float, float, float]:
        """``(lat_min, lon_min, lat_max, lon_max)`` [deg] over all tiles."""
        c = np.array([t.corners for t in self.tiles])
        return (float(c[:, 2].min()), float(c[:, 1].min()), float(c[:, 0].max()),
                float(c[:, 3].max()))

    def digest(self) -> str:
        """SHA-256 over every tile's :meth:`MapTile.content_digest`, in order."""
        h = hashlib.sha256()
        for t in self.tiles:
            h.update(t.content_digest().encode())
        return h.hexdigest()


def decode_image(data: bytes) -> np.ndarray | None:
    """Decode PNG/JPEG bytes to uint8 BGR or gray (None when OpenCV cannot decode them).

    16-bit PNGs are scaled to 8 bits; an alpha channel is dropped.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size == 0:
        return None
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        return None
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        return None
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim != 2 and not (img.ndim == 3 and img.shape[2] == 3):
        return None
    return np.ascontiguousarray(img)


def read_tiles(folder: str | Path) -> MapSource:
    """Read a tile folder (``tiles.csv`` + images).

    Args:
        folder: the folder, or its ``tiles.csv`` file.

    Returns:
        The :class:`MapSource` (format TILES), tiles in file order.

    Raises:
        VgnavError: the folder does not exist.
        FormatError: ``tiles.csv`` missing or malformed (bad header, numbers, lat/lon out of
            range, top-left not north-west of bottom-right), an image missing or unreadable;
            the message names ``tiles.csv:line: field``.
    """
    folder = Path(folder)
    if folder.name == TILES_CSV and not folder.is_dir():
        folder = folder.parent
    if not folder.is_dir():
        raise VgnavError(f"{folder}: map folder not found (expected a folder holding "
                         f"{TILES_CSV} and the tile images)")
    csv_path = folder / TILES_CSV
    table = read_table(csv_path, _COLUMNS, order=StampOrder.ANY, any_order=True)
    for name, lo, hi in (("Top_left_lat", -90, 90), ("Bottom_right_lat", -90, 90),
                         ("Top_left_lon", -180, 180), ("Bottom_right_long", -180, 180)):
        check_range(table, name, lo, hi)
    names = table.strings("Filename")
    lat0, lon0 = table.value("Top_left_lat"), table.value("Top_left_lon")
    lat1, lon1 = table.value("Bottom_right_lat"), table.value("Bottom_right_long")
    tiles = []
    for i, line in enumerate(table.lines.tolist()):
        if not lat0[i] > lat1[i]:
            raise FormatError(csv_path, f"Top_left_lat {lat0[i]!r} must be north of (greater "
                                        f"than) Bottom_right_lat {lat1[i]!r}", line=line,
                              field="Bottom_right_lat")
        if not lon0[i] < lon1[i]:
            raise FormatError(csv_path, f"Top_left_lon {lon0[i]!r} must be west of (less than) "
                                        f"Bottom_right_long {lon1[i]!r} (tiles crossing the "
                                        "antimeridian are not supported)", line=line,
                              field="Bottom_right_long")
        img_path = folder / names[i]
        try:
            data = img_path.read_bytes()
        except FileNotFoundError:
            raise FormatError(csv_path, f"tile image '{names[i]}' not found (looked for "
                                        f"{img_path})", line=line, field="Filename") from None
        except OSError as exc:
            raise FormatError(csv_path, f"cannot read tile image '{names[i]}': "
                                        f"{exc.strerror or exc}", line=line,
                              field="Filename") from None
        img = decode_image(data)
        if img is None:
            raise FormatError(csv_path, f"tile image '{names[i]}' is not a readable PNG or "
                                        "JPEG image", line=line, field="Filename")
        tiles.append(MapTile(names[i], img, float(lat0[i]), float(lon0[i]), float(lat1[i]),
                             float(lon1[i]), digest=hashlib.sha256(data).hexdigest()))
    return MapSource(tuple(tiles), MapFormat.TILES, folder)


def _check_name(name: str) -> str:
    p = Path(name)
    if (not name or name != name.strip() or "\n" in name or "\r" in name or p.is_absolute()
            or ".." in p.parts):
        raise ValueError(f"tile name {name!r} must be a relative path inside the folder "
                         "(no '..', line breaks or surrounding spaces)")
    if p.suffix.lower() not in _IMAGE_EXT:
        raise ValueError(f"tile name {name!r} must end in .png, .jpg or .jpeg")
    return name


def _encode(tile: MapTile, jpeg_quality: int) -> bytes:
    ext = _IMAGE_EXT[Path(tile.name).suffix.lower()]
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if ext == ".jpg" else []
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(tile.image), params)
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 images
        raise ValueError(f"cannot encode tile '{tile.name}'")
    return buf.tobytes()


def _write_into(folder: Path, tiles: Sequence[MapTile], jpeg_quality: int) -> None:
    for tile in tiles:
        target = folder / tile.name
        target.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(target) as tmp:
            tmp.write_bytes(_encode(tile, jpeg_quality))
    with atomic_path(folder / TILES_CSV) as tmp:
        write_table(tmp, TILES_HEADER, [
            (Kind.TEXT, [t.name for t in tiles]),
            (Kind.FLOAT, [t.top_left_lat for t in tiles]),
            (Kind.FLOAT, [t.top_left_lon for t in tiles]),
            (Kind.FLOAT, [t.bottom_right_lat for t in tiles]),
            (Kind.FLOAT, [t.bottom_right_lon for t in tiles])])


def write_tiles(folder: str | Path, tiles: Sequence[MapTile], *, jpeg_quality: int = 95) -> Path:
    """Write tiles and their ``tiles.csv`` (readable back by :func:`read_tiles`).

    A new folder is assembled under a temporary name next to it and renamed into place;
    into an existing folder each image is replaced atomically and ``tiles.csv`` is written
    last, so a failure never leaves a ``tiles.csv`` naming missing or half-written images.
    Corners are written with full precision (exact round trip); the image format follows
    each name's extension (PNG lossless, JPEG at ``jpeg_quality``).

    Args:
        folder: the map folder (created if needed; its parent must exist).
        tiles: the tiles, in painting order; names must be unique relative paths.
        jpeg_quality: JPEG quality 1-100 for ``.jpg`` names.

    Returns:
        The folder.

    Raises:
        ValueError: no tiles, a bad or duplicate name.
    """
    folder = Path(folder)
    tiles = list(tiles)
    if not tiles:
        raise ValueError("write_tiles needs at least one tile")
    names = [_check_name(t.name) for t in tiles]
    if len(set(names)) != len(names):
        raise ValueError("tile names must be unique")
    if folder.is_dir():
        _write_into(folder, tiles, jpeg_quality)
        return folder
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.", suffix=".tmp"))
    try:
        _write_into(tmp, tiles, jpeg_quality)
        os.chmod(tmp, 0o755)
        os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def area_prefilter(image: np.ndarray, shrink: float) -> tuple[np.ndarray, float, float]:
    """Box-downsample ``image`` when it will be sampled ``shrink`` times coarser (anti-alias).

    Returns the (possibly) reduced image and the column/row scale factors (old px per new px).
    """
    if shrink < 1.5:
        return image, 1.0, 1.0
    h, w = image.shape[:2]
    nw, nh = max(1, int(round(w / shrink))), max(1, int(round(h / shrink)))
    return cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA), w / nw, h / nh


def tiles_from_enu_raster(image: np.ndarray, east0: float, north0: float, gsd: float,
                          frame: LocalFrame, *, tile_px: int = 512, tile_gsd: float | None = None,
                          name_format: str = "tile_r{row:03d}_c{col:03d}.png",
                          ground_alt: float | None = None) -> list[MapTile]:
    """Resample a north-up ENU raster into lat/lon-aligned tiles (pyproj, bilinear).

    The tiles cover the largest lat/lon box inside the raster (meridian convergence makes
    the two grids differ slightly), in square pixels of about ``tile_gsd`` metres.

    Args:
        image: (H, W, 3) BGR or (H, W) uint8; row 0 = north. Pixel (c, r) centre is at
            ENU ``(east0 + (c + 0.5) * gsd, north0 - (r + 0.5) * gsd)``.
        east0, north0: ENU of the raster's outer top-left corner [m].
        gsd: raster pixel size [m/px].
        frame: the local ENU frame of the raster.
        tile_px: tile width/height [px] (edge tiles may be smaller).
        tile_gsd: pixel size of the tiles [m/px] (default: ``gsd``).
        name_format: file name pattern with ``{row}`` and ``{col}`` tile indices.
        ground_alt: ellipsoidal height of the ground [m] (default: the frame origin's).

    Returns:
        The tiles, row-major from the north-west.
    """
    img = np.asarray(image)
    h, w = img.shape[:2]
    tile_gsd = float(gsd if tile_gsd is None else tile_gsd)
    if not (gsd > 0 and tile_gsd > 0 and tile_px >= 1):
        raise ValueError("gsd, tile_gsd and tile_px must be positive")
    alt = frame.origin.alt if ground_alt is None else float(ground_alt)
    # Lat/lon of points along the raster's outer border: the inner box lies inside all.
    s = np.linspace(0.0, 1.0, 33)
    e0, e1, n0, n1 = east0, east0 + w * gsd, north0 - h * gsd, north0
    top = frame.to_geodetic(e0 + s * (e1 - e0), np.full_like(s, n1), 0.0)
    bot = frame.to_geodetic(e0 + s * (e1 - e0), np.full_like(s, n0), 0.0)
    left = frame.to_geodetic(np.full_like(s, e0), n0 + s * (n1 - n0), 0.0)
    right = frame.to_geodetic(np.full_like(s, e1), n0 + s * (n1 - n0), 0.0)
    lat_n, lat_s = float(np.min(top[0])), float(np.max(bot[0]))
    lon_w, lon_e = float(np.max(left[1])), float(np.min(right[1]))
    # Degrees per metre at the raster centre, from pyproj.
    ce, cn = (e0 + e1) / 2, (n0 + n1) / 2
    la, lo, _ = frame.to_geodetic(np.array([ce, ce + 1.0, ce]), np.array([cn, cn, cn + 1.0]), 0.0)
    dlon = tile_gsd * abs(float(lo[1] - lo[0]))
    dlat = tile_gsd * abs(float(la[2] - la[0]))
    nx, ny = int((lon_e - lon_w) / dlon), int((lat_n - lat_s) / dlat)
    if nx < 1 or ny < 1:
        raise ValueError("raster too small for one tile pixel")
    src, fx, fy = area_prefilter(img, tile_gsd / gsd)
    tiles = []
    for tr, r0 in enumerate(range(0, ny, tile_px)):
        for tc, c0 in enumerate(range(0, nx, tile_px)):
            tw, th = min(tile_px, nx - c0), min(tile_px, ny - r0)
            lat_top, lon_left = lat_n - r0 * dlat, lon_w + c0 * dlon
            lat_bot, lon_right = lat_top - th * dlat, lon_left + tw * dlon
            cc, rr = np.meshgrid(np.arange(tw) + 0.5, np.arange(th) + 0.5)
            lon = lon_left + cc * dlon
            lat = lat_top - rr * dlat
            ee, nn, _ = frame.to_enu(lat, lon, np.full_like(lat, alt))
            # raster pixel coordinate (centre convention) in the (pre-filtered) source
            mx = (ee - east0) / gsd / fx - 0.5
            my = (north0 - nn) / gsd / fy - 0.5
            out = cv2.remap(src, mx.astype(np.float32), my.astype(np.float32), cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
            tiles.append(MapTile(name_format.format(row=tr, col=tc), out, lat_top, lon_left,
                                 lat_bot, lon_right))
    return tiles
