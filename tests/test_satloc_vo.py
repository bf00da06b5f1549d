"""SatLoc Layer 2 (homography VO) on exactly rendered synthetic nadir frames with known poses."""

import numpy as np
import pytest

from satloc_synth import camera_matrix, nadir_attitude, random_texture, render
from vgnav.estimation.measurements import WorldDisplacement
from vgnav.satloc.nadir import NADIR_BODY_R_CAM, RejectReason
from vgnav.satloc.vo import FeatureType, VisualOdometry, VoConfig

SIZE = (640, 480)
FAILS = {RejectReason.TEXTURELESS, RejectReason.TOO_FEW_TRACKS, RejectReason.DEGENERATE_MODEL,
         RejectReason.LOW_CONFIDENCE}


@pytest.fixture(scope="module")
def tex():
    return random_texture(np.random.default_rng(2024))


@pytest.fixture(scope="module")
def K():
    return camera_matrix(*SIZE, hfov_deg=60.0)


def fly(vo, tex, K, poses, rng, dist=None, noise=2.0, priors=None):
    """Feed frames rendered at poses [(t, world_R_cam, cam_en, height)]; return the results."""
    out = []
    for i, (t, R, c, h) in enumerate(poses):
        img = render(tex, K, SIZE, R, c, h, dist=dist, noise_sigma=noise, rng=rng)
        prior = None if priors is None else priors[i]
        out.append(vo.process(t, img, R, h, prior))
    return out


def trajectory(n, v_en, h0, climb=0.0, yaw0=0.4, yaw_rate=0.15, tilt=0.03, dt=0.1):
    """Poses at 10 Hz: constant horizontal velocity, climb rate, yaw rate, oscillating roll / pitch."""
    poses = []
    for k in range(n):
        t = k * dt
        R = nadir_attitude(yaw0 + yaw_rate * t, tilt * np.sin(3.0 * t + 0.5), tilt * np.cos(2.0 * t))
        poses.append((t, R, np.asarray(v_en, float) * t, h0 + climb * t))
    return poses


@pytest.mark.parametrize("feature", [FeatureType.LK, FeatureType.ORB])
@pytest.mark.parametrize("h0, v_en, climb", [(100.0, (12.0, -5.0), 1.0), (280.0, (-6.0, 15.0), -2.0)])
def test_known_translation_gives_displacement(tex, K, feature, h0, v_en, climb):
    rng = np.random.default_rng(1)
    poses = trajectory(5, v_en, h0, climb)
    vo = VisualOdometry(VoConfig(feature=feature), K)
    res = fly(vo, tex, K, poses, rng)
    assert res[0] is None
    for k in range(1, len(poses)):
        r = res[k]
        assert r is not None, vo.last_detail
        m = r.measurement
        assert isinstance(m, WorldDisplacement) and m.axes == (0, 1)
        assert m.t_from == pytest.approx(poses[k - 1][0]) and m.t_to == pytest.approx(poses[k][0])
        truth = poses[k][2] - poses[k - 1][2]
        err = np.linalg.norm(m.d_world - truth)
        assert err < 0.02 * np.linalg.norm(truth), (m.d_world, truth)
        assert err < 3 * r.sigma_m
        assert r.confidence > 0.8 and r.grid_share > 0.8
        assert abs(r.scale_ratio - 1) < 0.01 and abs(r.rotation_deg) < 0.3
        assert r.pts_from.shape == r.pts_to.shape == (r.n_inliers, 2)


def test_distortion_is_handled(tex, K):
    dist = np.array([-0.15, 0.04, 0.001, -0.001])
    rng = np.random.default_rng(2)
    poses = trajectory(3, (10.0, 4.0), 150.0)
    res = fly(VisualOdometry(VoConfig(), K, dist), tex, K, poses, rng, dist=dist)
    res_ignored = fly(VisualOdometry(VoConfig(), K, None), tex, K, poses, rng, dist=dist)
    truth = poses[2][2] - poses[1][2]
    assert np.linalg.norm(res[2].measurement.d_world - truth) < 0.02 * np.linalg.norm(truth)
    # ignoring the distortion is measurably worse (or rejected as implausible)
    r = res_ignored[2]
    assert r is None or np.linalg.norm(r.measurement.d_world - truth) > 2 * np.linalg.norm(
        res[2].measurement.d_world - truth)


def test_pixel_homography_maps_frame1_to_frame2(tex, K):
    rng = np.random.default_rng(3)
    poses = trajectory(2, (8.0, 3.0), 150.0)
    r = fly(VisualOdometry(VoConfig(), K), tex, K, poses, rng)[1]
    q = np.column_stack([r.pts_from, np.ones(len(r.pts_from))]) @ r.homography_px.T
    assert np.median(np.linalg.norm(q[:, :2] / q[:, 2:3] - r.pts_to, axis=1)) < 0.2


