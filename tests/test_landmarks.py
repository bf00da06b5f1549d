"""Tests for vgnav.landmarks: the AFRC helipad table against the paper, and landmarks.csv I/O."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pyproj
import pytest

import vgnav.landmarks as lm
from vgnav.errors import FormatError
from vgnav.flight import Flight, ImuData, Landmarks
from vgnav.geo import LocalFrame, utm_crs_for
from vgnav.io.flight_reader import read_flight
from vgnav.io.flight_writer import write_flight

DATA_CSV = Path(__file__).resolve().parents[1] / "data" / "afrc_helipad.csv"


@pytest.fixture(scope="module")
def table() -> lm.AfrcTable:
    return lm.load_afrc_helipad()


def _enu_residuals(table: lm.AfrcTable) -> tuple[np.ndarray, np.ndarray]:
    """ENU of the table about the paper's centre, and horizontal distance to the paper's E/N."""
    frame = LocalFrame.from_origin(lm.afrc_helipad_centre(table))
    enu = lm.landmarks_enu(lm.afrc_landmarks(table), frame)
    dist = np.hypot(enu[:, 0] - table.east_paper, enu[:, 1] - table.north_paper)
    return enu, dist


# --------------------------------------------------------------------------- the AFRC table


def test_table_contents_match_shipped_csv(table):
    """The loader returns exactly what the CSV says (read here with the csv module)."""
    with DATA_CSV.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 20 == len(table.names)
    assert table.names == tuple(r["name"] for r in rows)
    assert table.abbreviations == tuple(r["abbreviation"] for r in rows)
    for key in ("lat", "lon", "east_paper", "north_paper"):
        np.testing.assert_array_equal(getattr(table, key), [float(r[key]) for r in rows])
    expected = ({f"TLOF_{i}" for i in range(1, 8)} | {f"LIC_{i}" for i in range(1, 6)}
                | {f"{k}_{c}" for k in ("FATO", "SA") for c in ("NE", "NW", "SW", "SE")})
    assert set(table.abbreviations) == expected


def test_table_is_frozen(table):
    with pytest.raises(AttributeError):
        table.lat = np.zeros(3)  # type: ignore[misc]


def test_source_tree_fallback(monkeypatch, table):
    """Without the installed package vgnav._data the table is found in the source tree."""
    def no_package(name):
        raise ModuleNotFoundError(name)
    monkeypatch.setattr(lm.resources, "files", no_package)
    again = lm.load_afrc_helipad()
    assert again.abbreviations == table.abbreviations
    np.testing.assert_array_equal(again.lat, table.lat)


def test_centre_is_mean_of_tlof_1_and_5(table):
    c = lm.afrc_helipad_centre(table)
    i1, i5 = table.abbreviations.index("TLOF_1"), table.abbreviations.index("TLOF_5")
    assert c.lat == pytest.approx((table.lat[i1] + table.lat[i5]) / 2, abs=1e-12)
    assert c.lon == pytest.approx((table.lon[i1] + table.lon[i5]) / 2, abs=1e-12)
    assert c.alt == lm.AFRC_HELIPAD_ELLIPSOIDAL_HEIGHT_M
    # In the paper's own coordinates cones 1 and 5 are symmetric about the centre.
    assert table.east_paper[i1] == -table.east_paper[i5]
    assert table.north_paper[i1] == -table.north_paper[i5]


def test_afrc_landmarks(table):
    marks = lm.afrc_landmarks(table)
    assert marks.names == table.abbreviations
    assert marks.lla.shape == (20, 3)
    np.testing.assert_array_equal(marks.lla[:, 0], table.lat)
    np.testing.assert_array_equal(marks.lla[:, 1], table.lon)
    np.testing.assert_array_equal(marks.lla[:, 2], lm.afrc_helipad_centre(table).alt)


def test_enu_reproduces_paper_east_north(table, record_property):
    """Table lat/lon -> ENU about the centre reproduces the paper's East/North columns.

    The paper's values are rounded design geometry (and its lat/lon have 6 decimals,
    ~0.1 m), so they agree to decimetres, not millimetres.
    """
    enu, dist = _enu_residuals(table)
    mean, worst = float(dist.mean()), float(dist.max())
    worst_name = table.abbreviations[int(dist.argmax())]
    print(f"AFRC ENU vs paper E/N: mean {mean:.3f} m, max {worst:.3f} m ({worst_name})")
    record_property("afrc_enu_residual_mean_m", round(mean, 4))
    record_property("afrc_enu_residual_max_m", round(worst, 4))
    assert mean < 0.2
    assert worst < 0.35
    # flat ground at the centre height: within a few mm of the tangent plane over 45 m
    assert np.all(np.abs(enu[:, 2]) < 0.005)


def test_utm_is_not_enu(table, record_property):
    """Informative: UTM grid offsets are not ENU (grid convergence ~0.5 deg, scale 0.9996+).

    UTM differences about the centre disagree with ENU by decimetres over the helipad,
    and fit the paper's East/North columns worse than ENU does.
    """
    centre = lm.afrc_helipad_centre(table)
    utm = pyproj.Transformer.from_crs("EPSG:4326", utm_crs_for(centre.lat, centre.lon),
                                      always_xy=True)
    x, y = utm.transform(table.lon, table.lat)
    x0, y0 = utm.transform(centre.lon, centre.lat)
    dx, dy = np.asarray(x) - x0, np.asarray(y) - y0
    enu, dist_enu = _enu_residuals(table)
    dist_utm = np.hypot(dx - table.east_paper, dy - table.north_paper)
    utm_vs_enu = np.hypot(dx - enu[:, 0], dy - enu[:, 1])
    print(f"AFRC UTM vs paper E/N: mean {dist_utm.mean():.3f} m, max {dist_utm.max():.3f} m; "
          f"UTM vs ENU max {utm_vs_enu.max():.3f} m")
    record_property("afrc_utm_residual_max_m", round(float(dist_utm.max()), 4))
    assert utm_vs_enu.max() > 0.2
    assert dist_utm.max() > dist_enu.max()
    assert dist_utm.mean() > dist_enu.mean()


def test_landmarks_enu_matches_frame_per_point(table):
    marks = lm.afrc_landmarks(table)
    frame = LocalFrame(34.95, -117.88, 600.0)
    enu = lm.landmarks_enu(marks, frame)
    assert enu.shape == (20, 3)
    for i in (0, 7, 19):
        np.testing.assert_allclose(enu[i], frame.to_enu(*marks.lla[i]), atol=1e-9)
    empty = lm.landmarks_enu(Landmarks(names=(), lla=np.zeros((0, 3))), frame)
    assert empty.shape == (0, 3)


# --------------------------------------------------------------------------- landmarks.csv


def test_write_read_round_trip(tmp_path, table):
    marks = Landmarks(names=("TLOF_1", "cone, with comma", "tower \"A\""),
                      lla=np.array([[34.959163, -117.881696, 668.0],
                                    [-33.8688123456789, 151.2093, -12.25],
                                    [0.1 + 0.2, 1e-9, 1234.5678901234]]))
    path = tmp_path / "landmarks.csv"
    lm.write_landmarks_csv(path, marks)
    first = path.read_text(encoding="utf-8").splitlines()[0]
    assert first == "name,lat,lon,alt"
    back = lm.read_landmarks_csv(path)
    assert back.names == marks.names
    np.testing.assert_array_equal(back.lla, marks.lla)  # exact: full precision on disk
    assert [p.name for p in tmp_path.iterdir()] == ["landmarks.csv"]  # no temp files left
    assert path.stat().st_mode & 0o777 == 0o644  # an ordinary file, not mkstemp's 0600

    afrc = lm.afrc_landmarks(table)
    lm.write_landmarks_csv(path, afrc)
    again = lm.read_landmarks_csv(path)
    assert again.names == afrc.names
    np.testing.assert_array_equal(again.lla, afrc.lla)


@pytest.mark.parametrize("bad", [
    Landmarks(names=("a",), lla=np.zeros((1, 2))),
    Landmarks(names=("a", "b"), lla=np.zeros((1, 3))),
    Landmarks(names=("a", "a"), lla=np.zeros((2, 3))),
    Landmarks(names=("",), lla=np.zeros((1, 3))),
    Landmarks(names=("x\ny",), lla=np.zeros((1, 3))),
    Landmarks(names=("a",), lla=np.array([[91.0, 0.0, 0.0]])),
    Landmarks(names=("a",), lla=np.array([[0.0, 0.0, np.nan]])),
])
def test_write_rejects_bad_landmarks_and_keeps_old_file(tmp_path, bad):
    path = tmp_path / "landmarks.csv"
    path.write_text("name,lat,lon,alt\nold,1.0,2.0,3.0\n", encoding="utf-8")
    with pytest.raises(ValueError):
        lm.write_landmarks_csv(path, bad)
    assert path.read_text(encoding="utf-8") == "name,lat,lon,alt\nold,1.0,2.0,3.0\n"
    assert [p.name for p in tmp_path.iterdir()] == ["landmarks.csv"]


def test_read_ignores_blank_lines_and_column_order(tmp_path):
    path = tmp_path / "landmarks.csv"
    path.write_text("lat,lon,alt,name\n\n1.5,2.5,3.5,a\n\n-4.0,5.0,6.0,b\n", encoding="utf-8")
    marks = lm.read_landmarks_csv(path)
    assert marks.names == ("a", "b")
    np.testing.assert_array_equal(marks.lla, [[1.5, 2.5, 3.5], [-4.0, 5.0, 6.0]])


def test_read_header_only_and_loose_header_names(tmp_path):
    """A header without rows is zero landmarks; header names match like every flight CSV."""
    path = tmp_path / "landmarks.csv"
    path.write_text("name,lat,lon,alt\n", encoding="utf-8")
    empty = lm.read_landmarks_csv(path)
    assert empty.names == () and empty.lla.shape == (0, 3)
    path.write_text("# Name, LAT [deg], lon [deg], alt [m]\r\n x , 1.0 , 2.0 , 3.0 \r\n",
                    encoding="utf-8")
    marks = lm.read_landmarks_csv(path)
    assert marks.names == ("x",)
    np.testing.assert_array_equal(marks.lla, [[1.0, 2.0, 3.0]])


def test_names_needing_quotes_round_trip_through_a_flight_too(tmp_path):
    """Commas, quotes and a leading '#' (else a comment line) are quoted on disk."""
    marks = Landmarks(names=("#1", "a, b", 'say "hi"', "plain"),
                      lla=np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0],
                                    [-1.0, -2.0, -3.0]]))
    path = tmp_path / "landmarks.csv"
    lm.write_landmarks_csv(path, marks)
    rows = path.read_text(encoding="utf-8").splitlines()
    assert rows[1:] == ['"#1",1.0,2.0,3.0', '"a, b",4.0,5.0,6.0', '"say ""hi""",7.0,8.0,9.0',
                        "plain,-1.0,-2.0,-3.0"]
    back = lm.read_landmarks_csv(path)
    assert back.names == marks.names
    np.testing.assert_array_equal(back.lla, marks.lla)
    # write_flight writes landmarks.csv with the same writer
    imu = ImuData(np.arange(3, dtype=np.int64) * 5_000_000, np.zeros((3, 3)), np.zeros((3, 3)),
                  200.0)
    out = write_flight(Flight("q", imu, landmarks=marks), tmp_path / "flt")
    assert (out / "landmarks.csv").read_text(encoding="utf-8") == path.read_text(encoding="utf-8")
    assert read_flight(out).landmarks.names == marks.names


