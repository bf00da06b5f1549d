"""Satellite map sources and the cached, north-up map pyramid.

* :mod:`vgnav.maps.tiles`: ``tiles.csv`` tile folders (read/write), :class:`MapSource`.
* :mod:`vgnav.maps.geotiff`: north-up EPSG:4326 GeoTIFFs (optional 'geotiff' extra).
* :mod:`vgnav.maps.pyramid`: resampling to an ENU raster at a chosen GSD, coarser levels,
  precomputed SIFT features and orientation-histogram integrals, npz cache.

This module holds the format dispatch: :func:`load_map_source`, and the ``flight.yaml``
``map: {path, format}`` block (:func:`map_spec_from_flight_extra`, :func:`load_flight_map`).
"""

from __future__ import annotations

from pathlib import Path

from vgnav.errors import FormatError, VgnavError
from vgnav.maps.tiles import MapFormat, MapSource, MapTile, read_tiles, write_tiles

__all__ = ["MapFormat", "MapSource", "MapTile", "load_map_source", "map_spec_from_flight_extra",
           "load_flight_map", "read_tiles", "write_tiles"]

_GEOTIFF_SUFFIXES = (".tif", ".tiff")
_MAP_KEYS = ("path", "format")


def load_map_source(path: str | Path, format: MapFormat) -> MapSource:  # noqa: A002 (API name)
    """Read a satellite map.

    Args:
        path: tile folder (or its ``tiles.csv``) for TILES; the ``.tif`` file for GEOTIFF.
        format: the storage format.

    Raises:
        VgnavError / FormatError: see :func:`vgnav.maps.tiles.read_tiles` and
            :func:`vgnav.maps.geotiff.read_geotiff`.
    """
    if not isinstance(format, MapFormat):
        raise TypeError(f"format must be a MapFormat, got {format!r}")
    if format is MapFormat.TILES:
        return read_tiles(path)
    from vgnav.maps.geotiff import read_geotiff  # tifffile stays optional
    return read_geotiff(path)


def map_spec_from_flight_extra(extra: dict, flight_dir: str | Path) -> tuple[Path, MapFormat]:
    """Validate ``flight.yaml``'s ``map:`` block (kept verbatim in ``Flight.extra``).

    The block is ``map: {path: PATH, format: tiles|geotiff}``; ``PATH`` is relative to the
    flight directory (absolute paths are kept). ``format`` may be left out: a ``.tif`` /
    ``.tiff`` file means geotiff, anything else tiles.

    Args:
        extra: ``Flight.extra`` (the unknown flight.yaml keys).
        flight_dir: the flight directory.

    Returns:
        ``(resolved path, format)``.

    Raises:
        VgnavError: no ``map`` key.
        FormatError: (naming ``flight.yaml`` and the field ``map`` / ``map.path`` /
            ``map.format``) not a mapping, unknown keys, missing or non-string path, unknown
            format, path that does not exist.
    """
    flight_dir = Path(flight_dir)
    yaml_path = flight_dir / "flight.yaml"
    if "map" not in extra:
        raise VgnavError(f"{yaml_path}: no 'map' entry; add map: {{path: MAP, format: "
                         "tiles|geotiff}} (path relative to the flight directory)")
    spec = extra["map"]
    if not isinstance(spec, dict):
        raise FormatError(yaml_path, f"expected a mapping {{path: ..., format: tiles|geotiff}}, "
                                     f"got {type(spec).__name__} {spec!r}", field="map")
    unknown = [str(k) for k in spec if k not in _MAP_KEYS]
    if unknown:
        raise FormatError(yaml_path, f"unknown key(s) {', '.join(unknown)}; expected "
                                     f"{', '.join(_MAP_KEYS)}", field=f"map.{unknown[0]}")
    raw = spec.get("path")
    if not isinstance(raw, str) or not raw.strip():
        raise FormatError(yaml_path, f"expected a non-empty path string, got {raw!r}",
                          field="map.path")
    path = Path(raw).expanduser()
    if not path.is_absolute():
        path = flight_dir / path
    fmt_raw = spec.get("format")
    if fmt_raw is None:
        fmt = MapFormat.GEOTIFF if path.suffix.lower() in _GEOTIFF_SUFFIXES else MapFormat.TILES
    else:
        choices = {f.value: f for f in MapFormat}
        key = fmt_raw.strip().lower() if isinstance(fmt_raw, str) else fmt_raw
        if key not in choices:
            raise FormatError(yaml_path, f"unknown map format {fmt_raw!r}; expected one of "
                                         f"{', '.join(choices)}", field="map.format")
        fmt = choices[key]
    if not path.exists():
        raise FormatError(yaml_path, f"map path '{raw}' not found (resolved to {path})",
                          field="map.path")
    if fmt is MapFormat.TILES and not path.is_dir() and path.name != "tiles.csv":
        raise FormatError(yaml_path, f"map path '{raw}' is a file; format tiles expects the "
                                     "folder holding tiles.csv", field="map.path")
    if fmt is MapFormat.GEOTIFF and path.is_dir():
        raise FormatError(yaml_path, f"map path '{raw}' is a folder; format geotiff expects "
                                     "a .tif file", field="map.path")
    return path, fmt


def load_flight_map(extra: dict, flight_dir: str | Path) -> MapSource:
    """:func:`map_spec_from_flight_extra` then :func:`load_map_source`."""
    path, fmt = map_spec_from_flight_extra(extra, flight_dir)
    return load_map_source(path, fmt)
