"""Tests for vgnav.geo: ENU frame against independent pyproj computations, and UTM zones."""

from __future__ import annotations

import math

import numpy as np
import pyproj
import pytest

from vgnav.flight import GeodeticOrigin
from vgnav.geo import LocalFrame, utm_crs_for, utm_epsg_for

# A spread of origins: AFRC helipad, southern hemisphere, near a pole, on the antimeridian,
# on the equator / prime meridian.
ORIGINS = [
    (34.9590925, -117.881736, 668.0),
    (-33.8688, 151.2093, 40.0),
    (89.5, 45.0, 2500.0),
    (-12.0, 179.999, -30.0),
    (0.0, 0.0, 0.0),
]

GEOD = pyproj.Geod(ellps="WGS84")
# Range of the ellipsoid's principal radii of curvature: meridional M at the equator
# a(1-e^2) = 6335439 m, up to the polar radius a^2/b = 6399594 m.
R_MIN, R_MAX = 6.335e6, 6.400e6


def _ecef_to_enu_reference(lat0: float, lon0: float, alt0: float, lat, lon, alt) -> np.ndarray:
    """Independent ENU: pyproj's EPSG:4979 -> EPSG:4978 (ECEF) plus the ENU rotation matrix."""
    to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    x0 = np.array(to_ecef.transform(lon0, lat0, alt0))
    x = np.column_stack(to_ecef.transform(np.asarray(lon), np.asarray(lat), np.asarray(alt)))
    phi, lam = math.radians(lat0), math.radians(lon0)
    rot = np.array([
        [-math.sin(lam), math.cos(lam), 0.0],
        [-math.sin(phi) * math.cos(lam), -math.sin(phi) * math.sin(lam), math.cos(phi)],
        [math.cos(phi) * math.cos(lam), math.cos(phi) * math.sin(lam), math.sin(phi)],
    ])
    return (x - x0) @ rot.T


