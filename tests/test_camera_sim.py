"""Simulated camera: config checks, sensor model, determinism, and the flight-directory round trip."""

import math

import cv2
import numpy as np
import pytest

from vgnav.errors import VgnavError
from vgnav.flight import CameraData, CameraInfo
from vgnav.io.flight_reader import read_flight
from vgnav.io.flight_writer import write_flight
from vgnav.sim import Scenario, SimConfig, default_sensors, simulate
from vgnav.sim.camera_sim import (
    UNRENDERED_IMAGE_DIR, CameraGenerator, CameraSimConfig, apply_sensor, exposure_gains,
    frame_rng, parse_resolution, render_frame,
)
from vgnav.sim.landing_scene import LandingSceneConfig, LandingSceneFactory
from vgnav.sim.simulate import CAMERA_SENSOR_ID
from vgnav.trajectory import rotation_from_wxyz
from vgnav.vision.camera import PinholeCamera, forward_body_T_cam
from vgnav.vision.frames import DiskFrames, FrameSource

SMALL_SCENE = LandingSceneConfig(coarse_size=600.0, coarse_gsd=1.0, fine_size=90.0, fine_gsd=0.08,
                                 n_buildings=4, n_far_vehicles=6, n_tracks=4, n_cracks=50)
CAM = dict(rate_hz=5.0, resolution=(160, 90))


def _generator(night=False, **cam):
    scene = LandingSceneConfig(**{**SMALL_SCENE.__dict__, "night": night})
    return CameraGenerator(LandingSceneFactory(scene), CameraSimConfig(**{**CAM, **cam}))


@pytest.fixture(scope="module")
def sim():
    gen = _generator()
    flight = simulate(SimConfig(Scenario.LANDING, seed=4, duration=2.0),
                      sensors=default_sensors() + (gen,))
    return gen, flight


# --------------------------------------------------------------------------- configuration


@pytest.mark.parametrize("kwargs,match", [
    (dict(rate_hz=0.0), "rate_hz"), (dict(rate_hz=-5.0), "rate_hz"), (dict(rate_hz=float("nan")), "rate_hz"),
    (dict(resolution=(0, 10)), "resolution"), (dict(resolution=(10.5, 10)), "resolution"),
    (dict(resolution=(640,)), "resolution"), (dict(fov_h_deg=180.0), "fov_h_deg"),
    (dict(fov_v_deg=0.0), "fov_v_deg"), (dict(vignetting=1.0), "vignetting"),
    (dict(noise_sigma=-1.0), "noise_sigma"), (dict(body_T_cam=np.diag([2.0, 1, 1, 1])), "body_T_cam"),
    (dict(far=0.5), "far"), (dict(dist=(0.1, 0.0)), "dist"), (dict(png_compression=12), "png_compression"),
])
def test_bad_config_rejected(kwargs, match):
    with pytest.raises(VgnavError, match=match):
        CameraSimConfig(**kwargs)


def test_parse_resolution():
    assert parse_resolution("4096x2160") == (4096, 2160)
    assert parse_resolution("1024X540") == (1024, 540)
    for bad in ("1024", "axb", "0x10", "10x10x3"):
        with pytest.raises(VgnavError, match="resolution"):
            parse_resolution(bad)


def test_camera_matches_paper_fov():
    cam = CameraSimConfig(resolution=(4096, 2160)).camera()
    assert 2 * math.degrees(math.atan((cam.width / 2) / cam.fx)) == pytest.approx(84.0)
    assert 2 * math.degrees(math.atan((cam.height / 2) / cam.fy)) == pytest.approx(44.3)


# --------------------------------------------------------------------------- sensor model


