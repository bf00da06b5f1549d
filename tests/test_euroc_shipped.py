"""EuRoC MAV sequences load exactly as EuRoC ships them.

One test reads the real V1_01 excerpt from ``../shared`` (skipped when that
folder is absent); the others write small files in EuRoC's shipped format
(``%YAML:1.0``, ``comment:`` keys, ``radial-tangential``, T_BS as
``{cols, rows, data}``, the spaced ground-truth header, CRLF) and check every
loaded value.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vgnav.errors import FormatError
from vgnav.flight import ImuNoise
from vgnav.io.flight_reader import read_flight, read_groundtruth_csv
from vgnav.io.sensor_yaml import load_yaml, read_camera_yaml, read_imu_yaml

SHARED = Path(__file__).resolve().parents[2] / "shared"
EXCERPT = SHARED / "data" / "euroc-v101-excerpt"

# ---------------------------------------------------------------- EuRoC's files, verbatim

IMU_YAML = """%YAML:1.0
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
accelerometer_noise_density: 2.0000e-3  # [ m / s^2 / sqrt(Hz) ]   ( accel "white noise" )
accelerometer_random_walk: 3.0000e-3    # [ m / s^3 / sqrt(Hz) ].  ( accel bias diffusion )

"""

CAM0_YAML = """%YAML:1.0
# General sensor definitions.
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]

# Camera specific definitions.
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]

"""

CAM0_T_BS = np.array([[0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
                      [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
                      [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
                      [0.0, 0.0, 0.0, 1.0]])

CAM1_YAML = CAM0_YAML.replace("cam0", "cam1").replace(
    "458.654, 457.296, 367.215, 248.375", "457.587, 456.134, 379.999, 255.238")

GT_SENSOR_YAML = """%YAML:1.0
sensor_type: visual-inertial
comment: The nonlinear least-squares batch solution over the Vicon pose and IMU measurements including time offset estimation. The orientation is only accurate up to a rotation around the gravity vector.
"""  # noqa: E501

BODY_YAML = "%YAML:1.0\ncomment: Asctec Firefly MAV\n"

IMU_HEAD = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
            "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
IMU_ROWS = [
    "1403715273262142976,-0.0020943951023931952,0.017453292519943295,0.07749261878854824,"
    "9.0874956666666655,0.13075533333333333,-3.6938381666666662",
    "1403715273267142912,-0.0013962634015954637,0.019547687622336492,0.07819075048934597,"
    "9.0793234583333327,0.122583125,-3.6938381666666662",
    "1403715273272142848,-0.0006981317007977318,0.018151424220741028,0.07888888219014749,"
    "9.0956678749999983,0.11441091666666666,-3.6856659583333331",
    "1403715273277143040,-0.0006981317007977318,0.016755160819145562,0.07958701389094902,"
    "9.1201845000000006,0.13075533333333333,-3.6856659583333331",
]
GT_HEAD = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
           "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
           "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
           "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]")
GT_ROWS = [
    "1403715273262142976,0.878895,2.183400,0.948427,0.069433,-0.824237,-0.106942,-0.551702,"
    "0.001639,0.001587,-0.001942,-0.002229,0.020700,0.076350,-0.012492,0.547666,0.069407",
    "1403715273267142912,0.878903,2.183408,0.948417,0.069434,-0.824238,-0.106943,-0.551700,"
    "0.001645,0.001592,-0.001951,-0.002229,0.020700,0.076350,-0.012492,0.547666,0.069407",
    "1403715273272142848,0.878911,2.183416,0.948408,0.069434,-0.824240,-0.106944,-0.551698,"
    "0.001651,0.001597,-0.001960,-0.002229,0.020700,0.076350,-0.012492,0.547666,0.069407",
]
CAM_HEAD = "#timestamp [ns],filename"


def write_euroc(root: Path, *, crlf: bool = True) -> Path:
    """A tiny sequence laid out and formatted like EuRoC's ASL download."""
    mav = root / "mav0"
    for d in ("imu0", "cam0/data", "cam1/data", "state_groundtruth_estimate0", "leica0"):
        (mav / d).mkdir(parents=True)
    eol = "\r\n" if crlf else "\n"
    (mav / "imu0/data.csv").write_bytes((eol.join([IMU_HEAD] + IMU_ROWS) + eol).encode())
    (mav / "imu0/sensor.yaml").write_text(IMU_YAML)
    stamps = [r.split(",")[0] for r in IMU_ROWS[::2]]
    cam_csv = eol.join([CAM_HEAD] + [f"{s},{s}.png" for s in stamps]) + eol
    for cam, yml in (("cam0", CAM0_YAML), ("cam1", CAM1_YAML)):
        (mav / cam / "sensor.yaml").write_text(yml)
        (mav / cam / "data.csv").write_bytes(cam_csv.encode())
        for s in stamps:
            (mav / cam / "data" / f"{s}.png").write_bytes(b"\x89PNG")
    gt = mav / "state_groundtruth_estimate0"
    (gt / "data.csv").write_bytes((eol.join([GT_HEAD] + GT_ROWS) + eol).encode())
    (gt / "sensor.yaml").write_text(GT_SENSOR_YAML)
    (mav / "leica0/sensor.yaml").write_text("%YAML:1.0\nsensor_type: position\n")
    (mav / "leica0/data.csv").write_text("#timestamp [ns], p_RS_R_x [m]\n1,2\n")
    (mav / "body.yaml").write_text(BODY_YAML)
    return root


