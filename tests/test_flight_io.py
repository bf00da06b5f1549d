"""Flight directory reader/writer, EuRoC compatibility, summary and ``vgnav info``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vgnav.cli.main import main
from vgnav.errors import FormatError, VgnavError
from vgnav.sensors.baro import BaroData
from vgnav.flight import (CameraData, CameraInfo, FixData, Flight, GeodeticOrigin,
                          GroundTruth, ImuData, ImuNoise, Landmarks)
from vgnav.io.csvio import Column, Kind, read_table, write_table
from vgnav.io.flight_reader import read_flight, read_groundtruth_csv, read_imu_csv
from vgnav.io.flight_summary import summarize
from vgnav.io.flight_writer import write_flight
from vgnav.io.sensor_yaml import load_yaml, read_imu_yaml

T0 = 1_403_636_579_758_555_392  # a EuRoC-sized epoch: needs exact int64 handling
# Floats whose text form is easy to get wrong.
AWKWARD = np.array([0.1, -0.0, 1e-5, 5e-324, 1e22, 1 / 3, math.pi, -2.5e-300, 123456789.123456789])


def _pose(rng: np.random.Generator) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    m[:3, 3] = rng.normal(size=3)
    return m


def make_flight(rng: np.random.Generator, n: int = 400, *, cam: bool = True) -> Flight:
    """A flight with every sensor, random values and a few awkward floats."""
    stamps = T0 + np.cumsum(rng.integers(4_000_000, 6_000_000, size=n)).astype(np.int64)
    gyro = rng.normal(size=(n, 3))
    gyro.flat[: AWKWARD.size] = AWKWARD
    accel = rng.normal(size=(n, 3)) * 9.81
    imu = ImuData(stamps, gyro, accel, rate_hz=200.0,
                  noise=ImuNoise(1.6968e-4, 1.9393e-5, 2.0e-3, 3.0e-3), body_T_sensor=_pose(rng))
    q = Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat()[:, [3, 0, 1, 2]]
    gt = GroundTruth(stamps[::2].copy(), rng.normal(size=(n // 2, 3)) * 100, q[::2].copy(),
                     rng.normal(size=(n // 2, 3)), rng.normal(size=(n // 2, 3)) * 1e-3,
                     rng.normal(size=(n // 2, 3)) * 1e-2)
    baro = BaroData(stamps[::8].copy(), rng.normal(size=n // 8) * 50 + 120, sigma=0.35,
                    rate_hz=25.0)
    fs = stamps[::40].copy()
    fs[3] = fs[2]  # equal capture stamps are allowed for fixes
    fix = FixData(fs, fs + rng.integers(0, 300_000_000, size=fs.size),
                  rng.normal(size=(fs.size, 3)), rng.uniform(0.5, 5.0, size=(fs.size, 3)))
    cam0 = None
    if cam:
        cs = stamps[::10].copy()
        info = CameraInfo((640, 480), (455.1234567, 456.5, 320.25, 239.75),
                          (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05), 20.0, _pose(rng))
        cam0 = CameraData(cs, tuple(f"{int(s)}.png" for s in cs), Path("nowhere"), info)
    lm = Landmarks(("TLOF Cone 1", "LIC_2"), np.array([[34.959163, -117.881696, 701.25],
                                                        [34.959211, -117.881333, 700.0]]))
    return Flight("test flight", imu, GeodeticOrigin(34.95910012345678, -117.88170098765432, 693.2),
                  cam0=cam0, sensors={"baro": baro}, fix=fix, groundtruth=gt, landmarks=lm,
                  extra={"map": {"path": "maps/afrc.tif", "format": "geotiff"}, "notes": [1, 2.5]})


def _png_writer(names):
    def write(data_dir: Path) -> None:
        for n in names:
            (data_dir / n).write_bytes(b"\x89PNG\r\n\x1a\nfake")
    return write


def assert_arrays_identical(a: np.ndarray, b: np.ndarray) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert a.dtype.kind == b.dtype.kind
    # Bitwise equality (distinguishes -0.0 from 0.0).
    assert a.tobytes() == np.ascontiguousarray(b, dtype=a.dtype).tobytes()


def test_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    f = make_flight(rng)
    out = write_flight(f, tmp_path / "flt", image_writer=_png_writer(f.cam0.filenames))
    g = read_flight(out)
    assert g.name == f.name and g.origin == f.origin and g.extra == f.extra
    assert g.path == tmp_path / "flt"
    for attr in ("stamps_ns", "gyro", "accel", "body_T_sensor"):
        assert_arrays_identical(getattr(g.imu, attr), getattr(f.imu, attr))
    assert g.imu.stamps_ns.dtype == np.int64
    assert g.imu.rate_hz == f.imu.rate_hz and g.imu.noise == f.imu.noise
    for attr in ("stamps_ns", "p", "q_wxyz", "v", "b_w", "b_a"):
        assert_arrays_identical(getattr(g.groundtruth, attr), getattr(f.groundtruth, attr))
    for attr in ("stamps_ns", "arrival_ns", "position", "sigma"):
        assert_arrays_identical(getattr(g.fix, attr), getattr(f.fix, attr))
    assert_arrays_identical(g.sensor("baro").stamps_ns, f.sensor("baro").stamps_ns)
    assert_arrays_identical(g.sensor("baro").altitude, f.sensor("baro").altitude)
    assert (g.sensor("baro").sigma, g.sensor("baro").rate_hz) == (f.sensor("baro").sigma, f.sensor("baro").rate_hz)
    assert g.cam0.filenames == f.cam0.filenames
    assert_arrays_identical(g.cam0.stamps_ns, f.cam0.stamps_ns)
    assert g.cam0.image_dir == out / "mav0/cam0/data"
    assert g.cam0.image_path(0).is_file()
    gi, fi = g.cam0.info, f.cam0.info
    assert (gi.resolution, gi.intrinsics, gi.distortion, gi.rate_hz) == \
        (fi.resolution, fi.intrinsics, fi.distortion, fi.rate_hz)
    assert_arrays_identical(gi.body_T_cam, fi.body_T_cam)
    assert g.landmarks.names == f.landmarks.names
    assert_arrays_identical(g.landmarks.lla, f.landmarks.lla)
    # Nothing but the target is left in the parent (no temporary directories).
    assert [p.name for p in tmp_path.iterdir()] == ["flt"]


def test_round_trip_minimal_flight_and_yaml_exponents(tmp_path):
    """IMU only, no origin; noise values whose repr has an exponent without a dot (1e-05).

    The rate is the largest accepted (100 kHz, 10 us stamps) and the noise values are
    within the loader's physical bounds.
    """
    stamps = np.array([0, 10_000, 20_000, 100_000], dtype=np.int64)
    imu = ImuData(stamps, np.zeros((4, 3)), np.ones((4, 3)), 1e5,
                  noise=ImuNoise(1e-05, 2e-07, 0.0, 3e-20))
    write_flight(Flight("m", imu), tmp_path / "m")
    g = read_flight(tmp_path / "m")
    assert g.origin is None and g.cam0 is None and g.fix is None and g.groundtruth is None
    assert g.imu.noise == imu.noise and g.imu.rate_hz == 1e5
    assert_arrays_identical(g.imu.stamps_ns, stamps)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=30),
       st.integers(min_value=-(2**62), max_value=2**62))
def test_csv_float_round_trip_property(tmp_path_factory, values, t0):
    path = tmp_path_factory.mktemp("csv") / "x.csv"
    stamps = t0 + np.arange(len(values), dtype=np.int64)
    write_table(path, "#timestamp [ns],x [m]", [(Kind.STAMP, stamps), (Kind.FLOAT, values)])
    t = read_table(path, (Column("timestamp [ns]", Kind.STAMP), Column("x [m]")))
    assert_arrays_identical(t.stamps[:, 0], stamps)
    assert_arrays_identical(t.values[:, 0], np.array(values, dtype=float))


def test_write_refuses_non_empty_dir_and_overwrites_on_request(tmp_path):
    rng = np.random.default_rng(2)
    f = make_flight(rng, cam=False)
    out = tmp_path / "flt"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(VgnavError, match="not empty"):
        write_flight(f, out)
    with pytest.raises(VgnavError, match="not a flight"):  # overwrite never wipes other folders
        write_flight(f, out, overwrite=True)
    assert (out / "keep.txt").read_text() == "x"
    (out / "keep.txt").unlink()
    write_flight(f, out)  # an empty directory is fine
    f2 = Flight("second", f.imu)
    with pytest.raises(VgnavError, match=str(out)):
        write_flight(f2, out)
    write_flight(f2, out, overwrite=True)
    g = read_flight(out)
    assert g.name == "second" and g.groundtruth is None  # old content fully replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flt"]


def test_write_failure_leaves_nothing(tmp_path):
    rng = np.random.default_rng(3)
    f = make_flight(rng)

    def broken_writer(data_dir: Path) -> None:
        (data_dir / f.cam0.filenames[0]).write_bytes(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_flight(f, tmp_path / "flt", image_writer=broken_writer)
    assert list(tmp_path.iterdir()) == []
    # An image writer that forgets images: the read-back check refuses the flight.
    with pytest.raises(FormatError) as exc:
        write_flight(f, tmp_path / "flt", image_writer=lambda d: None)
    assert exc.value.path == tmp_path / "flt/mav0/cam0/data.csv"
    assert exc.value.line == 2 and exc.value.field == "filename"
    assert list(tmp_path.iterdir()) == []


def test_write_refuses_data_that_would_not_read_back(tmp_path):
    rng = np.random.default_rng(4)
    f = make_flight(rng, cam=False)
    # An existing flight stays untouched when the replacement is invalid.
    write_flight(f, tmp_path / "flt")
    s = f.imu.stamps_ns.copy()
    s[5] = s[4]
    bad = Flight("bad", ImuData(s, f.imu.gyro, f.imu.accel, 200.0))
    with pytest.raises(FormatError) as exc:
        write_flight(bad, tmp_path / "flt", overwrite=True)
    assert exc.value.path == tmp_path / "flt/mav0/imu0/data.csv"
    assert exc.value.line == 7  # header + 5 rows before it
    assert read_flight(tmp_path / "flt").name == "test flight"
    nan = f.imu.gyro.copy()
    nan[:50, 1] = np.nan  # 12.5 % of the samples: more than the reader tolerates
    with pytest.raises(FormatError, match="not finite"):
        write_flight(Flight("nan", ImuData(f.imu.stamps_ns, nan, f.imu.accel, 200.0)),
                     tmp_path / "other")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flt"]


def test_write_copies_images_from_a_read_flight(tmp_path):
    rng = np.random.default_rng(5)
    f = make_flight(rng)
    src = write_flight(f, tmp_path / "a", image_writer=_png_writer(f.cam0.filenames))
    g = read_flight(src)
    dst = write_flight(g, tmp_path / "b")
    h = read_flight(dst)
    assert h.cam0.image_path(3).read_bytes() == g.cam0.image_path(3).read_bytes()
    assert h.cam0.image_path(3).parent == dst / "mav0/cam0/data"


# --------------------------------------------------------------- EuRoC layout

EUROC_IMU_YAML = """%YAML:1.0
#Default imu sensor yaml file
sensor_type: imu
comment: VI-Sensor IMU (ADIS16448)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0,
         0.0, 1.0, 0.0, 0.0,
         0.0, 0.0, 1.0, 0.0,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 200