def test_exposure_drift_statistics():
    cfg = CameraSimConfig(exposure_jitter=0.1, exposure_tau_s=2.0, exposure_step_rate_hz=0.0)
    g = exposure_gains(200_000, 30.0, cfg, np.random.default_rng(1))
    x = np.log(g)
    assert x.std() == pytest.approx(0.1, rel=0.05)
    lag = 30   # 1 s: correlation exp(-1 / 2)
    assert np.corrcoef(x[:-lag], x[lag:])[0, 1] == pytest.approx(math.exp(-0.5), abs=0.03)
    steps = exposure_gains(3000, 30.0, CameraSimConfig(exposure_jitter=0.0, exposure_step_rate_hz=0.5,
                                                       exposure_step=0.3), np.random.default_rng(2))
    jumps = np.abs(np.diff(np.log(steps))) > 0.01
    assert 20 < jumps.sum() < 80          # ~ 0.5 Hz * 100 s
    assert np.all(exposure_gains(50, 30.0, CameraSimConfig(exposure_jitter=0.0, exposure_step_rate_hz=0.0),
                                 np.random.default_rng(3)) == 1.0)


def test_sensor_gain_vignetting_and_noise():
    cam = PinholeCamera.from_fov(101, 61, 60.0)
    flat = np.full((61, 101, 3), 100, np.uint8)
    quiet = CameraSimConfig(noise_sigma=0.0, shot_noise=0.0, vignetting=0.3)
    out = apply_sensor(flat, 1.5, quiet, np.random.default_rng(0), cam)
    assert out.shape == (61, 101) and out.dtype == np.uint8
    assert out[30, 50] == 150                           # centre: gain only
    assert out[0, 0] == round(150 * 0.7)                # corner: 1 - vignetting
    assert apply_sensor(flat, 3.0, quiet, np.random.default_rng(0), cam)[30, 50] == 255   # clipped
    noisy = CameraSimConfig(noise_sigma=2.0, shot_noise=0.1, vignetting=0.0)
    big = np.full((400, 400, 3), 100, np.uint8)
    x = apply_sensor(big, 1.0, noisy, np.random.default_rng(1), PinholeCamera.from_fov(400, 400, 60.0))
    assert x.astype(float).var() == pytest.approx(4.0 + 0.1 * 100 + 1 / 12, rel=0.05)
    colour = apply_sensor(flat, 1.0, CameraSimConfig(color=True), np.random.default_rng(0), cam)
    assert colour.shape == (61, 101, 3)


def test_frame_rng_is_the_documented_seed_sequence():
    a = frame_rng(7, 12).standard_normal(5)
    b = np.random.default_rng(np.random.SeedSequence([7, CAMERA_SENSOR_ID, 12])).standard_normal(5)
    assert np.array_equal(a, b)


# --------------------------------------------------------------------------- generator


def test_generate_plans_frames_on_the_truth(sim):
    gen, flight = sim
    cam = flight.cam0
    assert isinstance(cam, CameraData) and cam.image_dir == UNRENDERED_IMAGE_DIR
    period = round(1e9 / CAM["rate_hz"])
    np.testing.assert_array_equal(cam.stamps_ns, flight.t0_ns + period * np.arange(11))
    assert cam.filenames[3] == f"{cam.stamps_ns[3]}.png"
    assert cam.info.resolution == CAM["resolution"] and cam.info.rate_hz == CAM["rate_hz"]
    np.testing.assert_allclose(cam.info.body_T_cam, forward_body_T_cam())
    # Camera poses = ground truth (IMU stamps include the frame stamps) @ body_T_cam.
    frames = gen.frames(flight)
    gt = flight.groundtruth
    for i, s in enumerate(cam.stamps_ns):
        k = int(np.flatnonzero(gt.stamps_ns == s)[0])
        T = np.eye(4)
        T[:3, :3] = rotation_from_wxyz(gt.q_wxyz[k]).as_matrix()
        T[:3, 3] = gt.p[k]
        np.testing.assert_allclose(frames.world_T_cam(i), T @ forward_body_T_cam(), atol=1e-9)


def test_same_seed_same_frame_other_seed_differs(sim):
    gen, flight = sim
    plan, scene = gen._plan_for(flight)
    a = render_frame(scene, plan, gen.cfg, 3)
    b = render_frame(scene, plan, gen.cfg, 3)
    assert np.array_equal(a, b)
    other = type(plan)(**{**plan.__dict__, "seed": plan.seed + 1})
    c = render_frame(scene, other, gen.cfg, 3)
    assert not np.array_equal(a, c)
    assert np.abs(a.astype(int) - c.astype(int)).mean() < 6   # only the noise differs


