"""Geodesy: the local ENU world frame and UTM zone selection, all through pyproj.

The world frame of vgnav is East-North-Up [m] about a geodetic origin (WGS84
latitude/longitude [deg], ellipsoidal height [m]). :class:`LocalFrame` converts
between WGS84 geodetic coordinates and that frame with PROJ's ``topocentric``
conversion (geodetic -> geocentric ECEF -> topocentric ENU), so no geodesy is
hand-rolled here. :func:`utm_crs_for` picks the UTM zone CRS for a map.

Axis orders at the boundary: the public functions take and return
``(lat, lon, alt)`` and ``(e, n, u)``; pyproj's pipeline itself works in
``(lon, lat, h)`` order, which is handled internally.
"""

from __future__ import annotations

import math

import numpy as np
import pyproj
from pyproj.aoi import AreaOfInterest
from pyproj.database import query_utm_crs_info
from pyproj.enums import TransformDirection

from vgnav.flight import GeodeticOrigin

ArrayLike = float | np.ndarray

__all__ = ["LocalFrame", "utm_crs_for", "utm_epsg_for"]


def _check_origin(lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    """Validate an origin and return it as plain Python floats."""
    try:
        lat_f, lon_f, alt_f = float(lat), float(lon), float(alt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"origin must be three numbers (lat, lon, alt), got "
                         f"({lat!r}, {lon!r}, {alt!r})") from exc
    for name, value in (("lat", lat_f), ("lon", lon_f), ("alt", alt_f)):
        if not math.isfinite(value):
            raise ValueError(f"origin {name} must be finite, got {value!r}")
    if not -90.0 <= lat_f <= 90.0:
        raise ValueError(f"origin lat must be in [-90, 90] deg, got {lat_f!r}")
    if not -180.0 <= lon_f <= 180.0:
        raise ValueError(f"origin lon must be in [-180, 180] deg, got {lon_f!r}")
    return lat_f, lon_f, alt_f


def _as_float_arrays(names: tuple[str, str, str], *values: ArrayLike
                     ) -> tuple[list[np.ndarray], tuple[int, ...], bool]:
    """Broadcast three inputs to float arrays; return them, their shape, and whether all were scalar."""
    try:
        arrays = [np.asarray(v, dtype=float) for v in values]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{', '.join(names)} must be numbers or numeric arrays") from exc
    try:
        broadcast = np.broadcast_arrays(*arrays)
    except ValueError as exc:
        shapes = ", ".join(f"{n}{a.shape}" for n, a in zip(names, arrays))
        raise ValueError(f"input shapes do not broadcast: {shapes}") from exc
    for name, arr in zip(names, broadcast):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite (no NaN/inf)")
    scalar = all(a.ndim == 0 for a in arrays)
    return [np.ascontiguousarray(b, dtype=float) for b in broadcast], broadcast[0].shape, scalar


def _shape_back(values: tuple[np.ndarray, ...], shape: tuple[int, ...], scalar: bool
                ) -> tuple[ArrayLike, ArrayLike, ArrayLike]:
    """Reshape pyproj's flat outputs to ``shape``; plain floats when the inputs were scalars."""
    out = tuple(np.asarray(v, dtype=float).reshape(shape) for v in values)
    if scalar:
        return float(out[0]), float(out[1]), float(out[2])
    return out  # type: ignore[return-value]


class LocalFrame:
    """Local East-North-Up frame [m] about a WGS84 geodetic origin.

    The conversion is PROJ's ``cart`` + ``topocentric`` pipeline on the WGS84
    ellipsoid (exact, not a flat-earth approximation): ENU is the geocentric
    offset from the origin rotated into the origin's local tangent frame
    (e toward east, n toward north, u along the ellipsoid normal).

    Args:
        lat: origin latitude [deg], in [-90, 90].
        lon: origin longitude [deg], in [-180, 180].
        alt: origin ellipsoidal height [m].

    Raises:
        ValueError: if the origin is not finite or out of range.
    """

    def __init__(self, lat: float, lon: float, alt: float) -> None:
        self._lat, self._lon, self._alt = _check_origin(lat, lon, alt)
        # repr(float) keeps full precision and never yields "np.float64(...)".
        pipeline = (
            "+proj=pipeline "
            "+step +proj=cart +ellps=WGS84 "
            "+step +proj=topocentric +ellps=WGS84 "
            f"+lat_0={self._lat!r} +lon_0={self._lon!r} +h_0={self._alt!r}"
        )
        self._pipeline = pipeline
        self._transformer = pyproj.Transformer.from_pipeline(pipeline)

    @classmethod
    def from_origin(cls, origin: GeodeticOrigin) -> "LocalFrame":
        """Frame about a :class:`~vgnav.flight.GeodeticOrigin`."""
        return cls(origin.lat, origin.lon, origin.alt)

    @property
    def origin(self) -> GeodeticOrigin:
        """The geodetic origin (WGS84 lat/lon [deg], ellipsoidal height [m])."""
        return GeodeticOrigin(self._lat, self._lon, self._alt)

    @property
    def pipeline(self) -> str:
        """The PROJ pipeline string used for the conversion."""
        return self._pipeline

    def __repr__(self) -> str:
        return f"LocalFrame(lat={self._lat!r}, lon={self._lon!r}, alt={self._alt!r})"

    def to_enu(self, lat: ArrayLike, lon: ArrayLike, alt: ArrayLike
               ) -> tuple[ArrayLike, ArrayLike, ArrayLike]:
        """WGS84 geodetic coordinates to ENU about the origin.

        Args:
            lat: latitude [deg], in [-90, 90]; scalar or array.
            lon: longitude [deg]; scalar or array.
            alt: ellipsoidal height [m]; scalar or array.

        Returns:
            ``(e, n, u)`` [m] in the broadcast shape of the inputs (floats for scalar inputs).

        Raises:
            ValueError: on non-finite input, latitude out of range, or unbroadcastable shapes.
        """
        (la, lo, h), shape, scalar = _as_float_arrays(("lat", "lon", "alt"), lat, lon, alt)
        if np.any(np.abs(la) > 90.0):
            bad = la[np.abs(la) > 90.0].ravel()[0]
            raise ValueError(f"lat must be in [-90, 90] deg, got {bad!r}")
        e, n, u = self._transformer.transform(lo.ravel(), la.ravel(), h.ravel(), errcheck=True)
        return _shape_back((e, n, u), shape, scalar)

    def to_geodetic(self, e: ArrayLike, n: ArrayLike, u: ArrayLike
                    ) -> tuple[ArrayLike, ArrayLike, ArrayLike]:
        """ENU about the origin to WGS84 geodetic coordinates.

        Args:
            e, n, u: east, north, up [m]; scalars or arrays.

        Returns:
            ``(lat, lon, alt)``: latitude/longitude [deg], ellipsoidal height [m], in the
            broadcast shape of the inputs (floats for scalar inputs).

        Raises:
            ValueError: on non-finite input or unbroadcastable shapes.
        """
        (ee, nn, uu), shape, scalar = _as_float_arrays(("e", "n", "u"), e, n, u)
        lo, la, h = self._transformer.transform(ee.ravel(), nn.ravel(), uu.ravel(),
                                                direction=TransformDirection.INVERSE,
                                                errcheck=True)
        return _shape_back((la, lo, h), shape, scalar)


def utm_crs_for(lat: float, lon: float) -> pyproj.CRS:
    """The WGS84 UTM zone CRS (EPSG:326zz north / 327zz south) containing a point.

    Zones come from the EPSG database's areas of use (pyproj's
    ``query_utm_crs_info``). On a zone or hemisphere boundary the point belongs to
    the zone east of it and to the northern hemisphere at the equator (the usual
    convention). The Norway/Svalbard exceptions are not applied (the EPSG areas of
    use are the regular 6 deg grid).

    Args:
        lat: latitude [deg], in [-80, 84] (the UTM domain).
        lon: longitude [deg]; wrapped into [-180, 180).

    Raises:
        ValueError: if the point is not finite or outside the UTM domain.
    """
    lat_f, lon_f = float(lat), float(lon)
    if not (math.isfinite(lat_f) and math.isfinite(lon_f)):
        raise ValueError(f"lat/lon must be finite, got ({lat!r}, {lon!r})")
    if not -90.0 <= lat_f <= 90.0:
        raise ValueError(f"lat must be in [-90, 90] deg, got {lat_f!r}")
    lon_f = (lon_f + 180.0) % 360.0 - 180.0
    infos = query_utm_crs_info(
        datum_name="WGS 84",
        area_of_interest=AreaOfInterest(west_lon_degree=lon_f, south_lat_degree=lat_f,
                                        east_lon_degree=lon_f, north_lat_degree=lat_f),
    )
    if not infos:
        raise ValueError(f"no WGS84 UTM zone contains lat={lat_f!r}, lon={lon_f!r} "
                         "(UTM covers latitudes -80 to 84 deg)")
    # On a boundary several zones touch the point: take the one whose area starts at
    # (or west/south of) it furthest east/north, i.e. the zone east of a meridian
    # boundary and the northern hemisphere at the equator.
    best = max(infos, key=lambda info: (info.area_of_use.west, info.area_of_use.south))
    return pyproj.CRS.from_authority(best.auth_name, best.code)


def utm_epsg_for(lat: float, lon: float) -> int:
    """EPSG code of :func:`utm_crs_for` ``(lat, lon)`` (e.g. 32611 for Edwards AFB)."""
    crs = utm_crs_for(lat, lon)
    code = crs.to_epsg()
    if code is None:  # pragma: no cover - every WGS84 UTM zone has an EPSG code
        raise ValueError(f"UTM CRS {crs.name!r} has no EPSG code")
    return int(code)