# inertial sensor noise model parameters (static)
gyroscope_noise_density: 1.6968e-04     # [ rad / s / sqrt(Hz) ]   ( gyro "white noise" )
gyroscope_random_walk: 1.9393e-05       # [ rad / s^2 / sqrt(Hz) ] ( gyro bias diffusion )
accelerometer_noise_density: 2.0000e-3  # [ m / s^2 / sqrt(Hz) ]  ( accel "white noise" )
accelerometer_random_walk: 3.0000e-3    # [ m / s^3 / sqrt(Hz) ].  ( accel bias diffusion )
"""

EUROC_CAM_YAML = """# General sensor definitions.
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [{r0}, -0.0216401454975,
         {r1}, -0.064676986768,
         {r2}, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]

# Camera specific definitions.
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv
distortion_model: radtan
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
"""

LEICA_YAML = """%YAML:1.0
sensor_type: position
T_BS: !!opencv-matrix
  rows: 4
  cols: 4
  dt: d
  data: [1.0, 0.0, 0.0, 7.48903e-02, 0.0, 1.0, 0.0, -1.84772e-02, 0.0, 0.0, 1.0, -1.20209e-01,
         0.0, 0.0, 0.0, 1.0]
"""

IMU_HEAD = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
            "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
GT_HEAD = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
           "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
           "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
           "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]")


def make_euroc(root: Path, *, n_imu: int = 50, images: bool = True) -> dict:
    """A small sequence in EuRoC's exact shape (headers, CRLF, %YAML:1.0, extra sensors)."""
    mav = root / "mav0"
    for d in ("imu0", "cam0/data", "cam1/data", "leica0", "state_groundtruth_estimate0"):
        (mav / d).mkdir(parents=True)
    rng = np.random.default_rng(7)
    stamps = [T0 + i * 5_000_000 + int(rng.integers(-1000, 1000)) for i in range(n_imu)]
    gyro_txt = [[f"{x:.17f}" for x in rng.normal(size=3)] for _ in stamps]
    accel_txt = [[f"{x:.16f}" for x in rng.normal(size=3) + [9.8, 0, 0]] for _ in stamps]
    rows = [",".join([str(s)] + g + a) for s, g, a in zip(stamps, gyro_txt, accel_txt)]
    (mav / "imu0/data.csv").write_bytes(("\r\n".join([IMU_HEAD] + rows) + "\r\n").encode())
    (mav / "imu0/sensor.yaml").write_text(EUROC_IMU_YAML)
    rot = Rotation.from_euler("zyx", [90.8, -1.47, 0.85], degrees=True).as_matrix()
    cam_yaml = EUROC_CAM_YAML.format(**{f"r{i}": ", ".join(f"{v:.12g}" for v in rot[i])
                                        for i in range(3)})
    (mav / "cam0/sensor.yaml").write_text(cam_yaml)
    (mav / "cam1/sensor.yaml").write_text("not: [valid")  # ignored sensor, even if broken
    cam_stamps = stamps[::10]
    (mav / "cam0/data.csv").write_text(
        "#timestamp [ns],filename\n" + "".join(f"{s},{s}.png\n" for s in cam_stamps))
    if images:
        for s in cam_stamps:
            (mav / f"cam0/data/{s}.png").write_bytes(b"png")
    (mav / "leica0/sensor.yaml").write_text(LEICA_YAML)
    (mav / "leica0/data.csv").write_text("#timestamp [ns], p_RS_R_x [m]\n1,2\n")
    (mav / "body.yaml").write_text("%YAML:1.0\ncomment: body frame\n")
    gt_rows = []
    for s in stamps[5:]:
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        vals = [f"{x:.6f}" for x in np.concatenate([rng.normal(size=3), q, rng.normal(size=9)])]
        sep = ", " if len(gt_rows) % 2 else ","  # EuRoC-style padding on every other row
        gt_rows.append(sep.join([str(s)] + vals))
    (mav / "state_groundtruth_estimate0/data.csv").write_text(
        "\n".join([GT_HEAD] + gt_rows) + "\n")
    (mav / "state_groundtruth_estimate0/sensor.yaml").write_text(
        "%YAML:1.0\nsensor_type: visual-inertial\n")
    return {"stamps": stamps, "gyro": gyro_txt, "accel": accel_txt, "cam_stamps": cam_stamps,
            "gt_rows": gt_rows, "rot": rot}