def test_write_error_names_landmark_and_field(tmp_path):
    bad = Landmarks(names=("a", "b"), lla=np.array([[1.0, 2.0, 3.0], [1.0, 200.0, 3.0]]))
    with pytest.raises(ValueError, match=r"landmark at index 1, field 'lon': .*\[-180, 180\]"):
        lm.write_landmarks_csv(tmp_path / "landmarks.csv", bad)
    assert list(tmp_path.iterdir()) == []


def _expect_format_error(path: Path, line: int | None, field: str | None, match: str):
    with pytest.raises(FormatError, match=match) as info:
        lm.read_landmarks_csv(path)
    err = info.value
    assert err.path == path and err.line == line and err.field == field
    text = str(err)
    assert str(path) in text
    if line is not None:
        assert f"{path}:{line}" in text
    if field is not None:
        assert f"'{field}'" in text


@pytest.mark.parametrize("content, line, field, match", [
    ("name,lat,lon\na,1,2\n", 1, "alt", "missing column"),
    ("name,lat,lon,alt\na,1,2,3\nb,north,2,3\n", 3, "lat", "expected a number"),
    ("name,lat,lon,alt\na,91.5,2,3\n", 2, "lat", r"\[-90, 90\]"),
    ("name,lat,lon,alt\na,-90.0001,2,3\n", 2, "lat", r"\[-90, 90\]"),
    ("name,lat,lon,alt\na,1,181,3\n", 2, "lon", r"\[-180, 180\]"),
    ("name,lat,lon,alt\na,1,2,nan\n", 2, "alt", "finite"),
    ("name,lat,lon,alt\na,1,2,\n", 2, "alt", "expected a number"),
    ("name,lat,lon,alt\na,1,2,3\n,1,2,3\n", 3, "name", "empty"),
    ("name,lat,lon,alt\na,1,2,3\n\na,4,5,6\n", 4, "name", "duplicate"),
    ("name,lat,lon,alt\na,1,2\n", 2, "alt", "expected 4 columns"),
    ("name,lat,lon,alt,height\na,1,2,3,4\n", 1, "height", "unexpected column"),
    ("name,lat,lon,alt,lat\na,1,2,3,4\n", 1, "lat", "appears twice"),
    ("name,lat,lon,alt\na,1_0,2,3\n", 2, "lat", "expected a number"),
    ("name,lat,lon,alt\n\"a,1,2,3\n", 2, None, "malformed quoted field"),
    ("name,lat,lon,alt\n\"a\"b,1,2,3\n", 2, None, "malformed quoted field"),
    ("", None, None, "empty file"),
])
def test_read_bad_input(tmp_path, content, line, field, match):
    path = tmp_path / "landmarks.csv"
    path.write_text(content, encoding="utf-8")
    _expect_format_error(path, line, field, match)


def test_read_missing_file(tmp_path):
    _expect_format_error(tmp_path / "nope.csv", None, None, "not found")