@pytest.mark.parametrize("feature", [FeatureType.LK, FeatureType.ORB])
def test_confidence_drops_as_overlap_shrinks(tex, K, feature):
    """Same start frame, growing displacement (overlap ~95 %, 65 %, 40 % along the image height)."""
    h = 150.0
    footprint_n = h * 480 / K[1, 1]   # along-track ground extent [m] (image top = north at yaw 90 deg)
    R = nadir_attitude(np.pi / 2)
    confs, shares, sigmas = [], [], []
    for frac in (0.05, 0.35, 0.6):
        rng = np.random.default_rng(4)
        d = np.array([2.0, frac * footprint_n])
        vo = VisualOdometry(VoConfig(feature=feature), K)
        poses = [(0.0, R, np.zeros(2), h), (0.1, R, d, h)]
        r = fly(vo, tex, K, poses, rng, priors=[None, d + np.array([1.0, -1.5])])[1]
        assert r is not None, (frac, vo.last_reason, vo.last_detail)
        assert np.linalg.norm(r.measurement.d_world - d) < 0.02 * np.linalg.norm(d)
        confs.append(r.confidence)
        shares.append(r.grid_share)
        sigmas.append(r.sigma_m)
    assert shares[0] > shares[1] > shares[2]
    assert confs[0] > confs[1] > confs[2]
    assert confs[0] > 0.9 and confs[2] < 0.6 and shares[2] < 0.6
    assert sigmas[2] > 1.5 * sigmas[0]


@pytest.mark.parametrize("feature", [FeatureType.LK, FeatureType.ORB])
def test_textureless_and_noise_frames_give_none(tex, K, feature):
    rng = np.random.default_rng(5)
    R = nadir_attitude(0.3)
    flat = np.full(SIZE[::-1], 120, np.uint8)
    textured = render(tex, K, SIZE, R, np.zeros(2), 150.0, noise_sigma=2.0, rng=rng)
    sequences = {
        "constant": [flat, flat, flat],
        "noise": [rng.integers(0, 256, SIZE[::-1]).astype(np.uint8) for _ in range(3)],
        "fog": [np.clip(128 + rng.normal(0, 3, SIZE[::-1]), 0, 255).astype(np.uint8) for _ in range(3)],
        "textured then constant": [textured, flat, flat],
        "constant then textured": [flat, textured],
    }
    for name, frames in sequences.items():
        vo = VisualOdometry(VoConfig(feature=feature), K)
        for k, img in enumerate(frames):
            assert vo.process(0.1 * k, img, R, 150.0) is None, name
            if k == 0:
                assert vo.last_reason is RejectReason.FIRST_FRAME
            else:
                assert vo.last_reason in FAILS, (name, vo.last_reason)
                assert vo.last_detail


def test_wrong_attitude_is_rejected_not_trusted(tex, K):
    """A 6-degree yaw error in the supplied attitude leaves a residual rotation in the homography."""
    rng = np.random.default_rng(6)
    poses = trajectory(2, (10.0, 0.0), 150.0, yaw_rate=0.0)
    vo = VisualOdometry(VoConfig(), K)
    img0 = render(tex, K, SIZE, poses[0][1], poses[0][2], 150.0, noise_sigma=2.0, rng=rng)
    img1 = render(tex, K, SIZE, poses[1][1], poses[1][2], 150.0, noise_sigma=2.0, rng=rng)
    vo.process(0.0, img0, poses[0][1], 150.0)
    c, s = np.cos(np.radians(6.0)), np.sin(np.radians(6.0))
    yaw_error = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])   # about world up
    assert vo.process(0.1, img1, yaw_error @ poses[1][1], 150.0) is None
    assert vo.last_reason is RejectReason.DEGENERATE_MODEL and "rotation" in vo.last_detail


def test_lever_arm_removes_rotation_induced_camera_motion(tex, K):
    """Body hovers and yaws; the camera 0.5 m ahead of the body origin swings around it."""
    rng = np.random.default_rng(7)
    r_cam = np.array([0.5, 0.0, -0.2])
    h_body = 150.0
    poses = []
    for k, yaw in enumerate((0.2, 0.3)):
        R = nadir_attitude(yaw, 0.02, -0.01)
        world_R_body = R @ NADIR_BODY_R_CAM.T
        cam = world_R_body @ r_cam
        poses.append((0.1 * k, R, cam[:2], h_body + cam[2]))
    cfg = VoConfig(cam_in_body=tuple(r_cam))
    r = fly(VisualOdometry(cfg, K), tex, K, poses, rng)[1]
    d_cam_truth = poses[1][2] - poses[0][2]
    assert np.linalg.norm(d_cam_truth) > 0.04
    np.testing.assert_allclose(r.d_cam_world, d_cam_truth, atol=0.01)
    np.testing.assert_allclose(r.measurement.d_world, 0.0, atol=0.01)