def test_euroc_sequence_loads_unchanged(tmp_path):
    root = tmp_path / "MH_01_easy"
    ref = make_euroc(root)
    f = read_flight(root)
    assert f.name == "MH_01_easy" and f.origin is None and f.extra == {}
    assert f.sensor("baro") is None and f.fix is None and f.landmarks is None
    assert f.imu.stamps_ns.tolist() == ref["stamps"]  # exact int64, no float rounding
    assert f.imu.gyro[3, 1] == float(ref["gyro"][3][1])
    assert f.imu.accel[-1, 2] == float(ref["accel"][-1][2])
    assert f.imu.rate_hz == 200.0
    assert f.imu.noise == ImuNoise(1.6968e-4, 1.9393e-5, 2.0e-3, 3.0e-3)
    assert np.array_equal(f.imu.body_T_sensor, np.eye(4))
    info = f.cam0.info
    assert info.resolution == (752, 480) and info.intrinsics == (458.654, 457.296, 367.215, 248.375)
    assert info.distortion == (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    assert np.allclose(info.body_T_cam[:3, :3], ref["rot"], atol=1e-11)
    assert info.body_T_cam[1, 3] == -0.064676986768
    assert f.cam0.stamps_ns.tolist() == ref["cam_stamps"]
    assert f.cam0.filenames[0] == f"{ref['cam_stamps'][0]}.png"
    gt = f.groundtruth
    assert gt.stamps_ns.tolist() == ref["stamps"][5:]
    row = [float(x) for x in ref["gt_rows"][1].split(",")[1:]]
    assert gt.p[1].tolist() == row[0:3] and gt.q_wxyz[1].tolist() == row[3:7]
    assert gt.v[1].tolist() == row[7:10] and gt.b_a[1].tolist() == row[13:16]
    assert read_groundtruth_csv(root / "mav0/state_groundtruth_estimate0/data.csv").p.shape == \
        (len(ref["stamps"]) - 5, 3)
    stamps, gyro, accel = read_imu_csv(root / "mav0/imu0/data.csv")
    assert stamps.dtype == np.int64 and gyro.shape == accel.shape == (len(ref["stamps"]), 3)


def test_euroc_to_vgnav_and_back(tmp_path):
    """A EuRoC sequence written by vgnav reads back equal (and gains a flight.yaml)."""
    root = tmp_path / "V1_01_easy"
    make_euroc(root)
    f = read_flight(root)
    out = write_flight(f, tmp_path / "copy")
    g = read_flight(out)
    assert g.name == "V1_01_easy"
    assert_arrays_identical(g.imu.gyro, f.imu.gyro)
    assert_arrays_identical(g.groundtruth.q_wxyz, f.groundtruth.q_wxyz)
    assert_arrays_identical(g.cam0.info.body_T_cam, f.cam0.info.body_T_cam)
    gt_csv = out / "mav0/state_groundtruth_estimate0/data.csv"
    assert gt_csv.read_text().splitlines()[0] == GT_HEAD
    assert (out / "mav0/imu0/data.csv").read_text().splitlines()[0] == IMU_HEAD


def test_opencv_yaml_directive_and_matrix_tag(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(LEICA_YAML)
    doc = load_yaml(p)
    assert doc.data["T_BS"]["rows"] == 4 and doc.data["T_BS"]["data"][3] == 7.48903e-02
    assert doc.line("T_BS") == 3  # line numbers survive the dropped directive
    imu = tmp_path / "imu.yaml"
    imu.write_text(EUROC_IMU_YAML.replace("T_BS:\n", "T_BS: !!opencv-matrix\n"))
    assert read_imu_yaml(imu)[0] == 200.0


def test_yaml_exponent_without_dot_is_a_number(tmp_path):
    """PyYAML reads '1e-4' as a string; hand-written sensor files use it."""
    p = tmp_path / "imu.yaml"
    p.write_text(EUROC_IMU_YAML.replace("1.6968e-04", "1e-4"))
    assert read_imu_yaml(p)[1].gyro_noise_density == 1e-4


# ------------------------------------------------------------------- summary

def _summary_flight(tmp_path: Path) -> tuple[Path, dict]:
    """200 Hz IMU over 10 s with samples in (3.0 s, 3.5 s) dropped; 1 Hz fixes; straight GT."""
    ns = 5_000_000
    k = np.arange(2001)
    keep = ~((k * ns > 3_000_000_000) & (k * ns < 3_500_000_000))
    stamps = T0 + (k[keep] * ns).astype(np.int64)
    n = stamps.size
    imu = ImuData(stamps, np.zeros((n, 3)), np.zeros((n, 3)), 200.0)
    fix_t = T0 + np.arange(10, dtype=np.int64) * 1_000_000_000
    delays = np.array([0.1, 0.2, 0.1, 0.4, 0.1, 0.1, 0.1, 0.2, 0.1, 0.1])
    fix = FixData(fix_t, fix_t + (delays * 1e9).astype(np.int64), np.zeros((10, 3)),
                  np.ones((10, 3)))
    # GT: 3-4-5 right-angle path, 0.5 m steps east then north: length 7 m.
    p = np.array([[0.5 * i, 0, 0] for i in range(7)] + [[3, 0.5 * j, 0] for j in range(1, 9)])
    gt_t = T0 + np.arange(p.shape[0], dtype=np.int64) * 100_000_000
    q = np.tile([1.0, 0, 0, 0], (p.shape[0], 1))
    z = np.zeros_like(p)
    gt = GroundTruth(gt_t, p, q, z, z, z)
    f = Flight("sum", imu, GeodeticOrigin(10.0, 20.0, 30.0), fix=fix, groundtruth=gt)
    out = write_flight(f, tmp_path / "sum")
    return out, {"imu_count": n, "delays": delays}


def test_summary_numbers(tmp_path):
    out, ref = _summary_flight(tmp_path)
    s = summarize(read_flight(out))
    imu = s.stream("imu0")
    assert imu.count == ref["imu_count"]
    assert s.duration_s == pytest.approx(10.0)
    assert imu.mean_rate_hz == pytest.approx((ref["imu_count"] - 1) / 10.0)
    assert imu.median_interval_s == pytest.approx(0.005)
    assert imu.gap_count == 1
    assert imu.largest_gap_s == pytest.approx(0.5)
    assert imu.largest_gap_start_s == pytest.approx(3.0)
    fix = s.stream("fix0")
    assert fix.count == 10 and fix.gap_count == 0 and fix.mean_rate_hz == pytest.approx(1.0)
    assert fix.delay_mean_s == pytest.approx(ref["delays"].mean())
    assert fix.delay_max_s == pytest.approx(0.4)
    assert s.stream("groundtruth").path_length_m == pytest.approx(7.0)
    assert s.stream("cam0") is None


def test_info_cli_text_and_json(tmp_path, capsys):
    out, ref = _summary_flight(tmp_path)
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    imu_line = next(line for line in text.splitlines() if line.startswith("imu0"))
    assert str(ref["imu_count"]) in imu_line.split()
    assert "0.500 s at 3.000 s" in imu_line
    assert "path length: 7.000 m" in text
    assert "mean 0.150 s, max 0.400 s" in text
    assert main(["info", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["name"] == "sum" and data["origin"] == {"lat": 10.0, "lon": 20.0, "alt": 30.0}
    imu = next(x for x in data["streams"] if x["sensor"] == "imu0")
    assert imu["count"] == ref["imu_count"] and imu["gap_count"] == 1


def test_info_cli_broken_flight_returns_2_with_one_line(tmp_path, capsys):
    out, _ = _summary_flight(tmp_path)
    csv = out / "mav0/fix0/data.csv"
    lines = csv.read_text().splitlines()
    fields = lines[4].split(",")
    fields[6] = "-1.0"  # sigma_y of the 4th fix
    lines[4] = ",".join(fields)
    csv.write_text("\n".join(lines) + "\n")
    assert main(["info", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"{csv}:5" in err and "sigma_y" in err
    assert main(["info", str(tmp_path / "missing")]) == 2
    assert "no such flight directory" in capsys.readouterr().err
