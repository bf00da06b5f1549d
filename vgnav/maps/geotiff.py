"""GeoTIFF satellite maps (optional extra ``geotiff``: the ``tifffile`` package).

Supported: one north-up raster in geographic WGS84 coordinates (EPSG:4326), georeferenced
by the ``ModelPixelScaleTag`` (33550) and a single ``ModelTiepointTag`` (33922), as most
GIS tools write it (``gdalwarp -t_srs EPSG:4326``). The ``GeoKeyDirectoryTag`` (34735)
must say ``GTModelTypeGeoKey`` = 2 (geographic) and ``GeographicTypeGeoKey`` = 4326;
``GTRasterTypeGeoKey`` = 2 (PixelIsPoint: tie points at pixel centres) is honoured, the
default is PixelIsArea (tie points at pixel corners). Rotated/sheared rasters
(``ModelTransformationTag``), projected CRSs and several tie points are rejected with a
message saying how to convert the file.

Pixels: 8-bit gray/RGB(A) are used as they are (RGB -> BGR, alpha dropped); other
integer or float samples are stretched linearly from their 0.5th to 99.5th percentile
to 0..255. The raster becomes one :class:`~vgnav.maps.tiles.MapTile`.

``tifffile`` is imported only when a GeoTIFF is read or written.
"""

from __future__ import annotations

import hashlib
import importlib
from pathlib import Path

import cv2
import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.io.atomic import atomic_path
from vgnav.maps.tiles import MapFormat, MapSource, MapTile

__all__ = ["read_geotiff", "write_geotiff", "GEOTIFF_EXTRA_MESSAGE"]

GEOTIFF_EXTRA_MESSAGE = "GeoTIFF maps need the 'geotiff' extra: pip install vgnav[geotiff]"

_PIXEL_SCALE = 33550
_TIEPOINT = 33922
_TRANSFORMATION = 34264
_GEOKEYS = 34735
_KEY_MODEL_TYPE = 1024
_KEY_RASTER_TYPE = 1025
_KEY_GEOGRAPHIC_TYPE = 2048
_KEY_PROJECTED_TYPE = 3072
_MODEL_GEOGRAPHIC = 2
_RASTER_PIXEL_IS_POINT = 2
_EPSG_WGS84 = 4326


def _tifffile():
    """The ``tifffile`` module, or a VgnavError naming the extra to install."""
    try:
        return importlib.import_module("tifffile")
    except ImportError:
        raise VgnavError(GEOTIFF_EXTRA_MESSAGE) from None


def _geokeys(raw) -> dict[int, int]:
    """Inline (SHORT) entries of a GeoKeyDirectory: key id -> value."""
    vals = [int(v) for v in np.asarray(raw).ravel()]
    if len(vals) < 4:
        return {}
    n = vals[3]
    keys = {}
    for i in range(n):
        entry = vals[4 + 4 * i: 8 + 4 * i]
        if len(entry) == 4 and entry[1] == 0:  # location 0: value stored inline
            keys[entry[0]] = entry[3]
    return keys


def _to_uint8(arr: np.ndarray) -> np.ndarray:
    if arr.dtype == np.uint8:
        return arr
    a = arr.astype(np.float64)
    finite = a[np.isfinite(a)]
    if finite.size == 0:
        return np.zeros(arr.shape, np.uint8)
    lo, hi = np.percentile(finite, [0.5, 99.5])
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    out = np.clip((np.nan_to_num(a, nan=lo) - lo) * scale, 0, 255)
    return np.round(out).astype(np.uint8)


