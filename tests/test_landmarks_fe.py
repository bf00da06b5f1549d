"""Landmark front-end: prediction, culling, windowed detection and gated optimal matching.

Truth is independent of the front-end: frames are synthesised here (a speckled
ground texture with painted squares rendered exactly by ``render_ground``, and
anti-aliased discs drawn at the projections of known points), so every landmark's
true pixel is known from the camera model.
"""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from vgnav.errors import VgnavError
from vgnav.vision.camera import PinholeCamera
from vgnav.vision.landmarks_fe import (Detector, FrameMatches, LandmarkFrontend, LandmarkFrontendConfig,
                                       consensus_shift, match_gated)
from vgnav.vision.render import GroundTexture, render_ground

ORANGE = (0, 110, 255)   # BGR: darker than the lakebed in grey
WHITE = (250, 250, 250)


# -- scene helpers ----------------------------------------------------------------------------

def _look_at(C, target):
    """world_T_cam of a camera at C looking at target (OpenCV axes, image x to the right)."""
    C = np.asarray(C, float)
    z = np.asarray(target, float) - C
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = C
    return T


def _nadir(C):
    """Camera at C looking straight down, image x = east, image y = south."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = C
    return T


def _perturb(T, yaw_deg, dp):
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    out = T.copy()
    out[:3, :3] = Rz @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + np.asarray(dp, float)
    return out


def _truth(cam, T, pts):
    """Exact pixels and depths of world points (camera model applied directly)."""
    p_cam = (np.asarray(pts, float) - T[:3, 3]) @ T[:3, :3]
    return cam.project(p_cam), p_cam[:, 2]


def _disc(img, uv, r, colour):
    """Anti-aliased disc of radius r [px] centred exactly at uv (pixel-centre convention)."""
    h, w = img.shape[:2]
    u, v = uv
    x0, x1 = max(0, int(u - r - 2)), min(w, int(u + r + 3))
    y0, y1 = max(0, int(v - r - 2)), min(h, int(v + r + 3))
    yy, xx = np.mgrid[y0:y1, x0:x1]
    cov = np.clip(r + 0.5 - np.hypot(xx - u, yy - v), 0.0, 1.0)
    if img.ndim == 3:
        cov = cov[..., None]
    patch = img[y0:y1, x0:x1].astype(float)
    img[y0:y1, x0:x1] = np.rint(patch * (1 - cov) + np.asarray(colour, float) * cov).astype(np.uint8)


def _fill_en(tex_img, east0, north0, gsd, e0, n0, e1, n1, val):
    """Paint the texels whose centres lie in [e0, e1) x (n0, n1]: edges at exact ENU coordinates."""
    c0, c1 = round((e0 - east0) / gsd), round((e1 - east0) / gsd)
    r0, r1 = round((north0 - n1) / gsd), round((north0 - n0) / gsd)
    tex_img[r0:r1, c0:c1] = val


CAM = PinholeCamera.from_fov(1024, 540, 84.0)
POSE = _look_at([2.0, -70.0, 35.0], [0.0, 5.0, 0.0])
SQUARE = (-20.0, 4.0, -12.0, 12.0)       # painted marking: its corners are landmarks
CONES = np.array([[0, 0, 0], [5, 2, 0], [-4, -3, 0], [8, -6, 0], [15, 5, 0], [-8, 20, 0], [3, 25, 0.0]])


@pytest.fixture(scope="module")
def day():
    """A daytime frame: speckled lakebed, clutter, orange/white cones, a painted square."""
    rng = np.random.default_rng(11)
    # 0.2 m texels: at ~80 m every landmark is rendered from the full-resolution texture level.
    half, gsd = 60.0, 0.2
    n = int(2 * half / gsd)
    tex = cv2.GaussianBlur(rng.normal(180.0, 16.0, (n, n)).astype(np.float32), (0, 0), 0.8)
    tex = np.clip(tex, 0, 255).astype(np.uint8)
    _fill_en(tex, -half, half, gsd, -24.0, 0.0, -8.0, 16.0, 176)       # a concrete pad
    _fill_en(tex, -half, half, gsd, *SQUARE, 245)
    _fill_en(tex, -half, half, gsd, 22.0, 12.0, 26.0, 16.0, 250)      # clutter: a bright square
    _fill_en(tex, -half, half, gsd, -30.0, -12.0, 30.0, -11.6, 90)    # clutter: a dark line
    bgr = render_ground([GroundTexture(tex, -half, half, gsd)], CAM, POSE)
    corners = np.array([[SQUARE[0], SQUARE[1], 0], [SQUARE[2], SQUARE[1], 0],
                        [SQUARE[2], SQUARE[3], 0], [SQUARE[0], SQUARE[3], 0.0]])
    pts = np.vstack([CONES, corners])
    names = [f"CONE_{i}" for i in range(len(CONES))] + ["SQ_SW", "SQ_SE", "SQ_NE", "SQ_NW"]
    uv, depth = _truth(CAM, POSE, pts)
    for i in range(len(CONES)):
        _disc(bgr, uv[i], max(1.5, 0.25 * CAM.fx / depth[i]), ORANGE if i % 2 == 0 else WHITE)
    # Clutter rocks: dark blobs in some windows but outside every gate (>= 14 px from any landmark).
    rocks = uv[[0, 4]] + np.array([[14.5, 0.0], [0.0, -15.0]])
    for r in rocks:
        _disc(bgr, r, 2.0, (60, 60, 60))
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    return gray, names, pts, uv, rocks


def _visible_truth(cam, T, pts, margin=0.0):
    uv, z = _truth(cam, T, pts)
    ok = (z >= cam.near) & (z <= cam.far)
    with np.errstate(invalid="ignore"):
        ok &= (uv[:, 0] >= -0.5 + margin) & (uv[:, 0] <= cam.width - 0.5 - margin)
        ok &= (uv[:, 1] >= -0.5 + margin) & (uv[:, 1] <= cam.height - 0.5 - margin)
    return set(np.flatnonzero(ok).tolist())


# -- day ------------------------------------------------------------------------------------------

def test_exact_pose_matches_every_visible_landmark_subpixel(day):
    gray, names, pts, uv, rocks = day
    fm = LandmarkFrontend().process(gray, CAM, POSE, names, pts)
    assert isinstance(fm, FrameMatches)
    assert set(fm.visible.tolist()) == _visible_truth(CAM, POSE, pts) == set(range(len(pts)))
    assert sorted(fm.index.tolist()) == list(range(len(pts)))          # cones (blobs) and corners
    err = np.linalg.norm(fm.uv_detected - uv[fm.index], axis=1)
    assert err.max() < 0.5, dict(zip(fm.names, err.round(3)))
    assert fm.names == tuple(names[i] for i in fm.index)
    np.testing.assert_allclose(fm.points_enu, pts[fm.index])
    np.testing.assert_allclose(fm.uv_predicted, uv[fm.index], atol=1e-9)
    assert fm.n_detections >= fm.n_matched == len(pts)
    assert fm.timings.total_s > 0 and fm.timings.detect_s > 0
    # The clutter rocks lie in windows, outside the gates: detected, not matched.
    assert np.linalg.norm(fm.detections[:, None, :] - rocks[None], axis=2).min(axis=0).max() < 0.5
    assert np.linalg.norm(fm.uv_detected[:, None, :] - rocks[None], axis=2).min() > 10.0


def test_perturbed_pose_still_matches_correct_landmarks(day):
    gray, names, pts, uv, rocks = day
    T = _perturb(POSE, 0.3, [-0.3, 0.3, 0.3])              # the filter's pose is off
    fm = LandmarkFrontend().process(gray, CAM, T, names, pts)
    shift = np.linalg.norm(fm.uv_visible - uv[fm.visible], axis=1)
    assert shift.min() > 3.0 and shift.max() < 8.0           # predictions a few px off, inside the gate
    assert sorted(fm.index.tolist()) == list(range(len(pts)))
    err = np.linalg.norm(fm.uv_detected - uv[fm.index], axis=1)
    assert err.max() < 0.5, dict(zip(fm.names, err.round(3)))
    # Clutter rocks are detected where a window covers them, and never matched.
    d_rock = np.linalg.norm(fm.detections[:, None, :] - rocks[None], axis=2).min(axis=0)
    x0, y0, x1, y1 = fm.windows.T
    covered = [np.any((x0 <= u) & (u < x1) & (y0 <= v) & (v < y1)) for u, v in rocks]
    assert any(covered) and np.all((d_rock < 0.5) == covered)
    assert np.linalg.norm(fm.uv_detected[:, None, :] - rocks[None], axis=2).min() > 10.0


def test_day_detector_without_blob_centres_finds_the_corners(day):
    gray, names, pts, uv, _ = day
    fm = LandmarkFrontend(LandmarkFrontendConfig(blob_centres=False)).process(gray, CAM, POSE, names, pts)
    corners = [i for i, n in enumerate(names) if n.startswith("SQ_")]
    got = dict(zip(fm.index.tolist(), fm.uv_detected))
    for i in corners:
        assert np.linalg.norm(got[i] - uv[i]) < 0.5


# -- gating and assignment ----------------------------------------------------------------------------

def _flat_frame(cam, value=128, noise=2.0, seed=0):
    rng = np.random.default_rng(seed)
    return np.clip(rng.normal(value, noise, (cam.height, cam.width)), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("width", [1024, 2048])
def test_detection_just_outside_the_gate_is_pruned(width):
    cam = PinholeCamera.from_fov(width, width // 2, 70.0)
    T = _nadir([0.0, 0.0, 40.0])
    pts = np.array([[-3.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    uv, _ = _truth(cam, T, pts)
    cfg = LandmarkFrontendConfig(blob_size_m=0.3)
    gate = cfg.gate_for(width)
    assert gate == pytest.approx(cfg.gate_px * width / 1024)
    img = _flat_frame(cam)
    r = 0.15 * cam.fx / 40.0
    _disc(img, uv[0] + [gate - 1.0, 0.0], r, 250)            # just inside
    _disc(img, uv[1] + [0.0, gate + 1.0], r, 250)            # just outside
    fm = LandmarkFrontend(cfg).process(img, cam, T, ["IN", "OUT"], pts)
    assert fm.gate_px == pytest.approx(gate)
    assert fm.names == ("IN",)
    np.testing.assert_allclose(fm.uv_detected[0], uv[0] + [gate - 1.0, 0.0], atol=0.2)
    assert fm.n_detections == 2                               # the outside one was found, then pruned
    assert np.linalg.norm(fm.detections - (uv[1] + [0.0, gate + 1.0]), axis=1).min() < 0.2


def test_match_gated_pure_cases():
    i, j = match_gated(np.array([[0.0, 0.0]]), np.array([[12.0 + 1e-6, 0.0]]), 12.0)
    assert i.size == j.size == 0
    i, j = match_gated(np.array([[0.0, 0.0]]), np.array([[0.0, 12.0 - 1e-6]]), 12.0)
    assert i.tolist() == [0] and j.tolist() == [0]
    # Greedy nearest pair first would take B-a (1.5 px) and leave A with b (6.5 px).
    P = np.array([[0.0, 0.0], [4.0, 0.0]])
    D = np.array([[6.5, 0.0], [2.5, 0.0]])          # b, a
    i, j = match_gated(P, D, 8.0)
    assert dict(zip(i.tolist(), j.tolist())) == {0: 1, 1: 0}
    assert match_gated(np.zeros((0, 2)), D, 8.0)[0].size == 0
    assert match_gated(P, np.zeros((0, 2)), 8.0)[0].size == 0


def test_assignment_is_optimal_where_greedy_nearest_neighbour_fails():
    cam = CAM
    T = _nadir([0.0, 0.0, 50.0])
    gsd_img = 50.0 / cam.fx                                    # ground metres per pixel
    pts = np.array([[0.0, 0.0, 0.0], [8 * gsd_img, 0.0, 0.0]])  # predictions 8 px apart
    uv, _ = _truth(cam, T, pts)
    true_uv = uv + [5.0, 0.0]                                  # the real image is shifted by 5 px
    img = _flat_frame(cam)
    for p in true_uv:
        _disc(img, p, 2.0, 250)
    cfg = LandmarkFrontendConfig(blob_size_m=4.0 * gsd_img)
    fm = LandmarkFrontend(cfg).process(img, cam, T, ["A", "B"], pts)
    assert fm.n_detections == 2
    # Greedy nearest-neighbour on the same predictions and detections would be wrong:
    d = np.linalg.norm(fm.uv_visible[:, None, :] - fm.detections[None], axis=2)
    assert np.argmin(d[0]) == np.argmin(d[1])                  # both landmarks want the same detection
    a, b = np.unravel_index(np.argmin(d), d.shape)
    assert a == 1 and d[0, 1 - b] > fm.gate_px                 # closest pair first leaves A unmatched
    assert fm.names == ("A", "B")
    np.testing.assert_allclose(fm.uv_detected, true_uv, atol=0.2)


def test_consensus_shift_keeps_clutter_from_stealing_matches():
    cam = CAM
    T = _nadir([0.0, 0.0, 50.0])
    g = 50.0 / cam.fx
    pts = np.array([[0, 0, 0], [40 * g, 5 * g, 0], [-35 * g, 20 * g, 0], [10 * g, -30 * g, 0],
                    [-20 * g, -25 * g, 0.0]])
    uv, _ = _truth(cam, T, pts)
    offset = np.array([8.0, -3.0])                 # the pose error moves every landmark alike
    img = _flat_frame(cam)
    for p in uv + offset:
        _disc(img, p, 2.0, 250)
    clutter = uv[[0, 2]] + [3.0, 0.0]              # nearer to two predictions than their landmarks
    for p in clutter:
        _disc(img, p, 2.0, 40)
    names = [f"L{i}" for i in range(len(pts))]
    base = LandmarkFrontendConfig(blob_size_m=4.0 * g)
    plain = LandmarkFrontend(base).process(img, cam, T, names, pts)
    assert np.allclose(plain.image_shift_px, 0.0)
    stolen = {int(i) for i, d in zip(plain.index, plain.uv_detected)
              if np.linalg.norm(d - (uv[i] + offset)) > 1.0}
    assert stolen == {0, 2}                        # the paper's matching takes the clutter
    fm = LandmarkFrontend(replace(base, shift_consensus=True)).process(img, cam, T, names, pts)
    np.testing.assert_allclose(fm.image_shift_px, offset, atol=0.3)
    assert sorted(fm.index.tolist()) == list(range(len(pts)))
    np.testing.assert_allclose(fm.uv_detected, uv[fm.index] + offset, atol=0.2)
    # Pure function: support counts the agreeing landmarks; no pairs, no shift.
    shift, n = consensus_shift(uv, np.vstack([uv + offset, clutter]), 12.0, 3.0)
    assert n == len(pts) and np.allclose(shift, offset)
    assert consensus_shift(uv, np.zeros((0, 2)), 12.0, 3.0)[1] == 0


def test_large_close_blobs_are_located_subpixel():
    # Close range: blobs ~9 px in radius, found by the reduced-resolution DoG path.
    cam = CAM
    T = _nadir([0.0, 0.0, 12.0])
    pts = np.array([[-5.1, 2.2, 0], [-2.3, -1.7, 0], [0.37, 0.81, 0], [2.9, -2.4, 0], [5.3, 1.9, 0.0]])
    uv, z = _truth(cam, T, pts)
    size_m = 0.4
    img = _flat_frame(cam, noise=3.0)
    for p, d in zip(uv, z):
        _disc(img, p, 0.5 * size_m * cam.fx / d, 60)
    fm = LandmarkFrontend(LandmarkFrontendConfig(blob_size_m=size_m)).process(img, cam, T, list("ABCDE"), pts)
    assert sorted(fm.index.tolist()) == list(range(5))
    assert np.linalg.norm(fm.uv_detected - uv[fm.index], axis=1).max() < 0.15
    assert fm.n_detections == 5                    # no Harris points left on the rims


# -- culling, windows, empty frames -------------------------------------------------------------------

def test_culled_landmarks_are_never_predicted():
    cam = PinholeCamera.from_fov(640, 480, 70.0, far=120.0)
    T = _nadir([0.0, 0.0, 50.0])
    pts = np.array([
        [2.0, 3.0, 0.0],           # in view
        [-5.0, -4.0, 0.0],         # in view
        [3.0, -2.0, 80.0],         # 30 m above the camera: behind it
        [-1.0, 1.0, -100.0],       # 150 m below the camera: beyond the far plane
        [60.0, 0.0, 0.0],          # far outside the image to the east
        [0.0, 0.0, 50.5],          # 0.5 m in front of the camera: before the near plane
    ])
    img = _flat_frame(cam)
    uv, z = _truth(cam, T, pts)
    for p in uv[[0, 1, 3]]:
        _disc(img, p, 3.0, 250)
    # The point behind the camera has a mirrored "projection" inside the image: put a disc there.
    mirrored = cam.project(-((pts[2] - T[:3, 3]) @ T[:3, :3])[None])[0]
    assert 0 < mirrored[0] < cam.width and 0 < mirrored[1] < cam.height
    _disc(img, mirrored, 3.0, 250)
    fm = LandmarkFrontend().process(img, cam, T, [f"L{i}" for i in range(6)], pts)
    assert set(fm.visible.tolist()) == _visible_truth(cam, T, pts) == {0, 1}
    assert sorted(fm.index.tolist()) == [0, 1]
    assert fm.windows.shape[0] == 2
    assert np.isfinite(fm.uv_visible).all() and fm.depth_visible == pytest.approx(z[[0, 1]])


def test_cull_margin_insets_the_image_bounds():
    cam = PinholeCamera.from_fov(640, 480, 70.0)
    T = _nadir([0.0, 0.0, 50.0])
    # A landmark 4 px inside the right image border.
    p_cam = np.array([[(cam.width - 0.5 - 4.0 - cam.cx) / cam.fx * 50.0, 0.0, 50.0]])
    pts = p_cam @ T[:3, :3].T + T[:3, 3]
    img = _flat_frame(cam)
    assert LandmarkFrontend().process(img, cam, T, ["E"], pts).n_visible == 1
    fm = LandmarkFrontend(LandmarkFrontendConfig(cull_margin_px=6.0)).process(img, cam, T, ["E"], pts)
    assert fm.n_visible == 0


def test_overlapping_windows_do_not_double_count():
    cam = CAM
    T = _nadir([0.0, 0.0, 50.0])
    g = 50.0 / cam.fx
    pts = np.array([[0.0, 0.0, 0.0], [14 * g, 6 * g, 0.0], [28 * g, 0.0, 0.0]])  # windows overlap in a chain
    uv, _ = _truth(cam, T, pts)
    img = _flat_frame(cam)
    features = np.vstack([uv, [uv[0] + [7.0, 3.0]], [uv[2] + [-7.0, -3.0]]])   # two extras in the overlaps
    for p in features:
        _disc(img, p, 1.8, 250)
    fm = LandmarkFrontend(LandmarkFrontendConfig(blob_size_m=3.6 * g)).process(img, cam, T, ["A", "B", "C"], pts)
    assert fm.windows.shape[0] == 1                          # merged into one search rectangle
    assert fm.n_detections == len(features)                  # each feature exactly once
    d = np.linalg.norm(fm.detections[:, None, :] - features[None], axis=2)
    assert np.all(d.min(axis=0) < 0.2) and np.all(d.min(axis=1) < 0.2)
    assert fm.names == ("A", "B", "C")


def test_no_landmark_in_view_gives_an_empty_result():
    cam = PinholeCamera.from_fov(320, 240, 60.0)
    img = _flat_frame(cam)
    up = _look_at([0.0, 0.0, 10.0], [0.0, 100.0, 60.0])      # looking at the sky, landmarks behind
    pts = np.array([[0.0, -20.0, 0.0], [5.0, -30.0, 0.0]])
    for names, p in ((["A", "B"], pts), ([], np.zeros((0, 3)))):
        fm = LandmarkFrontend().process(img, cam, up, names, p)
        assert fm.n_visible == fm.n_matched == fm.n_detections == 0
        assert fm.uv_detected.shape == (0, 2) and fm.detections.shape == (0, 2) and fm.names == ()
        assert fm.windows.shape == (0, 4)


# -- night ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("detector,size_m", [(Detector.BLOBS, 0.5), (Detector.HOUGH, 1.0)])
def test_night_lights_with_distractors(detector, size_m):
    rng = np.random.default_rng(5)
    img = np.clip(rng.normal(14.0, 3.0, (CAM.height, CAM.width)), 0, 255).astype(np.uint8)
    pts = np.vstack([CONES, [[-16.0, 4.0, 0.0], [-12.0, 12.0, 0.0]]])
    uv, depth = _truth(CAM, POSE, pts)
    for p, z in zip(uv, depth):
        _disc(img, p, max(1.5, 0.5 * size_m * CAM.fx / z), 250)
    # Distractor lights: two inside windows but outside the gate, two far from everything.
    distract = np.vstack([uv[1] + [0.0, 14.5], uv[5] + [-15.0, 0.0], [[80.0, 60.0], [900.0, 480.0]]])
    for p in distract:
        _disc(img, p, 3.0, 230)
    cfg = LandmarkFrontendConfig(detector=detector, blob_size_m=size_m)
    T = _perturb(POSE, -0.3, [0.3, 0.4, -0.2])
    fm = LandmarkFrontend(cfg).process(img, CAM, T, [f"L{i}" for i in range(len(pts))], pts)
    assert sorted(fm.index.tolist()) == list(range(len(pts)))
    err = np.linalg.norm(fm.uv_detected - uv[fm.index], axis=1)
    assert err.max() < 0.5, err.round(3)
    assert fm.n_detections == len(pts) + 2                    # the two in-window distractors, once each
    assert np.linalg.norm(fm.uv_detected[:, None] - distract[None], axis=2).min() > 10.0


# -- bad input ------------------------------------------------------------------------------------------

def test_bad_input_is_reported():
    fe = LandmarkFrontend()
    cam = PinholeCamera.from_fov(320, 240, 60.0)
    T = _nadir([0.0, 0.0, 30.0])
    img = _flat_frame(cam)
    pts = np.zeros((2, 3))
    with pytest.raises(VgnavError, match="320x240"):
        fe.process(img[:, :300], cam, T, ["A", "B"], pts)
    with pytest.raises(VgnavError, match="uint8"):
        fe.process(np.dstack([img] * 3), cam, T, ["A", "B"], pts)
    with pytest.raises(VgnavError, match="one row per name"):
        fe.process(img, cam, T, ["A"], pts)
    with pytest.raises(VgnavError, match="finite"):
        fe.process(img, cam, T, ["A", "B"], np.array([[0, 0, 0], [np.nan, 0, 0]]))
    with pytest.raises(VgnavError, match="window_px"):
        LandmarkFrontendConfig(gate_px=20.0, window_px=30.0)
    with pytest.raises(VgnavError, match="gate_px"):
        LandmarkFrontendConfig(gate_px=-1.0)
    with pytest.raises(VgnavError, match="Detector"):
        LandmarkFrontendConfig(detector="harris")


def test_landmarks_that_merge_into_one_blob_are_not_matched():
    # Two cones 1.5 px apart merge into one blob whose centre lies between them: matching
    # either one to it would be a ~0.75 px bias the pose solver cannot see. They are
    # unresolved (closer than min_separation blob diameters) and left out; the others match.
    cam = CAM
    T = _nadir([0.0, 0.0, 50.0])
    g = 50.0 / cam.fx                               # metres per pixel on the ground
    pts = np.array([[0, 0, 0], [1.5 * g, 0, 0], [40 * g, 5 * g, 0], [-35 * g, 20 * g, 0],
                    [10 * g, -30 * g, 0.0]])
    uv, z = _truth(cam, T, pts)
    img = _flat_frame(cam)
    for p in uv:
        _disc(img, p, 1.5, 250)
    names = [f"L{i}" for i in range(len(pts))]
    size_m = 3.0 * g                                # 3 px blobs: the pair is 0.5 diameters apart
    fm = LandmarkFrontend(LandmarkFrontendConfig(blob_size_m=size_m)).process(img, cam, T, names, pts)
    assert sorted(fm.index.tolist()) == [2, 3, 4]
    assert fm.n_visible == 5
    np.testing.assert_allclose(fm.uv_detected, uv[fm.index], atol=0.2)
    # The check off (the paper's matching): one of the pair takes the merged blob, off by ~0.75 px.
    off = LandmarkFrontend(LandmarkFrontendConfig(blob_size_m=size_m, min_separation=0.0)).process(
        img, cam, T, names, pts)
    pair = [k for k, i in enumerate(off.index) if i in (0, 1)]
    assert len(pair) == 1
    assert np.linalg.norm(off.uv_detected[pair[0]] - uv[off.index[pair[0]]]) > 0.5
    # Pure function: separation in diameters, at least the smallest DoG blob.
    from vgnav.vision.landmark_matching import resolved_mask
    f = cam.fx                                      # 3 px blobs at 50 m: size 3 * 50 / f m
    m = resolved_mask(np.array([[0.0, 0.0], [4.4, 0.0], [20.0, 0.0]]), np.full(3, 50.0), f, 150.0 / f, 1.5, 2.0)
    assert m.tolist() == [False, False, True]     # 4.4 px < 1.5 * 3 px
    assert resolved_mask(np.array([[0.0, 0.0], [4.6, 0.0]]), np.full(2, 50.0), f, 150.0 / f, 1.5, 2.0).all()
    # the smallest blob counts when the landmark is tiny; the check off resolves everything
    assert not resolved_mask(np.array([[0.0, 0.0], [4.4, 0.0]]), np.full(2, 50.0), f, 1e-3, 1.5, 3.0).any()
    assert resolved_mask(np.array([[0.0, 0.0], [0.1, 0.0]]), np.full(2, 50.0), f, 150.0 / f, 0.0, 2.0).all()
