"""Every malformed-input rule of the flight reader raises a clear, located error.

Each test breaks one thing in an otherwise valid flight and checks that the
error names the file, the line (where there is one) and the field.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vgnav.errors import FormatError, VgnavError
from vgnav.sensors.baro import BaroData
from vgnav.flight import (CameraData, CameraInfo, FixData, Flight, GeodeticOrigin,
                          GroundTruth, ImuData, Landmarks)
from vgnav.io.flight_reader import read_flight
from vgnav.io.flight_writer import write_flight

T0 = 1_600_000_000_000_000_000
N = 20

IMU = "mav0/imu0/data.csv"
IMU_YAML = "mav0/imu0/sensor.yaml"
CAM = "mav0/cam0/data.csv"
CAM_YAML = "mav0/cam0/sensor.yaml"
BARO = "mav0/baro0/data.csv"
BARO_YAML = "mav0/baro0/sensor.yaml"
FIX = "mav0/fix0/data.csv"
GT = "mav0/state_groundtruth_estimate0/data.csv"


@pytest.fixture
def flight_dir(tmp_path: Path) -> Path:
    """A valid flight with every sensor (10 ms IMU, cam every 2nd, baro every 4th...)."""
    rng = np.random.default_rng(0)
    s = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    imu = ImuData(s, rng.normal(size=(N, 3)), rng.normal(size=(N, 3)), 100.0)
    cs = s[::2].copy()
    cam = CameraData(cs, tuple(f"{i}.png" for i in range(cs.size)), Path("x"),
                     CameraInfo((64, 48), (50.0, 50.0, 32.0, 24.0)))
    baro = BaroData(s[::4].copy(), rng.normal(size=N // 4), sigma=0.5, rate_hz=25.0)
    fs = s[::5].copy()
    fix = FixData(fs, fs + 1000, rng.normal(size=(fs.size, 3)), np.ones((fs.size, 3)))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))
    gt = GroundTruth(s.copy(), rng.normal(size=(N, 3)), q, np.zeros((N, 3)), np.zeros((N, 3)),
                     np.zeros((N, 3)))
    lm = Landmarks(("a", "b", "c"), np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]))
    f = Flight("ok", imu, GeodeticOrigin(34.0, -117.0, 700.0), cam0=cam, sensors={"baro": baro}, fix=fix,
               groundtruth=gt, landmarks=lm)

    def images(d: Path) -> None:
        for n in cam.filenames:
            (d / n).write_bytes(b"png")

    out = write_flight(f, tmp_path / "flt", image_writer=images)
    read_flight(out)  # the baseline is valid
    return out


def set_cell(path: Path, line: int, col: int, value: str) -> None:
    lines = path.read_text().splitlines()
    fields = lines[line - 1].split(",")
    fields[col] = value
    lines[line - 1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def set_line(path: Path, line: int, text: str | None) -> None:
    lines = path.read_text().splitlines()
    if text is None:
        del lines[line - 1]
    else:
        lines[line - 1] = text
    path.write_text("\n".join(lines) + "\n")


def replace_text(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, (old, text)
    path.write_text(text.replace(old, new, 1))


def expect(root: Path, rel: str, line: int | None, field: str | None, words: str,
           check_images: bool = True) -> FormatError:
    with pytest.raises(FormatError) as info:
        read_flight(root, check_images=check_images)
    e = info.value
    msg = str(e)
    assert e.path == root / rel, msg
    assert str(root / rel) in msg
    assert e.line == line, msg
    if line is not None:
        assert f"{root / rel}:{line}" in msg
    assert e.field == field, msg
    if field is not None:
        assert f"'{field}'" in msg
    assert words in msg
    assert "\n" not in msg
    return e


# ------------------------------------------------------------------ CSV rules

def test_too_few_columns(flight_dir):
    set_line(flight_dir / IMU, 4, f"{T0 + 20_000_000},0.1,0.2,0.3,0.4,0.5")
    expect(flight_dir, IMU, 4, "a_RS_S_z [m s^-2]", "expected 7 columns")


def test_too_many_columns(flight_dir):
    set_line(flight_dir / BARO, 2, f"{T0},1.0,2.0")
    expect(flight_dir, BARO, 2, None, "got 3")


def test_non_numeric_value(flight_dir):
    set_cell(flight_dir / IMU, 6, 2, "abc")
    expect(flight_dir, IMU, 6, "w_RS_S_y [rad s^-1]", "'abc' is not a number")


@pytest.mark.parametrize("value", ["nan", "inf", "-Infinity"])
def test_non_finite_value(flight_dir, value):
    set_cell(flight_dir / GT, 9, 5, value)
    expect(flight_dir, GT, 9, "q_RS_x []", "not finite")


@pytest.mark.parametrize("value", ["1.6e18", str(T0 + 30_000_000) + ".5", "16e17"])
def test_non_integer_timestamp(flight_dir, value):
    set_cell(flight_dir / IMU, 5, 0, value)
    expect(flight_dir, IMU, 5, "timestamp [ns]", "not an integer number of nanoseconds")


def test_timestamp_out_of_int64(flight_dir):
    set_cell(flight_dir / BARO, 2, 0, "99999999999999999999")
    expect(flight_dir, BARO, 2, "timestamp [ns]", "int64")


@pytest.mark.parametrize("rel,field,line", [
    (IMU, "timestamp [ns]", 8), (CAM, "timestamp [ns]", 4), (BARO, "timestamp [ns]", 3),
    (GT, "timestamp", 11)])
def test_timestamps_must_strictly_increase(flight_dir, rel, field, line):
    path = flight_dir / rel
    prev = path.read_text().splitlines()[line - 2].split(",")[0]
    set_cell(path, line, 0, prev)  # a repeated stamp
    expect(flight_dir, rel, line, field, "strictly increasing")


def test_fix_capture_stamps_may_repeat_but_not_decrease(flight_dir):
    path = flight_dir / FIX
    rows = path.read_text().splitlines()
    prev = int(rows[1].split(",")[0])
    set_cell(path, 3, 0, str(prev))  # equal to line 2: allowed
    set_cell(path, 3, 1, str(prev + 5))
    assert read_flight(flight_dir).fix.stamps_ns[1] == prev
    set_cell(path, 3, 0, str(prev - 1))
    expect(flight_dir, FIX, 3, "timestamp [ns]", "non-decreasing")


def test_fix_arrival_before_capture(flight_dir):
    path = flight_dir / FIX
    cap = int(path.read_text().splitlines()[3].split(",")[0])
    set_cell(path, 4, 1, str(cap - 1))
    expect(flight_dir, FIX, 4, "arrival_timestamp [ns]", "before")


@pytest.mark.parametrize("value", ["0.0", "-2.0"])
def test_fix_sigma_must_be_positive(flight_dir, value):
    set_cell(flight_dir / FIX, 2, 6, value)
    expect(flight_dir, FIX, 2, "sigma_y [m]", "must be > 0")


def test_header_only_file(flight_dir):
    (flight_dir / BARO).write_text("#timestamp [ns],altitude [m]\n")
    expect(flight_dir, BARO, None, None, "no data rows")


def test_empty_file(flight_dir):
    (flight_dir / FIX).write_text("")
    expect(flight_dir, FIX, None, None, "empty file")


def test_missing_header(flight_dir):
    set_line(flight_dir / IMU, 1, None)
    expect(flight_dir, IMU, 1, None, "missing header")


def test_wrong_header_name(flight_dir):
    replace_text(flight_dir / FIX, "sigma_y [m]", "sigma_q [m]")
    expect(flight_dir, FIX, 1, "sigma_y [m]", "should be")


def test_header_names_compared_loosely(flight_dir):
    """Spaces, units and case in the header do not matter; CRLF and padded values are fine."""
    path = flight_dir / BARO
    rows = path.read_text().splitlines()
    rows[0] = "# Timestamp ,  ALTITUDE [feet?]"
    rows[1] = rows[1].replace(",", " ,  ")
    path.write_bytes(("\r\n".join(rows) + "\r\n").encode())
    assert read_flight(flight_dir).sensor("baro").altitude.shape == (N // 4,)


def test_gt_quaternion_not_unit(flight_dir):
    set_cell(flight_dir / GT, 3, 4, "0.5")
    expect(flight_dir, GT, 3, "q_RS_w []", "unit quaternion")


# ----------------------------------------------------------------- images

def test_missing_image_names_csv_line(flight_dir):
    (flight_dir / "mav0/cam0/data/3.png").unlink()
    expect(flight_dir, CAM, 5, "filename", "does not exist")
    assert read_flight(flight_dir, check_images=False).cam0.filenames[3] == "3.png"


def test_image_path_escaping_cam_dir(flight_dir):
    set_cell(flight_dir / CAM, 2, 1, "../../secret.png")
    expect(flight_dir, CAM, 2, "filename", "relative", check_images=False)


# ----------------------------------------------------------------- YAML rules

def _yaml_line(path: Path, key: str) -> int:
    lines = path.read_text().splitlines()
    return next(i for i, s in enumerate(lines, 1) if s.startswith(key + ":"))


def _key_block(lines: list[str], key: str) -> tuple[int, int]:
    """0-based [start, end) of a top-level key and its indented continuation lines."""
    start = next(i for i, s in enumerate(lines) if s.startswith(key + ":"))
    end = start + 1
    while end < len(lines) and lines[end].startswith(" "):
        end += 1
    return start, end


def _expect_missing_key(root: Path, rel: str, key: str) -> None:
    """Delete top-level ``key`` (and its block) from YAML file ``rel``; expect it named."""
    path = root / rel
    lines = path.read_text().splitlines()
    start, end = _key_block(lines, key)
    path.write_text("\n".join(lines[:start] + lines[end:]) + "\n")
    expect(root, rel, None, key, f"missing required key '{key}'")


@pytest.mark.parametrize("key", ["T_BS", "rate_hz", "gyroscope_noise_density",
                                 "gyroscope_random_walk", "accelerometer_noise_density",
                                 "accelerometer_random_walk"])
def test_imu_yaml_missing_key(flight_dir, key):
    _expect_missing_key(flight_dir, IMU_YAML, key)


@pytest.mark.parametrize("key", ["resolution", "intrinsics", "distortion_coefficients"])
def test_camera_yaml_missing_key(flight_dir, key):
    _expect_missing_key(flight_dir, CAM_YAML, key)


@pytest.mark.parametrize("rel,key,value,words", [
    (IMU_YAML, "rate_hz", "fast", "expected a number"),
    (IMU_YAML, "rate_hz", "[1, 2]", "expected a number"),
    (IMU_YAML, "rate_hz", "0", "must be > 0"),
    (CAM_YAML, "resolution", "[64]", "two positive integers"),
    (CAM_YAML, "resolution", "[64.5, 48]", "two positive integers"),
    (CAM_YAML, "intrinsics", "[50, 50, 32]", "list of 4 numbers"),
    (CAM_YAML, "intrinsics", "[0, 50, 32, 24]", "must be > 0"),
    (CAM_YAML, "camera_model", "omni", "pinhole"),
    (CAM_YAML, "distortion_model", "equidistant", "radtan"),
    (CAM_YAML, "distortion_coefficients", "[0, 0, 0, x]", "list of 4 numbers"),
    (BARO_YAML, "noise_std", "-0.5", "must be >= 0"),
    (BARO_YAML, "sensor_type", "imu", "barometer"),
])
def test_yaml_wrong_value(flight_dir, rel, key, value, words):
    path = flight_dir / rel
    line = _yaml_line(path, key)
    set_line(path, line, f"{key}: {value}")
    expect(flight_dir, rel, line, key, words)


@pytest.mark.parametrize("key", ["gyroscope_noise_density", "gyroscope_random_walk",
                                 "accelerometer_noise_density", "accelerometer_random_walk"])
def test_negative_noise(flight_dir, key):
    path = flight_dir / IMU_YAML
    line = _yaml_line(path, key)
    set_line(path, line, f"{key}: -1.0e-3")
    expect(flight_dir, IMU_YAML, line, key, "must be >= 0")


def _set_tbs(path: Path, rows: int, data: list[float]) -> int:
    lines = path.read_text().splitlines()
    start, end = _key_block(lines, "T_BS")
    new = ["T_BS:", "  cols: 4", f"  rows: {rows}",
           "  data: [" + ", ".join(repr(float(x)) for x in data) + "]"]
    path.write_text("\n".join(lines[:start] + new + lines[end:]) + "\n")
    return start + 1


@pytest.mark.parametrize("rows,data,words", [
    (3, list(np.eye(4)[:3].ravel()), "must be 4x4"),
    (4, list(np.eye(4).ravel()[:12]), "16 numbers"),
    (4, list(np.diag([2.0, 1.0, 1.0, 1.0]).ravel()), "not orthonormal"),
    (4, list(np.diag([-1.0, 1.0, 1.0, 1.0]).ravel()), "determinant"),
    (4, list(np.eye(4).ravel()[:12]) + [0.0, 0.0, 1.0, 1.0], "last row"),
])
@pytest.mark.parametrize("rel", [IMU_YAML, CAM_YAML])
def test_tbs_must_be_rigid_4x4(flight_dir, rel, rows, data, words):
    line = _set_tbs(flight_dir / rel, rows, data)
    expect(flight_dir, rel, line, "T_BS", words)


def test_yaml_syntax_error_has_line(flight_dir):
    path = flight_dir / CAM_YAML
    line = _yaml_line(path, "intrinsics")
    set_line(path, line, "intrinsics: [1, 2")
    with pytest.raises(FormatError) as info:
        read_flight(flight_dir)
    assert info.value.path == path and "invalid YAML" in str(info.value)
    assert info.value.line is not None and info.value.line >= line


@pytest.mark.parametrize("origin,words", [
    ("{lat: 90.5, lon: 0.0, alt: 0.0}", "outside [-90, 90]"),
    ("{lat: 10.0, lon: -180.25, alt: 0.0}", "outside [-180, 180]"),
    ("{lat: .nan, lon: 1.0, alt: 0.0}", "for 'lat' (finite)"),
    ("{lat: 1.0, lon: 1.0, alt: .inf}", "for 'alt' (finite)"),
    ("{lat: 1.0, lon: 2.0}", "missing 'alt'"),
    ("[1.0, 2.0, 3.0]", "expected a mapping"),
])
def test_flight_yaml_origin(flight_dir, origin, words):
    path = flight_dir / "flight.yaml"
    lines = path.read_text().splitlines()
    start, end = _key_block(lines, "origin")
    lines[start:end] = [f"origin: {origin}"]
    path.write_text("\n".join(lines) + "\n")
    expect(flight_dir, "flight.yaml", start + 1, "origin", words)


def test_flight_yaml_name_wrong_type(flight_dir):
    path = flight_dir / "flight.yaml"
    line = _yaml_line(path, "name")
    set_line(path, line, "name: [a, b]")
    expect(flight_dir, "flight.yaml", line, "name", "non-empty string")


# ------------------------------------------------------------ landmarks

def test_landmark_latitude_range(flight_dir):
    set_cell(flight_dir / "landmarks.csv", 3, 1, "-91.0")
    expect(flight_dir, "landmarks.csv", 3, "lat", "outside [-90, 90]")


def test_landmark_duplicate_name(flight_dir):
    set_cell(flight_dir / "landmarks.csv", 4, 0, "a")
    expect(flight_dir, "landmarks.csv", 4, "name", "unique")


# ------------------------------------------------------------ missing files

def test_missing_imu_names_expected_path(flight_dir):
    (flight_dir / IMU).unlink()
    with pytest.raises(VgnavError) as info:
        read_flight(flight_dir)
    assert str(flight_dir / IMU) in str(info.value)


def test_missing_imu_yaml_names_expected_path(flight_dir):
    (flight_dir / IMU_YAML).unlink()
    with pytest.raises(VgnavError) as info:
        read_flight(flight_dir)
    assert str(flight_dir / IMU_YAML) in str(info.value)


def test_mav0_passed_instead_of_flight(flight_dir):
    with pytest.raises(VgnavError, match="contains mav0"):
        read_flight(flight_dir / "mav0")


def test_not_a_directory(flight_dir):
    with pytest.raises(VgnavError, match="not a directory"):
        read_flight(flight_dir / "flight.yaml")