def read_geotiff(path: str | Path) -> MapSource:
    """Read a north-up EPSG:4326 GeoTIFF as a one-tile :class:`MapSource`.

    Args:
        path: the ``.tif`` / ``.tiff`` file.

    Returns:
        MapSource with format GEOTIFF.

    Raises:
        VgnavError: ``tifffile`` is not installed (the 'geotiff' extra).
        FormatError: missing file, not a TIFF, missing/unsupported georeferencing (the
            message names the tag), unsupported pixel layout.
    """
    tifffile = _tifffile()
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(path, "file not found (expected a GeoTIFF)") from None
    except OSError as exc:
        raise FormatError(path, f"cannot read file: {exc.strerror or exc}") from None
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            tags = {tag.code: tag.value for tag in page.tags.values()}
            arr = page.asarray()
            axes = getattr(page, "axes", "")
    except Exception as exc:  # tifffile raises various errors on bad input
        raise FormatError(path, f"not a readable TIFF file ({exc})") from None
    if _TRANSFORMATION in tags:
        m = np.asarray(tags[_TRANSFORMATION], float).reshape(4, 4)
        if abs(m[0, 1]) > 0 or abs(m[1, 0]) > 0:
            raise FormatError(path, "raster is rotated or sheared (ModelTransformationTag); "
                                    "warp it north-up first (gdalwarp -t_srs EPSG:4326)",
                              field="ModelTransformationTag")
        scale = (m[0, 0], -m[1, 1], 0.0)
        tie = (0.0, 0.0, 0.0, m[0, 3], m[1, 3], 0.0)
    else:
        if _PIXEL_SCALE not in tags:
            raise FormatError(path, "no ModelPixelScaleTag (33550): not a georeferenced "
                                    "GeoTIFF", field="ModelPixelScaleTag")
        if _TIEPOINT not in tags:
            raise FormatError(path, "no ModelTiepointTag (33922): not a georeferenced GeoTIFF",
                              field="ModelTiepointTag")
        scale = tuple(float(v) for v in np.asarray(tags[_PIXEL_SCALE]).ravel()[:3])
        tie_all = np.asarray(tags[_TIEPOINT], float).ravel()
        if tie_all.size != 6:
            raise FormatError(path, f"{tie_all.size // 6} tie points: only one tie point with "
                                    "a pixel scale is supported (warp the raster first)",
                              field="ModelTiepointTag")
        tie = tuple(float(v) for v in tie_all)
    keys = _geokeys(tags.get(_GEOKEYS, ()))
    model = keys.get(_KEY_MODEL_TYPE)
    if model != _MODEL_GEOGRAPHIC:
        proj = keys.get(_KEY_PROJECTED_TYPE)
        what = f"projected CRS EPSG:{proj}" if proj else f"GTModelTypeGeoKey {model}"
        raise FormatError(path, f"{what}: only geographic WGS84 (EPSG:4326) rasters are "
                                "supported; reproject with gdalwarp -t_srs EPSG:4326",
                          field="GTModelTypeGeoKey")
    epsg = keys.get(_KEY_GEOGRAPHIC_TYPE)
    if epsg != _EPSG_WGS84:
        raise FormatError(path, f"GeographicTypeGeoKey is {epsg}, expected 4326 (WGS84)",
                          field="GeographicTypeGeoKey")
    sx, sy = scale[0], scale[1]
    if not (np.isfinite(sx) and np.isfinite(sy) and sx > 0 and sy > 0):
        raise FormatError(path, f"pixel scale ({sx}, {sy}) must be positive (north-up)",
                          field="ModelPixelScaleTag")
    if arr.ndim == 3 and axes.startswith("S"):
        arr = np.moveaxis(arr, 0, -1)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        img = cv2.cvtColor(_to_uint8(arr[:, :, :3]), cv2.COLOR_RGB2BGR)
    elif arr.ndim == 2:
        img = _to_uint8(arr)
    else:
        raise FormatError(path, f"unsupported pixel layout {arr.shape} (axes '{axes}'); "
                                "expected gray or RGB(A)")
    h, w = img.shape[:2]
    i, j, _, x, y, _ = tie
    if keys.get(_KEY_RASTER_TYPE) == _RASTER_PIXEL_IS_POINT:
        i, j = i + 0.5, j + 0.5  # tie point at a pixel centre -> raster-space corner offset
    lon_w = x - i * sx
    lat_n = y + j * sy
    lon_e, lat_s = lon_w + w * sx, lat_n - h * sy
    if not (-90 <= lat_s < lat_n <= 90 and -180 <= lon_w < lon_e <= 180):
        raise FormatError(path, f"raster extent lat [{lat_s}, {lat_n}], lon [{lon_w}, {lon_e}] "
                                "is outside WGS84 degrees", field="ModelTiepointTag")
    tile = MapTile(path.name, np.ascontiguousarray(img), lat_n, lon_w, lat_s, lon_e,
                   digest=hashlib.sha256(data).hexdigest())
    return MapSource((tile,), MapFormat.GEOTIFF, path)


def write_geotiff(path: str | Path, tile: MapTile) -> Path:
    """Write a tile as a north-up EPSG:4326 GeoTIFF (PixelIsArea), atomically.

    Args:
        path: output file.
        tile: the raster and its corners.

    Returns:
        The path.

    Raises:
        VgnavError: ``tifffile`` is not installed (the 'geotiff' extra).
    """
    tifffile = _tifffile()
    path = Path(path)
    w, h = tile.size
    sx = (tile.bottom_right_lon - tile.top_left_lon) / w
    sy = (tile.top_left_lat - tile.bottom_right_lat) / h
    img = np.asarray(tile.image)
    photometric = "minisblack"
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        photometric = "rgb"
    geokeys = (1, 1, 0, 3,
               _KEY_MODEL_TYPE, 0, 1, _MODEL_GEOGRAPHIC,
               _KEY_RASTER_TYPE, 0, 1, 1,
               _KEY_GEOGRAPHIC_TYPE, 0, 1, _EPSG_WGS84)
    extratags = [(_PIXEL_SCALE, "d", 3, (sx, sy, 0.0), True),
                 (_TIEPOINT, "d", 6, (0.0, 0.0, 0.0, tile.top_left_lon, tile.top_left_lat, 0.0),
                  True),
                 (_GEOKEYS, "H", len(geokeys), geokeys, True)]
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, np.ascontiguousarray(img), photometric=photometric,
                         extratags=extratags)
    return path