def test_bad_inputs(tex, K):
    rng = np.random.default_rng(8)
    R = nadir_attitude(0.3)
    img = render(tex, K, SIZE, R, np.zeros(2), 150.0, noise_sigma=2.0, rng=rng)
    vo = VisualOdometry(VoConfig(), K)
    assert vo.process(0.0, img, R, float("nan")) is None and vo.last_reason is RejectReason.BAD_INPUT
    assert vo.process(0.0, img, 2 * R, 150.0) is None and vo.last_reason is RejectReason.BAD_INPUT
    assert vo.process(1.0, img, R, 150.0) is None and vo.last_reason is RejectReason.FIRST_FRAME
    assert vo.process(0.5, img, R, 150.0) is None and vo.last_reason is RejectReason.TIME_GAP
    assert vo.process(3.0, img, R, 150.0) is None and vo.last_reason is RejectReason.TIME_GAP
    assert vo.process(3.1, img, R, 150.0) is not None   # recovers on the next pair
    with pytest.raises(ValueError, match="uint8"):
        vo.process(3.2, img.astype(np.float32), R, 150.0)
    with pytest.raises(ValueError, match="min_confidence"):
        VoConfig(min_confidence=1.5)
    with pytest.raises(ValueError, match="feature"):
        VoConfig(feature="lk")


def test_check_homography_flags_each_implausibility():
    from vgnav.satloc.vo import check_homography
    cfg, f = VoConfig(), 554.0
    ok = np.array([[1.02, 0, 5.0], [0, 1.02, -3.0], [0, 0, 1]])
    assert check_homography(ok, f, 1.02, cfg)[0] is None
    assert check_homography(2.0 * ok, f, 1.02, cfg)[0] is None              # scale-free
    mirror = np.diag([1.0, -1.0, 1.0])
    th = np.radians(5.0)
    rotated = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    aniso = np.diag([1.1, 0.9, 1.0])
    persp = np.array([[1, 0, 0], [0, 1, 0], [3e-4, 0, 1.0]])
    cases = {"orientation": mirror, "rotation": rotated, "anisotropy": aniso, "perspective": persp,
             "scale": np.diag([1.2, 1.2, 1.0]), "no homography": np.full((3, 3), np.nan)}
    for word, Hm in cases.items():
        problem = check_homography(Hm, f, 1.0, cfg)[0]
        assert problem is not None and word in problem, (word, problem)


@pytest.mark.parametrize("feature", [FeatureType.LK, FeatureType.ORB])
def test_climb_with_tilted_camera_and_baro_consistency(tex, K, feature):
    """Climb 4 m between frames with the camera pitched 8 deg: the zoom must not leak into d."""
    R = nadir_attitude(0.9, np.radians(8.0), 0.0)
    d = np.array([1.0, -0.5])
    poses = [(0.0, R, np.zeros(2), 120.0), (0.1, R, d, 124.0)]
    r = fly(VisualOdometry(VoConfig(feature=feature), K), tex, K, poses, np.random.default_rng(9))[1]
    assert np.linalg.norm(r.measurement.d_world - d) < 0.03   # the zoom alone moves the view centre ~0.6 m
    assert abs(r.scale_ratio - 1.0) < 0.005
    # a baro height 15 % off disagrees with the homography's zoom: rejected
    vo = VisualOdometry(VoConfig(feature=feature), K)
    rng = np.random.default_rng(9)
    vo.process(0.0, render(tex, K, SIZE, R, np.zeros(2), 120.0, noise_sigma=2.0, rng=rng), R, 120.0)
    img = render(tex, K, SIZE, R, d, 124.0, noise_sigma=2.0, rng=rng)
    assert vo.process(0.1, img, R, 124.0 * 1.15) is None
    assert vo.last_reason is RejectReason.DEGENERATE_MODEL and "scale" in vo.last_detail


def test_frames_from_the_project_renderer_with_distortion(tex, K):
    """Frames drawn by vgnav.vision.render.render_ground (per-pixel ray casting, radtan lens)."""
    from satloc_synth import render_with_project_renderer
    dist = (-0.1, 0.02, 0.0005, -0.0008)
    rng = np.random.default_rng(10)
    poses = trajectory(3, (9.0, -4.0), 160.0, climb=1.0)
    vo = VisualOdometry(VoConfig(), K, np.array(dist))
    res = [vo.process(t, render_with_project_renderer(tex, K, SIZE, R, c, h, dist, 2.0, rng), R, h)
           for t, R, c, h in poses]
    for k in (1, 2):
        truth = poses[k][2] - poses[k - 1][2]
        assert np.linalg.norm(res[k].measurement.d_world - truth) < 0.02 * np.linalg.norm(truth)
