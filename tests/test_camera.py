"""Pinhole camera: closed-form projections, Jacobians by finite differences, mounts."""

import math

import numpy as np
import pytest

from vgnav.errors import VgnavError
from vgnav.flight import CameraInfo
from vgnav.vision.camera import PinholeCamera, forward_body_T_cam, nadir_body_T_cam

DIST = (-0.28, 0.07, 2e-4, -1.5e-4)


def test_from_fov_closed_form():
    cam = PinholeCamera.from_fov(4096, 2160, 84.0, 44.3)
    assert cam.fx == pytest.approx(2048 / math.tan(math.radians(42)))
    assert cam.fy == pytest.approx(1080 / math.tan(math.radians(22.15)))
    # A point on the horizontal FOV edge projects to the image border.
    uv = cam.project(np.array([[math.tan(math.radians(42)), 0.0, 1.0]]))
    assert uv[0, 0] == pytest.approx(cam.cx + 2048)


def test_project_pinhole_closed_form():
    cam = PinholeCamera(640, 480, 500.0, 510.0, 320.0, 240.0)
    uv = cam.project(np.array([[1.0, -2.0, 10.0]]))
    np.testing.assert_allclose(uv, [[320 + 50, 240 - 102]])


def test_distortion_matches_opencv():
    import cv2
    cam = PinholeCamera(752, 480, 458.654, 457.296, 367.215, 248.375, DIST)
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-0.6, 0.6, 50), rng.uniform(-0.4, 0.4, 50), np.ones(50)]) * 3.0
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
    np.testing.assert_allclose(cam.project(p), ref.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("dist", [(0, 0, 0, 0), DIST])
def test_unproject_roundtrip(dist):
    cam = PinholeCamera(752, 480, 458.654, 457.296, 367.215, 248.375, dist)
    rng = np.random.default_rng(2)
    uv = np.column_stack([rng.uniform(0, 751, 100), rng.uniform(0, 479, 100)])
    rays = cam.unproject(uv)
    np.testing.assert_allclose(rays[:, 2], 1.0)
    np.testing.assert_allclose(cam.project(rays * 7.0), uv, atol=1e-7)


@pytest.mark.parametrize("dist", [(0, 0, 0, 0), DIST])
def test_project_jacobian_finite_difference(dist):
    cam = PinholeCamera(752, 480, 458.654, 457.296, 367.215, 248.375, dist)
    p = np.array([[0.3, -0.2, 2.0], [-1.0, 0.5, 4.0]])
    J = cam.project_jacobian(p)
    eps = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        num = (cam.project(p + d) - cam.project(p - d)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, k], num, rtol=1e-6, atol=1e-4)


def test_distort_jacobian_finite_difference():
    cam = PinholeCamera(752, 480, 458.0, 457.0, 367.0, 248.0, DIST)
    x = np.array([[0.3, -0.2], [-0.5, 0.4]])
    J = cam.distort_jacobian(x)
    eps = 1e-7
    for k in range(2):
        d = np.zeros(2)
        d[k] = eps
        num = (cam.distort(x + d) - cam.distort(x - d)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, k], num, atol=1e-7)


def test_in_view_near_far_and_borders():
    cam = PinholeCamera.from_fov(640, 480, 90.0, near=1.0, far=100.0)
    p = np.array([[0, 0, 0.5], [0, 0, 50], [0, 0, 150], [0, 0, -5], [60, 0, 50], [0, 20, 50], [0, 40, 50]], float)
    assert cam.in_view(p).tolist() == [False, True, False, False, False, True, False]


def test_info_roundtrip():
    cam = PinholeCamera(752, 480, 458.6, 457.3, 367.2, 248.4, DIST)
    info = cam.to_info(20.0, np.eye(4))
    assert isinstance(info, CameraInfo)
    assert PinholeCamera.from_info(info) == cam


def test_scaled_keeps_rays():
    cam = PinholeCamera.from_fov(4096, 2160, 84.0, 44.3)
    small = cam.scaled(0.25)
    assert (small.width, small.height) == (1024, 540)
    p = np.array([[3.0, 1.0, 20.0]])
    np.testing.assert_allclose((small.project(p) + 0.5) * 4 - 0.5, cam.project(p), atol=1e-9)


def test_bad_camera_rejected():
    with pytest.raises(VgnavError):
        PinholeCamera(640, 480, -1.0, 500.0, 320, 240)
    with pytest.raises(VgnavError):
        PinholeCamera(640, 480, 500.0, 500.0, 320, 240, near=10.0, far=5.0)
    with pytest.raises(VgnavError):
        PinholeCamera.from_fov(640, 480, 190.0)


def test_forward_mount_alta8():
    T = forward_body_T_cam()
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # Optical axis: forward, 5 deg below the body x axis; image right = body right (-y).
    np.testing.assert_allclose(R[:, 2], [math.cos(math.radians(5)), 0, -math.sin(math.radians(5))], atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0, 0, -0.43])


def test_nadir_mount():
    R = nadir_body_T_cam()[:3, :3]
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R[:, 1], [-1, 0, 0], atol=1e-12)  # image down = body backward
    assert np.linalg.det(R) == pytest.approx(1.0)