# ---------------------------------------------------------------- the real excerpt


def test_real_euroc_v101_excerpt_loads():
    if not EXCERPT.is_dir():
        pytest.skip(f"{EXCERPT} not present (shared data folder beside the checkout)")
    f = read_flight(EXCERPT)
    assert f.name == "euroc-v101-excerpt" and f.origin is None
    assert f.sensor("baro") is None and f.fix is None and f.landmarks is None
    imu = f.imu
    assert imu.stamps_ns.dtype == np.int64 and imu.stamps_ns[0] == 1403715273262142976
    assert imu.gyro.shape == imu.accel.shape == (imu.stamps_ns.size, 3)
    assert imu.gyro[0].tolist() == [-0.0020943951023931952, 0.017453292519943295,
                                    0.07749261878854824]
    assert imu.rate_hz == 200.0
    assert imu.noise == ImuNoise(1.6968e-4, 1.9393e-5, 2.0e-3, 3.0e-3)
    assert np.array_equal(imu.body_T_sensor, np.eye(4))
    info = f.cam0.info
    assert info.resolution == (752, 480) and info.rate_hz == 20.0
    assert info.intrinsics == (458.654, 457.296, 367.215, 248.375)
    assert info.distortion == (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    assert np.array_equal(info.body_T_cam, CAM0_T_BS)
    assert f.cam0.stamps_ns.size == len(f.cam0.filenames) > 0
    assert f.cam0.image_path(0).is_file()


# ---------------------------------------------------------------- EuRoC's format, synthetic


@pytest.mark.parametrize("crlf", [True, False])
def test_euroc_shipped_format_loads(tmp_path, crlf):
    root = write_euroc(tmp_path / "V1_01_easy", crlf=crlf)
    f = read_flight(root)
    assert f.name == "V1_01_easy" and f.origin is None and f.extra == {}
    imu = f.imu
    assert imu.stamps_ns.tolist() == [int(r.split(",")[0]) for r in IMU_ROWS]
    assert imu.gyro[1].tolist() == [float(x) for x in IMU_ROWS[1].split(",")[1:4]]
    assert imu.accel[3].tolist() == [float(x) for x in IMU_ROWS[3].split(",")[4:7]]
    assert imu.rate_hz == 200.0
    assert imu.noise.gyro_noise_density == 1.6968e-4
    assert imu.noise.gyro_random_walk == 1.9393e-5
    assert imu.noise.accel_noise_density == 2.0e-3
    assert imu.noise.accel_random_walk == 3.0e-3
    assert np.array_equal(imu.body_T_sensor, np.eye(4))
    info = f.cam0.info  # cam0, not cam1
    assert info.intrinsics == (458.654, 457.296, 367.215, 248.375)
    assert info.distortion == (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    assert info.resolution == (752, 480) and info.rate_hz == 20.0
    assert np.array_equal(info.body_T_cam, CAM0_T_BS)  # kept as written
    assert f.cam0.filenames == tuple(f"{r.split(',')[0]}.png" for r in IMU_ROWS[::2])
    gt = f.groundtruth
    assert gt.stamps_ns.tolist() == [int(r.split(",")[0]) for r in GT_ROWS]
    row = [float(x) for x in GT_ROWS[0].split(",")[1:]]
    assert gt.p[0].tolist() == [0.878895, 2.183400, 0.948427]
    # wxyz, as EuRoC writes it: q_RS_w first
    assert gt.q_wxyz[0].tolist() == [0.069433, -0.824237, -0.106942, -0.551702]
    assert gt.v[0].tolist() == row[7:10]
    assert gt.b_w[0].tolist() == row[10:13] and gt.b_a[0].tolist() == row[13:16]


def test_groundtruth_spaced_header_and_padded_rows(tmp_path):
    """EuRoC's header has ', ' separators and '#timestamp' without a unit."""
    p = tmp_path / "data.csv"
    rows = [r.replace(",", ", ") for r in GT_ROWS]  # padding in the rows is accepted too
    p.write_text("\n".join([GT_HEAD] + rows) + "\n")
    gt = read_groundtruth_csv(p)
    assert gt.stamps_ns[2] == 1403715273272142848
    assert gt.q_wxyz[2].tolist() == [0.069434, -0.824240, -0.106944, -0.551698]


def test_imu_yaml_verbatim(tmp_path):
    p = tmp_path / "sensor.yaml"
    p.write_text(IMU_YAML)
    rate, noise, body_T = read_imu_yaml(p)
    assert rate == 200.0 and noise == ImuNoise(1.6968e-4, 1.9393e-5, 2.0e-3, 3.0e-3)
    assert np.array_equal(body_T, np.eye(4))
    doc = load_yaml(p)
    assert doc.data["comment"] == "VI-Sensor IMU (ADIS16448)"
    assert doc.line("T_BS") == 7  # the dropped %YAML:1.0 line still counts


@pytest.mark.parametrize("head", ["%YAML:1.0\n---\n", "%YAML 1.1\n---\n", "---\n", ""])
def test_yaml_document_start_variants(tmp_path, head):
    p = tmp_path / "sensor.yaml"
    p.write_text(head + CAM0_YAML.split("\n", 1)[1])
    info = read_camera_yaml(p)
    assert info.intrinsics == (458.654, 457.296, 367.215, 248.375)


@pytest.mark.parametrize("spelling", ["radial-tangential", "radtan", "Radial-Tangential"])
def test_radtan_spellings(tmp_path, spelling):
    p = tmp_path / "sensor.yaml"
    p.write_text(CAM0_YAML.replace("radial-tangential", spelling))
    assert read_camera_yaml(p).distortion == (-0.28340811, 0.07395907, 0.00019359,
                                              1.76187114e-05)


def test_equidistant_is_refused_naming_what_is_supported(tmp_path):
    """vgnav's camera is pinhole + radtan only; a fisheye calibration must not load silently."""
    p = tmp_path / "sensor.yaml"
    p.write_text(CAM0_YAML.replace("radial-tangential", "equidistant"))
    with pytest.raises(FormatError) as info:
        read_camera_yaml(p)
    e = info.value
    assert e.field == "distortion_model" and e.line == 20
    assert "equidistant" in str(e) and "not supported" in str(e)
    assert "radtan" in str(e) and "radial-tangential" in str(e)


def test_unknown_camera_model_lists_pinhole(tmp_path):
    p = tmp_path / "sensor.yaml"
    p.write_text(CAM0_YAML.replace("camera_model: pinhole", "camera_model: omni"))
    with pytest.raises(FormatError, match="pinhole") as info:
        read_camera_yaml(p)
    assert info.value.field == "camera_model" and info.value.line == 18
