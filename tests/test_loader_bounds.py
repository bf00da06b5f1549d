"""The loaders accept only values that make physical sense (issue 12, loader part).

Each test builds a small valid flight by hand in tmp_path, breaks one thing and
checks the FormatError: file, line, field and the bound in the message.
"""

from __future__ import annotations

import os
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

from vgnav.errors import FormatError, VgnavError
from vgnav.io import csvio
from vgnav.io.csvio import MAX_LINE_BYTES, Column, Kind, read_table
from vgnav.io.flight_reader import (IMU_ACCEL_MAX, IMU_GYRO_MAX, IMU_IMPOSSIBLE_MAX_FRACTION,
                                    IMU_RATE_MISMATCH_FACTOR, impossible_imu_rows, read_flight,
                                    read_imu_csv)
from vgnav.io.sensor_yaml import (ACCEL_NOISE_DENSITY_MAX, ACCEL_RANDOM_WALK_MAX,
                                  CAMERA_RATE_MAX_HZ, GYRO_NOISE_DENSITY_MAX,
                                  GYRO_RANDOM_WALK_MAX, IMU_RATE_MAX_HZ, TBS_TRANSLATION_MAX_M,
                                  YAML_MAX_BYTES, load_yaml, read_camera_yaml, read_flight_yaml,
                                  read_imu_yaml)

T0 = 1_403_715_273_262_142_976
N = 20
DT = 10_000_000  # 100 Hz

IMU = "mav0/imu0/data.csv"
IMU_YAML = "mav0/imu0/sensor.yaml"
CAM = "mav0/cam0/data.csv"
CAM_YAML = "mav0/cam0/sensor.yaml"

IMU_HEAD = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
            "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")

IMU_YAML_TEXT = """%YAML:1.0
sensor_type: imu
comment: VI-Sensor IMU (ADIS16448)
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0,
         0.0, 1.0, 0.0, 0.0,
         0.0, 0.0, 1.0, 0.0,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 100
gyroscope_noise_density: 1.6968e-04
gyroscope_random_walk: 1.9393e-05
accelerometer_noise_density: 2.0000e-3
accelerometer_random_walk: 3.0000e-3
"""
# line numbers in IMU_YAML_TEXT
L_TBS, L_ROWS, L_DATA, L_RATE, L_GND = 4, 6, 7, 11, 12

CAM_YAML_TEXT = """%YAML:1.0
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375]
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"""
L_CAM_RATE, L_RES, L_INTR = 11, 12, 14

FLIGHT_YAML_TEXT = """name: bounds
origin: {lat: 34.9591, lon: -117.8817, alt: 693.2}
map: {path: maps/afrc.tif, format: geotiff}
"""


def imu_rows(n: int = N, dt: int = DT) -> list[str]:
    rng = np.random.default_rng(3)
    rows = []
    for i in range(n):
        g = rng.normal(scale=0.1, size=3)
        a = rng.normal(scale=0.1, size=3) + [9.81, 0.0, 0.0]
        rows.append(",".join([str(T0 + i * dt)] + [repr(float(x)) for x in (*g, *a)]))
    return rows


def write_imu_csv(path: Path, rows: list[str]) -> None:
    path.write_text("\n".join([IMU_HEAD] + rows) + "\n")


