"""Nadir ground-plane geometry (vgnav.satloc.nadir) against closed-form projection."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from satloc_synth import camera_matrix, nadir_attitude
from vgnav.satloc import nadir as N

DIST = np.array([-0.12, 0.03, 0.001, -0.0015])


def project_closed_form(X_world: np.ndarray, world_R_cam: np.ndarray, c_world: np.ndarray,
                        K: np.ndarray) -> np.ndarray:
    """Pinhole projection without distortion: uv = K (R^T (X - c)) / z."""
    x = (X_world - c_world) @ world_R_cam  # rows: cam_R_world (X - c)
    uv1 = (x / x[:, 2:3]) @ K.T
    return uv1[:, :2]


def random_view(rng: np.random.Generator):
    R = nadir_attitude(rng.uniform(-np.pi, np.pi), rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15))
    c = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(100, 300)])
    return R, c


def ground_points_in_view(rng, K, R, c, n=50):
    """Ground points (U = 0) seen through random interior pixels (closed-form ray cast)."""
    uv = rng.uniform([20, 20], [620, 460], (n, 2))
    rays = np.column_stack([uv, np.ones(n)]) @ np.linalg.inv(K).T @ R.T
    lam = -c[2] / rays[:, 2]
    return c + lam[:, None] * rays


def test_nadir_mounting_axes():
    bRc = N.NADIR_BODY_R_CAM
    np.testing.assert_allclose(bRc[:, 2], [0, 0, -1])   # optical axis = body down
    np.testing.assert_allclose(bRc[:, 0], [0, -1, 0])   # image x = body right (-y)
    np.testing.assert_allclose(-bRc[:, 1], [1, 0, 0])   # image top = body forward
    assert np.isclose(np.linalg.det(bRc), 1.0)
    # level flight heading north (yaw 90 deg): image x points East, image top North
    R = nadir_attitude(np.pi / 2)
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [0, -1, 0], [0, 1, 0], atol=1e-12)


def test_pixel_to_ground_matches_closed_form_projection():
    rng = np.random.default_rng(11)
    K = camera_matrix()
    for _ in range(5):
        R, c = random_view(rng)
        X = ground_points_in_view(rng, K, R, c)
        uv = project_closed_form(X, R, c, K)
        g, ok = N.pixel_to_ground(uv, K, None, R, c[2])
        assert ok.all()
        np.testing.assert_allclose(g + c[:2], X[:, :2], atol=1e-6)


def test_pixel_to_ground_with_distortion_matches_opencv_projection():
    rng = np.random.default_rng(12)
    K = camera_matrix()
    R, c = random_view(rng)
    X = ground_points_in_view(rng, K, R, c)
    rvec, _ = cv2.Rodrigues(R.T)
    uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, -R.T @ c, K, DIST)
    g, ok = N.pixel_to_ground(uv.reshape(-1, 2), K, DIST, R, c[2])
    assert ok.all()
    np.testing.assert_allclose(g + c[:2], X[:, :2], atol=2e-3)   # 2 mm at 100-300 m
    np.testing.assert_allclose(N.distort_project((X - c) @ R, K, DIST), uv.reshape(-1, 2), atol=1e-9)


def test_ground_homography_matches_projection():
    rng = np.random.default_rng(13)
    K = camera_matrix()
    R, c = random_view(rng)
    X = ground_points_in_view(rng, K, R, c)
    H = N.ground_to_image_homography(K, R, c[:2], c[2])
    q = np.column_stack([X[:, :2], np.ones(len(X))]) @ H.T
    np.testing.assert_allclose(q[:, :2] / q[:, 2:3], project_closed_form(X, R, c, K), atol=1e-7)


def test_vnadir_round_trip_and_horizon():
    rng = np.random.default_rng(14)
    R, _ = random_view(rng)
    xn = rng.uniform(-0.5, 0.5, (30, 2))
    m, ok = N.normalized_to_vnadir(xn, R)
    assert ok.all()
    rays, ok2 = N.vnadir_to_normalized(m, R)
    assert ok2.all()
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:3], xn, atol=1e-12)
    # a camera looking at the horizon: rays above it do not reach the ground
    R_h = nadir_attitude(0.0, np.radians(85.0), 0.0)
    _, ok_h = N.normalized_to_vnadir(np.array([[0.0, -0.5], [0.0, 0.5]]), R_h)
    assert ok_h.tolist() == [False, True] or ok_h.tolist() == [True, False]
    assert N.vnadir_to_ground(np.array([[0.1, 0.2]]), 100.0).tolist() == [[10.0, -20.0]]
    np.testing.assert_allclose(N.ground_to_vnadir(N.vnadir_to_ground(m, 150.0), 150.0), m)


def test_predict_pixels_matches_projection_after_motion():
    rng = np.random.default_rng(15)
    K = camera_matrix()
    R1, c1 = random_view(rng)
    R2 = R1 @ Rotation.from_rotvec(rng.normal(0, 0.02, 3)).as_matrix()
    d = np.array([3.0, -2.0, 1.5])
    c2 = c1 + d
    X = ground_points_in_view(rng, K, R1, c1)
    uv1 = project_closed_form(X, R1, c1, K)
    uv2 = project_closed_form(X, R2, c2, K)
    pred = N.predict_pixels(uv1, K, None, R1, R2, c1[2], c2[2], d[:2])
    np.testing.assert_allclose(pred, uv2, atol=1e-3)   # float32 output


def test_relative_rotations_and_lever_arm():
    rng = np.random.default_rng(16)
    wRb1 = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    b1Rb2 = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()
    wRb2 = wRb1 @ b1Rb2
    bRc = N.NADIR_BODY_R_CAM
    wRc1, wRc2 = wRb1 @ bRc, wRb2 @ bRc
    np.testing.assert_allclose(N.body_to_cam_rotation(b1Rb2), N.relative_rotation(wRc1, wRc2), atol=1e-12)
    r = np.array([0.1, -0.05, -0.3])
    p1, p2 = rng.normal(0, 10, 3), rng.normal(0, 10, 3)
    cam1, cam2 = p1 + wRb1 @ r, p2 + wRb2 @ r
    shift = N.lever_arm_shift(wRc1, wRc2, bRc, r)
    np.testing.assert_allclose((cam2 - cam1) - shift, p2 - p1, atol=1e-12)


def test_grid_occupancy():
    pts = np.array([[1, 1], [2, 2], [639, 479], [330, 250], [-5, 10]], float)
    assert N.grid_occupancy(pts, 640, 480, 4) == pytest.approx(3 / 16)
    assert N.grid_occupancy(np.zeros((0, 2)), 640, 480, 4) == 0.0


def test_patch_similarity_closed_form():
    rng = np.random.default_rng(17)
    img = rng.integers(0, 200, (60, 60)).astype(np.uint8)
    brighter = (img + 20).astype(np.uint8)
    p = np.array([[20.0, 25.0], [40.0, 30.0]])
    ssd, ncc = N.patch_similarity(img, p, brighter, p, 9)
    np.testing.assert_allclose(ssd, (20 / 255) ** 2, rtol=1e-5)
    np.testing.assert_allclose(ncc, 1.0, atol=1e-5)
    flat = np.full_like(img, 90)
    assert np.all(N.patch_similarity(img, p, flat, p, 9)[1] == 0.0)


def test_track_forward_backward_recovers_subpixel_shift():
    from satloc_synth import random_texture
    tex = random_texture(np.random.default_rng(18), size_px=700).image[50:530, 30:670]
    shift = np.array([3.4, -2.7])
    moved = cv2.warpAffine(tex, np.array([[1, 0, shift[0]], [0, 1, shift[1]]]), (640, 480),
                           flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    pts = cv2.goodFeaturesToTrack(tex, 200, 0.01, 10).reshape(-1, 2)
    pts = pts[(pts[:, 0] > 20) & (pts[:, 0] < 620) & (pts[:, 1] > 20) & (pts[:, 1] < 460)]
    p2, fb, ok = N.track_forward_backward(tex, moved, pts, None, 21, 2)
    assert ok.mean() > 0.9
    good = ok & (fb < 0.5)
    np.testing.assert_allclose(np.median(p2[good] - pts[good], axis=0), shift, atol=0.03)
    assert np.median(fb[good]) < 0.05


def test_agrees_with_vgnav_vision_camera_and_renderer_geometry():
    """Second, independent implementation: vgnav.vision (PinholeCamera.unproject, ground_intersection)."""
    from vgnav.vision.camera import PinholeCamera, nadir_body_T_cam
    from vgnav.vision.render import ground_intersection
    np.testing.assert_allclose(N.NADIR_BODY_R_CAM, nadir_body_T_cam()[:3, :3], atol=1e-15)
    rng = np.random.default_rng(19)
    K = camera_matrix()
    cam = PinholeCamera(640, 480, K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(DIST))
    R, c = random_view(rng)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c
    uv = rng.uniform([0, 0], [639, 479], (40, 2))
    X = ground_intersection(cam, T, uv, 0.0)
    g, ok = N.pixel_to_ground(uv, K, DIST, R, c[2])
    assert ok.all()
    np.testing.assert_allclose(g + c[:2], X[:, :2], atol=2e-3)


def test_synthetic_renderer_matches_project_renderer():
    """The tests' homography renderer and vgnav.vision.render.render_ground draw the same frame."""
    from satloc_synth import random_texture, render, render_with_project_renderer
    tex = random_texture(np.random.default_rng(20), size_px=1600, gsd=0.2)
    K = camera_matrix()
    R = nadir_attitude(0.6, 0.05, -0.03)
    a = render(tex, K, (640, 480), R, np.array([4.0, -3.0]), 150.0).astype(float)
    b = render_with_project_renderer(tex, K, (640, 480), R, np.array([4.0, -3.0]), 150.0).astype(float)
    assert np.mean(np.abs(a - b)) < 3.0          # different resampling (mip levels), same geometry
    # a 1-pixel shift of one of them is much worse: the geometry agrees to well under a pixel
    assert np.mean(np.abs(a[:, 1:] - b[:, :-1])) > 2 * np.mean(np.abs(a - b))
