"""SatLoc Layer 3 (optical-flow velocity) on exactly rendered synthetic nadir frames with known motion."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from satloc_synth import camera_matrix, nadir_attitude, random_texture, render
from vgnav.estimation.measurements import WorldVelocity
from vgnav.satloc.flow import FlowConfig, FlowVelocity, VelocityStamp
from vgnav.satloc.nadir import NADIR_BODY_R_CAM, RejectReason, body_to_cam_rotation, relative_rotation

SIZE = (640, 480)
FAILS = {RejectReason.TEXTURELESS, RejectReason.TOO_FEW_TRACKS, RejectReason.DEGENERATE_MODEL,
         RejectReason.LOW_CONFIDENCE}


@pytest.fixture(scope="module")
def tex():
    return random_texture(np.random.default_rng(99))


@pytest.fixture(scope="module")
def K():
    return camera_matrix(*SIZE, hfov_deg=60.0)


def fly(fl, tex, K, poses, rng, noise=2.0, gyro=None, v_prior=None):
    """poses: [(t, world_R_cam, cam_en, height)]; gyro: per-frame d_R (default: exact relative rotation)."""
    out, R_prev = [], None
    for i, (t, R, c, h) in enumerate(poses):
        img = render(tex, K, SIZE, R, c, h, noise_sigma=noise, rng=rng)
        if gyro is not None:
            dR = gyro[i]
        else:
            dR = None if R_prev is None else relative_rotation(R_prev, R)
        out.append(fl.process(t, img, R, h, dR, v_prior))
        R_prev = R
    return out


def trajectory(n, v_en, h0, climb=0.0, yaw_rate=0.3, tilt=0.04, dt=0.1):
    poses = []
    for k in range(n):
        t = k * dt
        R = nadir_attitude(1.0 + yaw_rate * t, tilt * np.sin(4.0 * t + 0.3), tilt * np.cos(3.0 * t))
        poses.append((t, R, np.asarray(v_en, float) * t, h0 + climb * t))
    return poses


@pytest.mark.parametrize("h0, v_en, climb", [(100.0, (15.0, 6.0), 2.0), (300.0, (-4.0, -9.0), -1.0)])
def test_known_velocity_recovered_with_rotating_camera(tex, K, h0, v_en, climb):
    rng = np.random.default_rng(1)
    poses = trajectory(5, v_en, h0, climb)
    fl = FlowVelocity(FlowConfig(), K)
    res = fly(fl, tex, K, poses, rng)
    assert res[0] is None
    for k in range(1, len(poses)):
        r = res[k]
        assert r is not None, fl.last_detail
        m = r.measurement
        assert isinstance(m, WorldVelocity) and m.axes == (0, 1)
        assert m.t == pytest.approx(poses[k][0])            # LATER_FRAME stamp
        err = np.linalg.norm(m.v_world - np.asarray(v_en))
        assert err < 0.02 * np.linalg.norm(v_en), (m.v_world, v_en)
        assert err < 3 * r.sigma_mps
        assert r.confidence > 0.5 and r.n_inliers > 100
        assert r.gyro_attitude_diff_deg < 1e-4


def test_pure_pitch_needs_gyro_derotation(tex, K):
    """Hover at 150 m, pitch 1.5 deg between frames: zero velocity only with de-rotation."""
    h, dt, dpitch = 150.0, 0.1, np.radians(1.5)
    poses = [(0.0, nadir_attitude(0.7, 0.0, 0.0), np.zeros(2), h),
             (dt, nadir_attitude(0.7, dpitch, 0.0), np.zeros(2), h)]
    apparent = h * np.tan(dpitch) / dt   # what an un-derotated flow sees [m/s]
    with_gyro = fly(FlowVelocity(FlowConfig(), K), tex, K, poses, np.random.default_rng(2))[1]
    without = fly(FlowVelocity(FlowConfig(derotate=False), K), tex, K, poses, np.random.default_rng(2))[1]
    assert with_gyro is not None and without is not None
    assert np.linalg.norm(with_gyro.measurement.v_world) < 0.02 * apparent      # < 0.8 m/s of 39 m/s
    assert np.linalg.norm(with_gyro.measurement.v_world) < 0.3
    assert np.linalg.norm(without.measurement.v_world) > 0.7 * apparent
    # body pitch (nose down) at yaw 0.7: the false velocity lies along the heading axis
    heading = np.array([np.cos(0.7), np.sin(0.7)])
    v_false = without.measurement.v_world
    assert abs(v_false @ heading) > 0.95 * np.linalg.norm(v_false)


def test_gyro_body_rotation_convention(tex, K):
    """d_R_gyro from the body rotation (as an IMU integrates it) via body_to_cam_rotation."""
    rng = np.random.default_rng(3)
    wRb0 = Rotation.from_euler("ZYX", [0.2, 0.01, -0.02]).as_matrix()
    b0Rb1 = Rotation.from_rotvec([0.01, -0.015, 0.03]).as_matrix()   # 0.34 rad/s body rates
    wRb1 = wRb0 @ b0Rb1
    v = np.array([5.0, 7.0])
    poses = [(0.0, wRb0 @ NADIR_BODY_R_CAM, np.zeros(2), 180.0), (0.1, wRb1 @ NADIR_BODY_R_CAM, 0.1 * v, 180.0)]
    r = fly(FlowVelocity(FlowConfig(), K), tex, K, poses, rng, gyro=[None, body_to_cam_rotation(b0Rb1)])[1]
    assert np.linalg.norm(r.measurement.v_world - v) < 0.02 * np.linalg.norm(v)
    # the transposed (wrong-way) rotation gives a clearly wrong answer or a rejection
    bad = fly(FlowVelocity(FlowConfig(), K), tex, K, poses, rng, gyro=[None, body_to_cam_rotation(b0Rb1).T])[1]
    assert bad is None or np.linalg.norm(bad.measurement.v_world - v) > 0.5 * np.linalg.norm(v)


def test_mid_interval_stamp(tex, K):
    poses = trajectory(2, (6.0, 2.0), 120.0)
    r = fly(FlowVelocity(FlowConfig(stamp=VelocityStamp.MID_INTERVAL), K), tex, K, poses,
            np.random.default_rng(4))[1]
    assert r.measurement.t == pytest.approx(0.05) and r.dt == pytest.approx(0.1)


def test_confidence_drops_as_overlap_shrinks(tex, K):
    """Larger motion per frame: more corners leave the view, forward-backward confidence falls.

    LK is seeded with a velocity prior 10 % off (as the estimator would supply).
    """
    h = 150.0
    gsd = h / K[0, 0]
    R = nadir_attitude(np.pi / 2)   # image top = north
    c_fb, conf = [], []
    for shift_px in (4.0, 60.0, 130.0):
        v = np.array([0.0, shift_px * gsd / 0.1])
        poses = [(k * 0.1, R, v * k * 0.1, h) for k in range(2)]
        fl = FlowVelocity(FlowConfig(), K)
        r = fly(fl, tex, K, poses, np.random.default_rng(5), v_prior=0.9 * v + np.array([0.5, 0.0]))[1]
        assert r is not None, (shift_px, fl.last_reason, fl.last_detail)
        assert np.linalg.norm(r.measurement.v_world - v) < 0.02 * np.linalg.norm(v)
        c_fb.append(r.c_fb)
        conf.append(r.confidence)
    assert c_fb[0] > c_fb[1] > c_fb[2]
    assert conf[0] > conf[1] > conf[2]
    assert c_fb[0] == pytest.approx(1.0) and c_fb[2] < 0.5


def test_textureless_and_noise_frames_give_none(tex, K):
    rng = np.random.default_rng(6)
    R = nadir_attitude(0.3)
    I3 = np.eye(3)
    flat = np.full(SIZE[::-1], 120, np.uint8)
    textured = render(tex, K, SIZE, R, np.zeros(2), 150.0, noise_sigma=2.0, rng=rng)
    sequences = {
        "constant": [flat, flat, flat],
        "noise": [rng.integers(0, 256, SIZE[::-1]).astype(np.uint8) for _ in range(3)],
        "fog": [np.clip(128 + rng.normal(0, 3, SIZE[::-1]), 0, 255).astype(np.uint8) for _ in range(3)],
        "textured then constant": [textured, flat],
    }
    for name, frames in sequences.items():
        fl = FlowVelocity(FlowConfig(), K)
        for k, img in enumerate(frames):
            assert fl.process(0.1 * k, img, R, 150.0, I3) is None, name
            if k == 0:
                assert fl.last_reason is RejectReason.FIRST_FRAME
            else:
                assert fl.last_reason in FAILS, (name, fl.last_reason)


def test_bad_inputs(tex, K):
    rng = np.random.default_rng(7)
    R = nadir_attitude(0.3)
    img = render(tex, K, SIZE, R, np.zeros(2), 150.0, noise_sigma=2.0, rng=rng)
    fl = FlowVelocity(FlowConfig(), K)
    assert fl.process(0.0, img, R, -5.0, None) is None and fl.last_reason is RejectReason.BAD_INPUT
    assert fl.process(0.0, img, R, 150.0, None) is None and fl.last_reason is RejectReason.FIRST_FRAME
    assert fl.process(0.1, img, R, 150.0, None) is None and fl.last_reason is RejectReason.BAD_INPUT
    assert fl.process(0.2, img, R, 150.0, 2 * np.eye(3)) is None and fl.last_reason is RejectReason.BAD_INPUT
    r = fl.process(0.3, img, R, 150.0, np.eye(3))   # the same frame again: zero flow
    assert r is not None and np.linalg.norm(r.measurement.v_world) < 0.05
    assert fl.process(0.3, img, R, 150.0, np.eye(3)) is None and fl.last_reason is RejectReason.TIME_GAP
    assert fl.process(5.0, img, R, 150.0, np.eye(3)) is None and fl.last_reason is RejectReason.TIME_GAP
    with pytest.raises(ValueError, match="uint8"):
        fl.process(0.4, img[..., None], R, 150.0, np.eye(3))
    with pytest.raises(ValueError, match="stamp"):
        FlowConfig(stamp="mid")


def test_climb_with_tilted_camera_and_baro_consistency(tex, K):
    R = nadir_attitude(0.9, np.radians(8.0), 0.0)
    v = np.array([10.0, -5.0])
    poses = [(0.0, R, np.zeros(2), 120.0), (0.1, R, 0.1 * v, 124.0)]
    r = fly(FlowVelocity(FlowConfig(), K), tex, K, poses, np.random.default_rng(8))[1]
    assert np.linalg.norm(r.measurement.v_world - v) < 0.02 * np.linalg.norm(v)
    assert abs(r.scale_ratio - 1.0) < 0.005
    fl = FlowVelocity(FlowConfig(), K)
    rng = np.random.default_rng(8)
    fl.process(0.0, render(tex, K, SIZE, R, np.zeros(2), 120.0, noise_sigma=2.0, rng=rng), R, 120.0, None)
    img = render(tex, K, SIZE, R, 0.1 * v, 124.0, noise_sigma=2.0, rng=rng)
    assert fl.process(0.1, img, R, 124.0 * 1.15, np.eye(3)) is None
    assert fl.last_reason is RejectReason.DEGENERATE_MODEL and "scale" in fl.last_detail


def test_frames_from_the_project_renderer_with_distortion(tex, K):
    """Frames drawn by vgnav.vision.render.render_ground (per-pixel ray casting, radtan lens)."""
    from satloc_synth import render_with_project_renderer
    dist = (-0.1, 0.02, 0.0005, -0.0008)
    rng = np.random.default_rng(10)
    v = np.array([-7.0, 11.0])
    poses = trajectory(3, v, 220.0, climb=-1.5)
    fl = FlowVelocity(FlowConfig(), K, np.array(dist))
    R_prev, res = None, []
    for t, R, c, h in poses:
        img = render_with_project_renderer(tex, K, SIZE, R, c, h, dist, 2.0, rng)
        res.append(fl.process(t, img, R, h, None if R_prev is None else relative_rotation(R_prev, R)))
        R_prev = R
    for k in (1, 2):
        assert np.linalg.norm(res[k].measurement.v_world - v) < 0.02 * np.linalg.norm(v)