def test_other_seed_other_scene_and_exposure():
    flights = []
    for seed in (1, 2):
        gen = _generator()
        simulate(SimConfig(Scenario.LANDING, seed=seed, duration=1.0), sensors=default_sensors() + (gen,))
        flights.append(gen._last)
    (p1, s1), (p2, s2) = flights
    assert not np.array_equal(s1.layers[1].image, s2.layers[1].image)
    assert not np.array_equal(p1.gains, p2.gains)
    np.testing.assert_array_equal(p1.world_T_cam, p2.world_T_cam)


def test_write_read_round_trip_equals_rendered_frames(sim, tmp_path):
    gen, flight = sim
    out = write_flight(flight, tmp_path / "f", image_writer=gen.image_writer(flight, workers=2))
    back = read_flight(out)
    assert back.cam0.filenames == flight.cam0.filenames
    np.testing.assert_array_equal(back.cam0.stamps_ns, flight.cam0.stamps_ns)
    assert back.cam0.info.intrinsics == pytest.approx(flight.cam0.info.intrinsics)
    disk, mem = DiskFrames(back.cam0), gen.frames(back)
    assert isinstance(disk, FrameSource) and isinstance(mem, FrameSource)
    assert len(disk) == len(mem) == 11
    assert cv2.imread(str(disk.image_path(0)), cv2.IMREAD_UNCHANGED).ndim == 2   # mono8 on disk
    for i in range(len(disk)):
        assert np.array_equal(disk.gray(i), mem.gray(i))
    assert np.array_equal(disk.color(5), mem.color(5)) and disk.color(5).shape == (90, 160, 3)
    np.testing.assert_allclose(disk.body_T_cam, mem.body_T_cam)
    assert disk.camera == mem.camera
    # A fresh generator (another process, say) re-renders the same frames from the flight alone.
    again = _generator().frames(back)
    assert np.array_equal(again.gray(7), disk.gray(7))
    # ... but not with another camera configuration.
    with pytest.raises(VgnavError, match="does not match"):
        _generator(resolution=(80, 45)).frames(back)


def test_night_flight_frames_show_lights(tmp_path):
    gen = _generator(night=True, resolution=(320, 180), rate_hz=2.0)
    flight = simulate(SimConfig(Scenario.LANDING, seed=9, duration=1.0), sensors=default_sensors() + (gen,))
    img = gen.frames(flight).gray(0)
    assert np.median(img) < 20                     # dark ground and sky
    assert (img > 200).sum() >= 3                  # lights, far away but at least a few px each


def test_disk_frames_errors_name_the_file(sim, tmp_path):
    _, flight = sim
    d = tmp_path / "data"
    d.mkdir()
    info = CameraInfo(resolution=(40, 30), intrinsics=(30.0, 30.0, 19.5, 14.5), rate_hz=5.0)
    cam = CameraData(stamps_ns=np.array([1, 2, 3], np.int64), filenames=("a.png", "b.png", "c.png"),
                     image_dir=d, info=info)
    cv2.imwrite(str(d / "a.png"), np.zeros((30, 40), np.uint8))
    cv2.imwrite(str(d / "b.png"), np.zeros((31, 40), np.uint8))
    (d / "c.png").write_bytes(b"not a png")
    frames = DiskFrames(cam)
    assert frames.gray(0).shape == (30, 40)
    with pytest.raises(VgnavError, match=r"b\.png.*40x31.*40x30"):
        frames.gray(1)
    with pytest.raises(VgnavError, match=r"c\.png.*not a readable image"):
        frames.gray(2)
    with pytest.raises(VgnavError, match=r"cam0 frames not rendered"):
        DiskFrames(flight.cam0).gray(0)


def test_description_round_trip():
    from vgnav.sim.camera_sim import camera_from_description, landing_camera

    gen = landing_camera(rate_hz=12.0, resolution=(320, 168), night=True)
    d = gen.describe()
    assert d == {"rate_hz": 12.0, "resolution": [320, 168], "fov_deg": [84.0, 44.3], "color": False,
                 "night": True}
    again = camera_from_description(d)
    assert again.describe() == d and again.cfg.camera() == gen.cfg.camera()
    with pytest.raises(VgnavError, match="camera description"):
        camera_from_description({"rate_hz": 10.0})