@pytest.fixture
def flight(tmp_path: Path) -> Path:
    """A valid flight: 100 Hz IMU (20 samples), a camera with 10 frames, flight.yaml."""
    root = tmp_path / "flt"
    (root / "mav0/imu0").mkdir(parents=True)
    (root / "mav0/cam0/data").mkdir(parents=True)
    write_imu_csv(root / IMU, imu_rows())
    (root / IMU_YAML).write_text(IMU_YAML_TEXT)
    stamps = [T0 + i * 2 * DT for i in range(N // 2)]
    (root / CAM).write_text("#timestamp [ns],filename\n"
                            + "".join(f"{s},{s}.png\n" for s in stamps))
    for s in stamps:
        (root / f"mav0/cam0/data/{s}.png").write_bytes(b"\x89PNG")
    (root / CAM_YAML).write_text(CAM_YAML_TEXT)
    (root / "flight.yaml").write_text(FLIGHT_YAML_TEXT)
    f = read_flight(root)  # the baseline is valid
    assert f.imu.rate_hz == 100.0 and f.cam0 is not None and f.origin is not None
    return root


def set_line(path: Path, line: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[line - 1] = text
    path.write_text("\n".join(lines) + "\n")


def insert_line(path: Path, after: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines.insert(after, text)
    path.write_text("\n".join(lines) + "\n")


def expect(root: Path, rel: str, line: int | None, field: str | None, *words: str
           ) -> FormatError:
    with pytest.raises(FormatError) as info:
        read_flight(root)
    e = info.value
    msg = str(e)
    assert e.path == root / rel, msg
    assert e.line == line, msg
    assert e.field == field, msg
    head = str(root / rel) + (f":{line}" if line is not None else "")
    assert msg.startswith(head + (f": field '{field}': " if field else ": ")), msg
    for w in words:
        assert w in msg, (w, msg)
    assert "\n" not in msg
    return e


# ------------------------------------------------------------ duplicate keys


def test_duplicate_top_level_key_imu_yaml(flight):
    insert_line(flight / IMU_YAML, L_GND, "rate_hz: 200")  # a second rate_hz on line 13
    expect(flight, IMU_YAML, L_GND + 1, "rate_hz", "duplicate key 'rate_hz'",
           f"first on line {L_RATE}")


def test_duplicate_nested_key_names_its_parent(flight):
    insert_line(flight / CAM_YAML, 6, "  rows: 3")  # T_BS: rows twice (lines 6 and 7)
    expect(flight, CAM_YAML, 7, "T_BS", "duplicate key 'rows' in 'T_BS'", "first on line 6")


def test_duplicate_key_flight_yaml(flight):
    insert_line(flight / "flight.yaml", 3, "name: other")
    expect(flight, "flight.yaml", 4, "name", "duplicate key 'name'", "first on line 1")


def test_duplicate_key_in_flow_mapping(tmp_path):
    p = tmp_path / "flight.yaml"
    p.write_text("name: x\norigin: {lat: 1.0, lon: 2.0, lat: 3.0, alt: 0.0}\n")
    with pytest.raises(FormatError) as info:
        read_flight_yaml(p)
    e = info.value
    assert (e.path, e.line, e.field) == (p, 2, "origin")
    assert "duplicate key 'lat' in 'origin'" in str(e)


def test_same_key_in_different_mappings_is_fine(tmp_path):
    p = tmp_path / "flight.yaml"
    p.write_text("name: x\na: {path: 1}\nb: {path: 2}\n")
    assert read_flight_yaml(p)[2] == {"a": {"path": 1}, "b": {"path": 2}}


def test_cli_prints_one_line_and_exits_2(flight, capsys):
    from vgnav.cli.main import main

    insert_line(flight / IMU_YAML, L_GND, "rate_hz: 200")
    assert main(["info", str(flight)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"{flight / IMU_YAML}:{L_GND + 1}: field 'rate_hz': duplicate key" in err


# ------------------------------------------------------------ IMU sensor.yaml bounds


@pytest.mark.parametrize("key,line,value,words", [
    ("gyroscope_noise_density", L_GND, "1.5", f"{GYRO_NOISE_DENSITY_MAX:g} rad/s/sqrt(Hz)"),
    ("gyroscope_random_walk", L_GND + 1, "2.0", f"{GYRO_RANDOM_WALK_MAX:g} rad/s^2/sqrt(Hz)"),
    ("accelerometer_noise_density", L_GND + 2, "20.0",
     f"{ACCEL_NOISE_DENSITY_MAX:g} m/s^2/sqrt(Hz)"),
    ("accelerometer_random_walk", L_GND + 3, "1.0e+3", f"{ACCEL_RANDOM_WALK_MAX:g} m/s^3/sqrt(Hz)"),
    ("gyroscope_noise_density", L_GND, ".nan", "finite"),
    ("accelerometer_random_walk", L_GND + 3, ".inf", "finite"),
    ("accelerometer_noise_density", L_GND + 2, "-2.0e-3", "must be >= 0"),
    ("rate_hz", L_RATE, "0", "must be > 0"),
    ("rate_hz", L_RATE, "-100", "must be > 0"),
    ("rate_hz", L_RATE, "200000", f"{IMU_RATE_MAX_HZ:g} Hz"),
    ("rate_hz", L_RATE, ".inf", "finite"),
])
def test_imu_yaml_bounds(flight, key, line, value, words):
    set_line(flight / IMU_YAML, line, f"{key}: {value}")
    e = expect(flight, IMU_YAML, line, key, words)
    if words[0].isdigit():
        assert "physical bound" in str(e)


def test_imu_yaml_bounds_are_inclusive(tmp_path):
    p = tmp_path / "sensor.yaml"
    text = (IMU_YAML_TEXT.replace("rate_hz: 100", f"rate_hz: {IMU_RATE_MAX_HZ!r}")
            .replace("1.6968e-04", repr(GYRO_NOISE_DENSITY_MAX))
            .replace("2.0000e-3", repr(ACCEL_NOISE_DENSITY_MAX)))
    p.write_text(text)
    rate, noise, _ = read_imu_yaml(p)
    assert rate == IMU_RATE_MAX_HZ and noise.gyro_noise_density == GYRO_NOISE_DENSITY_MAX


def _tbs(rows: list[list[float]]) -> str:
    flat = ", ".join(repr(float(x)) for r in rows for x in r)
    return f"  data: [{flat}]"


def _replace_tbs_data(path: Path, m: list[list[float]]) -> None:
    lines = path.read_text().splitlines()
    lines[L_DATA - 1:L_DATA + 3] = [_tbs(m)]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("m,words", [
    ([[1, 0, 0, 150.0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
     f"|t| = 150 m is above the physical bound {TBS_TRANSLATION_MAX_M:g} m"),
    ([[1, 0, 0, 60.0], [0, 1, 0, 60.0], [0, 0, 1, 60.0], [0, 0, 0, 1]], "|t| = 103.923 m"),
    ([[1, 0, 0, float("nan")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "finite"),
    ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, float("inf"), 0], [0, 0, 0, 1]], "finite"),
    ([[1.0, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "not orthonormal"),
])
def test_tbs_bounds(flight, m, words):
    _replace_tbs_data(flight / IMU_YAML, m)
    expect(flight, IMU_YAML, L_TBS, "T_BS", words)


# ------------------------------------------------------------ camera sensor.yaml bounds


@pytest.mark.parametrize("key,line,value,words", [
    ("intrinsics", L_INTR, "[458.6, 457.3, -1.0, 248.4]", "principal point"),
    ("intrinsics", L_INTR, "[458.6, 457.3, 367.2, 900.0]", "inside the 752x480 image"),
    ("intrinsics", L_INTR, "[-458.6, 457.3, 367.2, 248.4]", "must be > 0"),
    ("intrinsics", L_INTR, "[4.0e+7, 457.3, 367.2, 248.4]", "physical bound 1e+06 px"),
    ("intrinsics", L_INTR, "[.nan, 457.3, 367.2, 248.4]", "finite"),
    ("resolution", L_RES, "[0, 480]", "two positive integers"),
    ("resolution", L_RES, "[752, -480]", "two positive integers"),
    ("resolution", L_RES, "[752.0, 480]", "two positive integers"),
    ("resolution", L_RES, "[1000000, 480]", "100000 px"),
    ("rate_hz", L_CAM_RATE, "0", "must be > 0"),
    ("rate_hz", L_CAM_RATE, "1.0e+6", f"{CAMERA_RATE_MAX_HZ:g} Hz"),
])
def test_camera_yaml_bounds(flight, key, line, value, words):
    set_line(flight / CAM_YAML, line, f"{key}: {value}")
    expect(flight, CAM_YAML, line, key, words)


def test_camera_tbs_translation_bound(tmp_path):
    p = tmp_path / "sensor.yaml"
    p.write_text(CAM_YAML_TEXT.replace("-0.0216401454975", "-216.401454975"))
    with pytest.raises(FormatError, match=r"\|t\| = 216.4\d* m is above") as info:
        read_camera_yaml(p)
    assert info.value.field == "T_BS" and info.value.line == 4


# ------------------------------------------------------------ IMU data.csv: impossible samples


def test_impossible_imu_rows():
    gyro = np.array([[0.1, 0.2, 0.3], [1e300, 0.0, 0.0], [600.0, 600.0, 600.0],
                     [0.0, 0.0, 0.0], [np.nan, 0, 0], [0.0, 0.0, 999.0], [0, 0, 0]])
    accel = np.array([[0.0, 0.0, 9.81], [0, 0, 9.81], [0, 0, 9.81],
                      [0.0, -np.inf, 0.0], [0, 0, 0], [0.0, 9999.0, 0.0], [6e3, 6e3, 6e3]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning on 1e300
        bad = impossible_imu_rows(gyro, accel)
    assert bad.dtype == bool and bad.tolist() == [False, True, True, True, True, False, True]
    assert impossible_imu_rows(np.empty((0, 3)), np.empty((0, 3))).shape == (0,)


def _break_rows(flight: Path, rows: list[int], gyro: str | None = None, accel: str | None = None
                ) -> list[str]:
    """Set the first gyro and/or accel value of the given 0-based data rows."""
    data = imu_rows()
    for r in rows:
        f = data[r].split(",")
        if gyro is not None:
            f[1] = gyro
        if accel is not None:
            f[4] = accel
        data[r] = ",".join(f)
    write_imu_csv(flight / IMU, data)
    return data


@pytest.mark.parametrize("gyro,accel", [("1e300", None), ("nan", None), ("-inf", None),
                                        ("1e400", None), (None, "2.5e4"), (None, "NaN")])
def test_few_impossible_samples_are_returned_and_flagged(flight, gyro, accel):
    """Up to 10 % impossible samples: the flight loads, the rows come back as written."""
    bad_rows = [3, 11]  # 2 of 20 = 10 %: not more than the limit
    assert len(bad_rows) <= IMU_IMPOSSIBLE_MAX_FRACTION * N
    _break_rows(flight, bad_rows, gyro, accel)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f = read_flight(flight)
        flags = impossible_imu_rows(f.imu.gyro, f.imu.accel)
    assert f.imu.stamps_ns.size == N
    assert np.flatnonzero(flags).tolist() == bad_rows
    got = f.imu.gyro[3, 0] if gyro is not None else f.imu.accel[3, 0]
    want = float(gyro if gyro is not None else accel)
    assert (np.isnan(got) and np.isnan(want)) or got == want


@pytest.mark.parametrize("gyro,accel,field,words", [
    ("nan", None, "w_RS_S_x [rad s^-1]", "value nan is not finite"),
    ("1e400", None, "w_RS_S_x [rad s^-1]", "value inf is not finite"),
    ("1e300", None, "w_RS_S_x [rad s^-1]", f"|gyro| = 1e+300 rad/s is above {IMU_GYRO_MAX:g}"),
    (None, "-3e4", "a_RS_S_x [m s^-2]", f"above {IMU_ACCEL_MAX:g} m/s^2"),
])
def test_mostly_impossible_file_is_an_error(flight, gyro, accel, field, words):
    bad_rows = [4, 5, 17]  # 3 of 20 = 15 %
    _break_rows(flight, bad_rows, gyro, accel)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        e = expect(flight, IMU, bad_rows[0] + 2, field, words)
    assert "3 of 20 samples (15 %) are impossible" in str(e)
    assert "more than the 10 % a file may hold" in str(e)


def test_read_imu_csv_alone_applies_the_policy(tmp_path):
    p = tmp_path / "data.csv"
    data = imu_rows()
    data[0] = data[0].replace(data[0].split(",")[6], "1e300", 1)
    write_imu_csv(p, data)
    stamps, gyro, accel = read_imu_csv(p)
    assert accel[0, 2] == 1e300 and impossible_imu_rows(gyro, accel).sum() == 1


def test_other_csvs_still_refuse_non_finite(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("#timestamp [ns],x [m]\n1,0.5\n2,nan\n")
    with pytest.raises(FormatError, match="not finite") as info:
        read_table(p, (Column("timestamp [ns]", Kind.STAMP), Column("x [m]")))
    assert info.value.line == 3


# ------------------------------------------------------------ IMU stamps vs rate_hz


def test_microsecond_stamps_contradict_rate(flight):
    """µs stamps (10 ms written as 10000) give a rate 1000x too high."""
    rows = imu_rows(dt=DT // 1000)
    rows = [",".join([str(int(r.split(",")[0]) // 1000)] + r.split(",")[1:]) for r in rows]
    write_imu_csv(flight / IMU, rows)
    e = expect(flight, IMU, None, "timestamp [ns]", "rate_hz 100 Hz", "median rate 1e+08 Hz",
               "factor 1e+06")
    assert "nanoseconds" in str(e)


def test_factor_1000_is_refused(flight):
    write_imu_csv(flight / IMU, imu_rows(dt=DT // 1000))  # 100 kHz stamps, rate_hz 100
    expect(flight, IMU, None, "timestamp [ns]", "median rate 100000 Hz", "rate_hz 100 Hz",
           "factor 1e+03")


@pytest.mark.parametrize("rate,ok", [(1900, True), (2000, False), (5.5, True), (5, False)])
def test_rate_mismatch_threshold(flight, rate, ok):
    """Measured 100 Hz: a factor < 20 either way loads, >= 20 is refused."""
    assert IMU_RATE_MISMATCH_FACTOR == 20.0
    set_line(flight / IMU_YAML, L_RATE, f"rate_hz: {rate}")
    if ok:
        assert read_flight(flight).imu.rate_hz == rate
    else:
        expect(flight, IMU, None, "timestamp [ns]", f"rate_hz {rate:g} Hz", "factor 20")


def test_single_imu_sample_has_no_rate_to_check(flight):
    write_imu_csv(flight / IMU, imu_rows(n=1))
    assert read_flight(flight).imu.stamps_ns.size == 1


# ------------------------------------------------------------ unreadable files


def test_imu_sensor_yaml_is_a_directory(flight):
    (flight / IMU_YAML).unlink()
    (flight / IMU_YAML).mkdir()
    expect(flight, IMU_YAML, None, None, "is a directory")


def test_camera_csv_is_a_directory(flight):
    (flight / CAM).unlink()
    (flight / CAM).mkdir()
    expect(flight, CAM, None, None, "is a directory")


def test_camera_yaml_symlink_loop(flight):
    (flight / CAM_YAML).unlink()
    os.symlink("sensor.yaml", flight / CAM_YAML)  # points at itself
    expect(flight, CAM_YAML, None, None, "symbolic link loop")


def test_camera_image_folder_is_a_file(flight):
    for p in (flight / "mav0/cam0/data").iterdir():
        p.unlink()
    (flight / "mav0/cam0/data").rmdir()
    (flight / "mav0/cam0/data").write_text("not a folder")
    with pytest.raises(FormatError, match="cannot list the image folder") as info:
        read_flight(flight)
    assert info.value.path == flight / "mav0/cam0/data"
    assert read_flight(flight, check_images=False).cam0 is not None


def test_missing_camera_file_is_still_missing(flight):
    (flight / CAM_YAML).unlink()
    with pytest.raises(VgnavError, match="missing file") as info:
        read_flight(flight)
    assert str(flight / CAM_YAML) in str(info.value)


def test_optional_plugin_csv_unreadable_is_an_error(flight):
    """A baro0/data.csv that is a directory is reported, not an absent barometer."""
    (flight / "mav0/baro0/data.csv").mkdir(parents=True)
    with pytest.raises(FormatError, match="is a directory") as info:
        read_flight(flight)
    assert info.value.path == flight / "mav0/baro0/data.csv"


@pytest.mark.parametrize("make,words", [
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: os.symlink(p.name, p), "symbolic link loop"),
    (lambda p: os.mkfifo(p), "not a regular file"),
    (lambda p: None, "file not found"),
])
@pytest.mark.parametrize("reader", ["csv", "yaml"])
def test_readers_name_unreadable_paths(tmp_path, make, words, reader):
    p = tmp_path / ("data.csv" if reader == "csv" else "sensor.yaml")
    make(p)
    with pytest.raises(FormatError) as info:
        if reader == "csv":
            read_table(p, (Column("timestamp [ns]", Kind.STAMP),))
        else:
            load_yaml(p)
    assert info.value.path == p and str(p) in str(info.value) and words in str(info.value)


@pytest.mark.parametrize("call", [
    lambda p: read_table(p, (Column("timestamp [ns]", Kind.STAMP),)),
    load_yaml,
], ids=["csv", "yaml"])
def test_permission_denied_names_the_path(tmp_path, monkeypatch, call):
    p = tmp_path / "f"
    p.write_text("#timestamp\n1\n")

    def denied(*_a, **_k):
        raise PermissionError(13, "Permission denied", str(p))

    monkeypatch.setattr(csvio, "open", denied, raising=False)  # both readers open via csvio
    with pytest.raises(FormatError, match="permission denied") as info:
        call(p)
    assert info.value.path == p


def test_permission_denied_real_file(tmp_path):
    p = tmp_path / "data.csv"
    p.write_text("#timestamp\n1\n")
    p.chmod(0)
    try:
        if os.access(p, os.R_OK):
            pytest.skip("running as a user that can read a mode-000 file (root)")
        with pytest.raises(FormatError, match="permission denied") as info:
            read_table(p, (Column("timestamp", Kind.STAMP),))
        assert info.value.path == p
    finally:
        p.chmod(0o644)


# ------------------------------------------------------------ memory bounded by real content


def test_sparse_csv_fails_at_first_nul_line_without_reading_it_all(tmp_path):
    p = tmp_path / "data.csv"
    with open(p, "wb") as fh:
        fh.write((IMU_HEAD + "\n" + imu_rows(2)[0] + "\n").encode())
        fh.truncate(50_000_000)  # 50 MB, nearly all NUL bytes (sparse on most filesystems)
    tracemalloc.start()
    try:
        with pytest.raises(FormatError) as info:
            read_imu_csv(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    e = info.value
    assert e.path == p and e.line == 3 and "NUL byte" in str(e)
    assert f"{p}:3:" in str(e)
    assert peak < 5 * MAX_LINE_BYTES + 1_000_000  # a few lines, not 50 MB


def test_sparse_imu_file_in_a_flight(flight):
    with open(flight / IMU, "r+b") as fh:
        fh.seek(0, os.SEEK_END)
        fh.truncate(fh.tell() + 20_000_000)
    expect(flight, IMU, N + 2, None, "NUL byte")


def test_over_long_line_is_refused(tmp_path):
    p = tmp_path / "data.csv"
    p.write_text("#timestamp [ns],x [m]\n1,0.5\n2," + "1" * (MAX_LINE_BYTES + 10) + "\n3,1\n")
    with pytest.raises(FormatError, match=f"longer than {MAX_LINE_BYTES} bytes") as info:
        read_table(p, (Column("timestamp [ns]", Kind.STAMP), Column("x [m]")))
    assert info.value.line == 3


def test_line_of_exactly_the_limit_is_read(tmp_path):
    p = tmp_path / "data.csv"
    value = "0." + "1" * (MAX_LINE_BYTES - 5)  # "2," + value = MAX_LINE_BYTES - 1, + "\n"
    p.write_text(f"#timestamp [ns],x [m]\n2,{value}\n")
    assert read_table(p, (Column("timestamp [ns]", Kind.STAMP), Column("x [m]"))).values.shape \
        == (1, 1)


def test_crlf_bom_and_lone_cr_line_numbers(tmp_path):
    p = tmp_path / "data.csv"
    p.write_bytes(b"\xef\xbb\xbf#timestamp [ns],x [m]\r\n1,0.5\r\n\r\n2,x\r\n")
    with pytest.raises(FormatError, match="'x' is not a number") as info:
        read_table(p, (Column("timestamp [ns]", Kind.STAMP), Column("x [m]")))
    assert info.value.line == 4


def test_non_utf8_line_is_named(tmp_path):
    p = tmp_path / "data.csv"
    p.write_bytes(b"#timestamp [ns],x [m]\n1,0.5\n2,\xff\n")
    with pytest.raises(FormatError, match="not UTF-8") as info:
        read_table(p, (Column("timestamp [ns]", Kind.STAMP), Column("x [m]")))
    assert info.value.line == 3


def test_sparse_yaml_is_refused_by_size(tmp_path):
    p = tmp_path / "sensor.yaml"
    with open(p, "wb") as fh:
        fh.write(IMU_YAML_TEXT.encode())
        fh.truncate(50_000_000)
    with pytest.raises(FormatError, match=f"larger than {YAML_MAX_BYTES // 1024} KiB") as info:
        read_imu_yaml(p)
    assert info.value.path == p


def test_yaml_with_nul_byte_names_the_line(tmp_path):
    p = tmp_path / "sensor.yaml"
    p.write_bytes(IMU_YAML_TEXT.encode() + b"\0\0\0")
    with pytest.raises(FormatError, match="NUL byte") as info:
        read_imu_yaml(p)
    assert info.value.line == IMU_YAML_TEXT.count("\n") + 1
