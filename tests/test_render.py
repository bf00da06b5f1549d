"""Ground-plane rendering: ground points appear where the camera model projects them."""

import math

import numpy as np
import pytest

from vgnav.errors import VgnavError
from vgnav.vision.camera import PinholeCamera, forward_body_T_cam, nadir_body_T_cam
from vgnav.vision.render import GroundTexture, ground_intersection, project_world, render_ground


def _pose(p, yaw=0.0, body_T_cam=None, pitch=0.0):
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry
    T[:3, 3] = p
    return T @ (nadir_body_T_cam() if body_T_cam is None else body_T_cam)


def _dot_texture(gsd=0.1, size=400, dot=(200, 120)):
    img = np.full((size, size, 3), 40, np.uint8)
    c, r = dot
    img[r - 3:r + 4, c - 3:c + 4] = 255  # a 0.7 m bright square centred on pixel (c, r)
    return GroundTexture(img, east0=-size * gsd / 2, north0=size * gsd / 2, gsd=gsd, height=2.0)


def _centroid(gray):
    m = gray > 128
    v, u = np.nonzero(m)
    return np.array([u.mean(), v.mean()])


@pytest.mark.parametrize("dist", [(0, 0, 0, 0), (-0.2, 0.05, 1e-3, -1e-3)])
def test_rendered_dot_at_projected_position(dist):
    tex = _dot_texture()
    cam = PinholeCamera.from_fov(320, 240, 70.0, dist=dist)
    wTc = _pose([1.0, -2.0, 30.0], yaw=0.4, pitch=0.1)
    img = render_ground([tex], cam, wTc)
    e = tex.east0 + 200.5 * tex.gsd
    n = tex.north0 - 120.5 * tex.gsd
    uv, ok = project_world(cam, wTc, np.array([[e, n, tex.height]]))
    assert ok[0]
    np.testing.assert_allclose(_centroid(img[..., 0]), uv[0], atol=0.15)


def test_forward_camera_sky_above_horizon_and_ground_below():
    tex = _dot_texture()
    cam = PinholeCamera.from_fov(200, 100, 84.0, 44.3)
    wTc = _pose([0.0, 0.0, 50.0], body_T_cam=forward_body_T_cam())
    img = render_ground([tex], cam, wTc, sky_bgr=(250, 0, 0), background_bgr=(0, 250, 0))
    assert tuple(img[0, 100]) [0] > 180 and img[0, 100][1] == 0          # top row: sky
    assert tuple(img[-1, 100]) == (0, 250, 0)                              # bottom: ground outside texture
    # Horizon row: rays with zero world-up component (camera pitched 5 deg down).
    v_h = cam.cy - cam.fy * math.tan(math.radians(5.0))
    assert img[int(v_h) - 2, 100][1] == 0 and img[int(v_h) + 5, 100][1] == 250  # 2.3 deg down: 1.2 km < far


def test_later_layer_paints_over_earlier_and_far_plane_culls():
    coarse = GroundTexture(np.full((10, 10, 3), 50, np.uint8), -500, 500, 100.0)
    fine = GroundTexture(np.full((20, 20, 3), 200, np.uint8), -10, 10, 1.0)
    cam = PinholeCamera.from_fov(64, 48, 60.0, far=100.0)
    wTc = _pose([0.0, 0.0, 40.0])
    img = render_ground([coarse, fine], cam, wTc)
    assert img[24, 32, 0] == 200 and img[0, 0, 0] == 50
    far = render_ground([coarse], cam, _pose([0.0, 0.0, 150.0]), sky_bgr=(1, 2, 3))
    assert (far == (1, 2, 3)).all()


def test_no_aliasing_far_away():
    # A 1-px checkerboard seen from far: mip-mapping renders mid-grey, not a random pattern.
    tex_img = ((np.indices((512, 512)).sum(axis=0) % 2) * 255).astype(np.uint8)
    tex = GroundTexture(tex_img, -25.6, 25.6, 0.1)
    cam = PinholeCamera.from_fov(64, 64, 30.0)
    img = render_ground([tex], cam, _pose([0.0, 0.0, 400.0]))
    centre = img[24:40, 24:40, 0].astype(float)
    assert abs(centre.mean() - 127.5) < 20 and centre.std() < 20


def test_ground_intersection_inverts_projection():
    cam = PinholeCamera.from_fov(320, 240, 70.0, dist=(-0.1, 0.01, 0, 0))
    wTc = _pose([5.0, 3.0, 80.0], yaw=1.0, pitch=0.05)
    pts = np.array([[10.0, 4.0, 1.0], [-3.0, 12.0, 1.0]])
    uv, ok = project_world(cam, wTc, pts)
    assert ok.all()
    np.testing.assert_allclose(ground_intersection(cam, wTc, uv, height=1.0), pts, atol=1e-6)


def test_bad_texture_rejected():
    with pytest.raises(VgnavError):
        GroundTexture(np.zeros((4, 4), np.float32), 0, 0, 1.0)
    with pytest.raises(VgnavError):
        GroundTexture(np.zeros((4, 4), np.uint8), 0, 0, 0.0)


@pytest.mark.parametrize("altitude", [60.0, 240.0])  # mip levels ~1 and ~3
def test_mip_levels_keep_the_texture_registered(altitude):
    # A bright 16x16-texel square seen from far enough that a reduced level is used:
    # its rendered centroid must stay where the camera model projects its centre.
    img = np.full((512, 512, 3), 30, np.uint8)
    img[248:264, 248:264] = 255
    tex = GroundTexture(img, -25.6, 25.6, 0.1)
    cam = PinholeCamera.from_fov(320, 320, 40.0)
    wTc = _pose([0.3, -0.2, altitude])
    out = render_ground([tex], cam, wTc).astype(float)[..., 0] - 30.0
    v, u = np.mgrid[0:320, 0:320]
    w = np.clip(out, 0, None)
    centroid = np.array([(u * w).sum() / w.sum(), (v * w).sum() / w.sum()])
    uv, ok = project_world(cam, wTc, np.array([[0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(centroid, uv[0], atol=0.1)