def _random_enu(rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    return np.column_stack([rng.uniform(-radius, radius, n), rng.uniform(-radius, radius, n),
                            rng.uniform(-200.0, 5000.0, n)])


@pytest.mark.parametrize("origin", ORIGINS)
def test_round_trip(origin):
    rng = np.random.default_rng(12345)
    frame = LocalFrame(*origin)
    enu = _random_enu(rng, 500, 50_000.0)
    lat, lon, alt = frame.to_geodetic(enu[:, 0], enu[:, 1], enu[:, 2])
    e, n, u = frame.to_enu(lat, lon, alt)
    np.testing.assert_allclose(np.column_stack([e, n, u]), enu, rtol=0, atol=1e-6)
    # and geodetic -> ENU -> geodetic
    lat2, lon2, alt2 = frame.to_geodetic(e, n, u)
    np.testing.assert_allclose(lat2, lat, rtol=0, atol=1e-11)
    dlon = (np.asarray(lon2) - np.asarray(lon) + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(dlon, 0.0, atol=1e-11 / max(math.cos(math.radians(origin[0])), 1e-3))
    np.testing.assert_allclose(alt2, alt, rtol=0, atol=1e-6)


@pytest.mark.parametrize("origin", ORIGINS)
def test_origin_maps_to_zero(origin):
    frame = LocalFrame(*origin)
    e, n, u = frame.to_enu(*origin)
    assert abs(e) < 1e-8 and abs(n) < 1e-8 and abs(u) < 1e-8
    lat, lon, alt = frame.to_geodetic(0.0, 0.0, 0.0)
    assert lat == pytest.approx(origin[0], abs=1e-12)
    assert alt == pytest.approx(origin[2], abs=1e-8)
    if abs(origin[0]) < 89.9:
        assert lon == pytest.approx(origin[1], abs=1e-11)


@pytest.mark.parametrize("origin", ORIGINS)
@pytest.mark.parametrize("h", [1.0, 123.4, 10_000.0])
def test_straight_up_is_pure_u(origin, h):
    frame = LocalFrame(*origin)
    e, n, u = frame.to_enu(origin[0], origin[1], origin[2] + h)
    assert u == pytest.approx(h, abs=1e-7)
    assert abs(e) < 1e-7 and abs(n) < 1e-7


@pytest.mark.parametrize("origin", [o for o in ORIGINS if abs(o[0]) < 80.0])
@pytest.mark.parametrize("dlat", [1e-4, 1e-3, -5e-3])
def test_north_offset_matches_meridian_arc(origin, dlat):
    # Geod works on the ellipsoid surface, so the frame and the point are at height 0
    # (at height h every horizontal distance would grow by a factor (R + h) / R).
    lat0, lon0, _ = origin
    frame = LocalFrame(lat0, lon0, 0.0)
    e, n, u = frame.to_enu(lat0 + dlat, lon0, 0.0)
    az, _, s = GEOD.inv(lon0, lat0, lon0, lat0 + dlat)  # meridian arc on the ellipsoid
    assert abs(e) < 1e-6
    # chord vs arc differ by ~ s^3 / (6 M^2) (< 1e-4 m at 550 m); assert to a tenth of a mm
    assert abs(n) == pytest.approx(s, abs=1e-4)
    assert math.copysign(1.0, n) == math.copysign(1.0, dlat)
    assert abs(az) < 1e-9 or abs(abs(az) - 180.0) < 1e-9
    # The meridian curves down from the tangent plane: u ~ -s^2/(2M), M = s/dphi.
    m_local = s / math.radians(abs(dlat))
    assert u == pytest.approx(-s * s / (2.0 * m_local), rel=1e-2)
    assert R_MIN < m_local < R_MAX


@pytest.mark.parametrize("origin", [o for o in ORIGINS if abs(o[0]) < 80.0])
@pytest.mark.parametrize("dlon", [1e-4, 1e-3, -5e-3])
def test_east_offset_matches_geodesic(origin, dlon):
    lat0, lon0, _ = origin  # on the ellipsoid surface, as Geod (see the north test)
    frame = LocalFrame(lat0, lon0, 0.0)
    lat1, lon1 = lat0, lon0 + dlon
    e, n, u = frame.to_enu(lat1, lon1, 0.0)
    az, _, s = GEOD.inv(lon0, lat0, lon1, lat1)
    chord = math.sqrt(e * e + n * n + u * u)
    assert chord == pytest.approx(s, abs=1e-4)  # chord vs geodesic: ~ s^3/(24 R^2)
    assert math.copysign(1.0, e) == math.copysign(1.0, dlon)
    # Horizontal direction of the chord = direction of the normal section = geodesic azimuth
    # (their difference is of order e^2 (s/N)^2, far below 1e-7 rad here).
    bearing = math.degrees(math.atan2(e, n))
    assert bearing == pytest.approx(az, abs=1e-5)
    # Drop below the tangent plane bounded by the ellipsoid's radii of curvature.
    assert -s * s / (2.0 * R_MIN) * 1.001 < u < -s * s / (2.0 * R_MAX) * 0.999


@pytest.mark.parametrize("origin", ORIGINS)
def test_matches_ecef_plus_rotation(origin):
    rng = np.random.default_rng(7)
    frame = LocalFrame(*origin)
    # random geodetic points around the origin, up to ~100 km away
    lat = np.clip(origin[0] + rng.uniform(-0.9, 0.9, 300), -90.0, 90.0)
    lon = origin[1] + rng.uniform(-0.9, 0.9, 300)
    lon = (lon + 180.0) % 360.0 - 180.0
    alt = rng.uniform(-100.0, 8000.0, 300)
    e, n, u = frame.to_enu(lat, lon, alt)
    ref = _ecef_to_enu_reference(*origin, lat, lon, alt)
    np.testing.assert_allclose(np.column_stack([e, n, u]), ref, rtol=0, atol=1e-6)


def test_shapes_and_scalars():
    frame = LocalFrame(*ORIGINS[0])
    out = frame.to_enu(34.96, -117.88, 700.0)
    assert all(isinstance(v, float) for v in out)
    lat = np.full((2, 3), 34.96)
    e, n, u = frame.to_enu(lat, -117.88, 700.0)  # broadcast scalars against a (2, 3) array
    assert e.shape == n.shape == u.shape == (2, 3)
    ref = frame.to_enu(34.96, -117.88, 700.0)
    np.testing.assert_allclose(e, ref[0])
    lat2, lon2, alt2 = frame.to_geodetic(e, n, u)
    assert lat2.shape == (2, 3)
    np.testing.assert_allclose(lat2, lat, atol=1e-11)
    empty = frame.to_enu(np.array([]), np.array([]), np.array([]))
    assert all(v.shape == (0,) for v in empty)
    with pytest.raises(ValueError, match="broadcast"):
        frame.to_enu(np.zeros(2), np.zeros(3), 0.0)


def test_numpy_float_origin_same_as_python_float():
    """np.float64 origins must give the same frame (their repr is not a plain number)."""
    o = ORIGINS[0]
    a = LocalFrame(*o)
    b = LocalFrame(*(np.float64(v) for v in o))
    assert "np.float64" not in b.pipeline
    assert b.origin == a.origin
    pa = a.to_enu(34.96, -117.87, 650.0)
    pb = b.to_enu(34.96, -117.87, 650.0)
    assert pa == pb


def test_origin_property_and_from_origin():
    org = GeodeticOrigin(*ORIGINS[1])
    frame = LocalFrame.from_origin(org)
    assert frame.origin == org
    assert isinstance(frame.origin.lat, float)
    np.testing.assert_allclose(frame.to_enu(org.lat, org.lon, org.alt), 0.0, atol=1e-8)


@pytest.mark.parametrize("bad", [(90.5, 0.0, 0.0), (-91.0, 0.0, 0.0), (float("nan"), 0.0, 0.0),
                                 (0.0, float("inf"), 0.0), (0.0, 0.0, float("nan")),
                                 (0.0, 181.0, 0.0), ("north", 0.0, 0.0)])
def test_bad_origin(bad):
    with pytest.raises(ValueError):
        LocalFrame(*bad)


def test_bad_points():
    frame = LocalFrame(*ORIGINS[0])
    with pytest.raises(ValueError, match="lat"):
        frame.to_enu(95.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="lat"):
        frame.to_enu(np.array([34.0, -90.01]), 0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        frame.to_enu(34.0, np.nan, 0.0)
    with pytest.raises(ValueError, match="finite"):
        frame.to_geodetic(0.0, 0.0, np.inf)


@pytest.mark.parametrize("lat, lon, epsg", [
    (34.9054, -117.8839, 32611),   # Edwards AFB, California
    (-33.8688, 151.2093, 32756),   # Sydney
    (51.5074, -0.1278, 32630),     # London
    (35.6762, 139.6503, 32654),    # Tokyo
    (-22.9068, -43.1729, 32723),   # Rio de Janeiro
    (34.9054, -117.8839 + 360.0, 32611),  # longitude given in [0, 360)
    (34.0, -120.0, 32611),         # on a zone boundary: the zone to the east
    (0.0, 3.0, 32631),             # on the equator: northern hemisphere
])
def test_utm_zone(lat, lon, epsg):
    assert utm_epsg_for(lat, lon) == epsg
    crs = utm_crs_for(lat, lon)
    assert isinstance(crs, pyproj.CRS)
    assert crs.to_epsg() == epsg
    assert crs.is_projected and "UTM" in crs.name


def test_utm_zone_contains_point_near_central_meridian():
    """Independent check: the picked zone's central meridian is within 3 deg of the point."""
    for lon in np.linspace(-179.5, 179.5, 37):
        crs = utm_crs_for(10.0, float(lon))
        # EPSG parameter 8802: longitude of natural origin (the zone's central meridian)
        cm = next(p.value for p in crs.coordinate_operation.params if p.code == "8802")
        assert abs(((lon - cm) + 180.0) % 360.0 - 180.0) <= 3.0


@pytest.mark.parametrize("lat, lon", [(85.0, 0.0), (-81.0, 10.0), (float("nan"), 0.0),
                                      (0.0, float("inf")), (95.0, 0.0)])
def test_utm_outside_domain(lat, lon):
    with pytest.raises(ValueError):
        utm_crs_for(lat, lon)
