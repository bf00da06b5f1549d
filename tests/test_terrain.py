"""Procedural survey terrain: painted where the layout says, textured, repetitive where meant to be."""

import math

import cv2
import numpy as np
import pytest

from vgnav.errors import VgnavError
from vgnav.sim.terrain import (
    PA, LandCover, Surface, SurveyTerrainFactory, TerrainConfig, TerrainScene, build_terrain, paint,
    paint_bands, path_extent, view_radius,
)
from vgnav.vision.camera import PinholeCamera, nadir_body_T_cam
from vgnav.vision.render import ground_intersection, project_world

# Small blocks so that a small extent holds every district type (each appears once first).
SMALL = TerrainConfig(block_size=(140.0, 200.0), field_size=(50.0, 90.0))
VILLAGE = TerrainConfig(block_size=(150.0, 200.0), district_weights=(0, 1, 0, 0, 0, 0, 0, 0), river=False)


@pytest.fixture(scope="module")
def mixed():
    return build_terrain((-350.0, 350.0, -300.0, 300.0), 0.3, np.random.default_rng(11), SMALL)


@pytest.fixture(scope="module")
def village():
    return build_terrain((-160.0, 160.0, -130.0, 130.0), 0.26, np.random.default_rng(5), VILLAGE)


def _world_T_cam(p, yaw=0.0, roll=0.0, pitch=0.0):
    cy, sy, cr, sr, cp, sp = (math.cos(yaw), math.sin(yaw), math.cos(roll), math.sin(roll),
                              math.cos(pitch), math.sin(pitch))
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = p
    return T @ nadir_body_T_cam()


def _pool_mask(img):
    b, g, r = (img[..., k].astype(int) for k in range(3))
    return (b > 170) & (g > 135) & (g < 200) & (r < 120)


def test_pool_centre_in_texture_and_in_rendered_view(village):
    pools = village.spec.pools
    assert len(pools) > 0
    tex = village.texture
    cam = PinholeCamera.from_fov(640, 480, 66.0, dist=(-0.05, 0.01, 0.0, 0.0))
    trees = village.spec.trees
    checked = 0
    for e, n, L, W, ang in pools:
        if np.any(np.hypot(trees[:, 0] - e, trees[:, 1] - n) < trees[:, 2] + 0.5 * math.hypot(L, W) + 1.0):
            continue  # a crown may hide part of it
        # Texture: the pool's pixels are centred on the layout's pool centre.
        c, r = tex.en_to_pixel(np.array(e), np.array(n))
        half = int(1.2 * max(L, W) / tex.gsd)
        r0, c0 = int(r) - half, int(c) - half
        win = _pool_mask(tex.image[max(r0, 0):r0 + 2 * half, max(c0, 0):c0 + 2 * half])
        if r0 < 0 or c0 < 0 or win.sum() == 0:
            continue
        v, u = np.nonzero(win)
        np.testing.assert_allclose([u.mean() + c0, v.mean() + r0], [c, r], atol=0.35)
        # View: the same pool appears where camera.project puts its centre.
        wTc = _world_T_cam([e + 14.0, n - 9.0, 115.0], yaw=0.7, roll=0.03, pitch=-0.04)
        img = village.render(cam, wTc)
        uv, ok = project_world(cam, wTc, np.array([[e, n, 0.0]]))
        assert ok[0]
        half_v = int(1.2 * max(L, W) / (115.0 / cam.fx))
        u0, v0 = int(uv[0, 0]) - half_v, int(uv[0, 1]) - half_v
        m = _pool_mask(img[v0:v0 + 2 * half_v, u0:u0 + 2 * half_v])
        assert m.sum() > 100
        vv, uu = np.nonzero(m)
        np.testing.assert_allclose([uu.mean() + u0, vv.mean() + v0], uv[0], atol=0.6)
        checked += 1
    assert checked >= 2


def test_building_footprints_in_label_raster(village):
    b = village.spec.buildings
    assert len(b) > 10
    inside, outside = [], []
    for e, n, L, W, ang in b[:, :5]:
        R = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
        for su, sv in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            corner = np.array([e, n]) + R @ [su * L / 2, sv * W / 2]
            diag = R @ [su, sv] / math.sqrt(2)
            inside.append(corner - 0.6 * diag)   # 0.6 m inside the corner
            outside.append(corner + 0.6 * diag)  # 0.6 m outside (toward no other building)
    inside, outside = np.array(inside), np.array(outside)
    e0, e1, n0, n1 = village.extent_en
    trees = village.spec.trees
    gap = np.hypot(inside[:, None, 0] - trees[:, 0], inside[:, None, 1] - trees[:, 1]) - trees[:, 2]
    crown = gap.min(axis=1)
    ok = (inside[:, 0] > e0 + 2) & (inside[:, 0] < e1 - 2) & (inside[:, 1] > n0 + 2) & (inside[:, 1] < n1 - 2)
    ok &= crown > 1.5  # no tree crown painted over this corner
    assert ok.sum() > 30
    inside, outside = inside[ok], outside[ok]
    lab_in = village.label_at(inside[:, 0], inside[:, 1])
    lab_out = village.label_at(outside[:, 0], outside[:, 1])
    assert np.mean(lab_in == LandCover.BUILDING) > 0.97
    assert np.mean(lab_out == LandCover.BUILDING) < 0.05


def _grad(img):
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    return np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)) / 8.0


def test_texture_everywhere_except_water(mixed):
    labels = mixed.labels
    grad = _grad(mixed.texture.image)
    present = set(np.unique(labels).tolist())
    expected = {LandCover.WATER, LandCover.CROP, LandCover.GRASS, LandCover.ORCHARD, LandCover.SOLAR,
                LandCover.FOREST, LandCover.TREES, LandCover.BUILDING, LandCover.ROAD, LandCover.SCRUB,
                LandCover.PAVED}
    assert expected <= present, f"missing land covers {expected - present}"
    energy = {}
    for lab in present:
        core = cv2.erode((labels == lab).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        if core.sum() > 500:
            energy[LandCover(lab)] = float(np.mean(grad[core]))
    assert energy[LandCover.WATER] < 0.3, energy
    for lab, value in energy.items():
        if lab is not LandCover.WATER:
            assert value > 1.0, (lab, energy)


def test_solar_farm_and_orchard_are_periodic(mixed):
    """The hard areas repeat: shifting by one period matches, by half a period does not."""
    spec, tex = mixed.spec, mixed.texture
    gray = cv2.cvtColor(tex.image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    for surf, lab in ((Surface.SOLAR, LandCover.SOLAR), (Surface.ORCHARD, LandCover.ORCHARD)):
        pid = int(np.flatnonzero(spec.surface == surf)[0])
        poly = next(pts for p, kind, pts, _ in spec.shapes if p == pid)
        ang = float(spec.params[pid, 0])
        period = float(spec.params[pid, PA if surf is Surface.SOLAR else 2])  # across the rows
        across = np.array([-math.sin(ang), math.cos(ang)])
        h = 60

        def window(e, n):
            c, r = tex.en_to_pixel(np.array(e), np.array(n))
            c, r = int(round(float(c))), int(round(float(r)))
            return slice(r - h, r + h), slice(c - h, c + h)

        def ncc(a, b):
            a, b = a - a.mean(), b - b.mean()
            return float((a * b).sum() / math.sqrt((a * a).sum() * (b * b).sum()))
        # A spot where the window and its shifted copies lie wholly on this farm (no river, track).
        for e, n in poly.min(0) + np.random.default_rng(0).random((400, 2)) * np.ptp(poly, axis=0):
            wins = [window(e + k * across[0], n + k * across[1]) for k in (0.0, period / 2, period)]
            if all(w[0].start >= 0 and w[1].start >= 0 and w[0].stop <= gray.shape[0]
                   and w[1].stop <= gray.shape[1] and np.all(mixed.labels[w] == lab) for w in wins):
                break
        else:
            pytest.fail(f"no clear window on the {surf.name} farm")
        base, half, full = (gray[w] for w in wins)
        assert ncc(base, full) > 0.6, surf
        assert ncc(base, half) < ncc(base, full) - 0.3, surf


def test_same_seed_same_terrain_and_other_seed_differs():
    ext = (-120.0, 120.0, -90.0, 90.0)
    a = build_terrain(ext, 0.4, np.random.default_rng(3), SMALL)
    b = build_terrain(ext, 0.4, np.random.default_rng(3), SMALL)
    c = build_terrain(ext, 0.4, np.random.default_rng(4), SMALL)
    assert np.array_equal(a.texture.image, b.texture.image) and np.array_equal(a.labels, b.labels)
    assert not np.array_equal(a.texture.image, c.texture.image)
    assert a.texture.image.shape == (450, 600, 3)
    assert (a.texture.east0, a.texture.north0, a.gsd) == (-120.0, 90.0, 0.4)


def test_painting_in_bands_matches_one_pass(village):
    """Band borders leave no trace: objects straddling them are culled per band, not cut."""
    spec = village.spec
    one, lab_one = paint(spec, 0.4, np.random.default_rng(9), strip_rows=1000)
    parts = list(paint_bands(spec, 0.4, np.random.default_rng(9), strip_rows=16, band_rows=37))
    assert [r0 for r0, _, _ in parts] == list(range(0, one.shape[0], 37))
    img = np.vstack([im for _, im, _ in parts])
    lab = np.vstack([lb for _, _, lb in parts])
    diff = np.abs(img.astype(int) - one.astype(int)).max(axis=2) > 2
    # Only a pixel of jitter along some long thick-line edges (OpenCV rasterisation), no seam:
    assert np.mean(diff) < 3e-3 and np.mean(lab != lab_one) < 3e-3
    per_row = np.bincount(np.nonzero(diff)[0] % 37, minlength=37)
    assert max(per_row[0], per_row[36]) < 3 * max(per_row.mean(), 1.0)


def test_user_map_scene_renders_the_given_image():
    img = np.full((300, 400, 3), 60, np.uint8)
    img[148:153, 248:253] = 255  # bright square centred on pixel (250, 150)
    scene = TerrainScene.from_map_image(img, east0=-100.0, north0=75.0, gsd=0.5)
    assert scene.labels is None and scene.spec is None
    assert scene.label_at(0.0, 0.0) == LandCover.UNKNOWN
    e, n = -100.0 + 250.5 * 0.5, 75.0 - 150.5 * 0.5
    cam = PinholeCamera.from_fov(320, 240, 60.0)
    wTc = _world_T_cam([e - 5.0, n + 3.0, 60.0], yaw=-1.1)
    view = scene.render(cam, wTc)
    uv, ok = project_world(cam, wTc, np.array([[e, n, 0.0]]))
    v, u = np.nonzero(view[..., 0] > 150)
    assert ok[0] and len(u) > 4
    np.testing.assert_allclose([u.mean(), v.mean()], uv[0], atol=0.3)


def test_view_radius_matches_ray_ground_intersection():
    cam = PinholeCamera.from_fov(640, 480, 70.0)
    h, tilt = 250.0, 8.0
    radius = view_radius(cam, h, tilt)
    # Independent: tilt the camera by `tilt` toward the bottom-right corner and intersect that ray.
    corner = np.array([[cam.width - 0.5, cam.height - 0.5]])
    ray = cam.unproject(corner)[0]
    axis = np.cross([0.0, 0.0, 1.0], ray)
    axis /= np.linalg.norm(axis)
    R_tilt, _ = cv2.Rodrigues(axis * math.radians(tilt))
    wTc = np.eye(4)
    wTc[:3, :3] = nadir_body_T_cam()[:3, :3] @ R_tilt
    wTc[:3, 3] = [0.0, 0.0, h]
    p = ground_intersection(cam, wTc, corner)[0]
    assert radius == pytest.approx(math.hypot(p[0], p[1]), rel=1e-6)
    ext = path_extent(np.array([[0.0, 0.0, 200.0], [100.0, -50.0, 210.0]]), radius)
    assert ext == pytest.approx((-radius, 100.0 + radius, -50.0 - radius, radius))


def test_survey_factory_covers_every_view():
    """Along the survey, every corner ray of the camera (tilted by the trajectory) lands on the texture."""
    from types import SimpleNamespace

    from vgnav.sim.scenarios import Scenario, build_truth
    truth = build_truth(Scenario.SURVEY, 40.0)
    ctx = SimpleNamespace(truth=truth, duration_s=40.0)
    cam = PinholeCamera.from_fov(640, 480, 70.0)
    factory = SurveyTerrainFactory(camera=cam, gsd=1.0, config=SMALL)
    scene = factory(ctx, np.random.default_rng(0))
    e0, e1, n0, n1 = scene.extent_en
    s = truth.sample(np.arange(0.0, 40.0, 1.0))
    corners = np.array([[-0.5, -0.5], [639.5, -0.5], [-0.5, 479.5], [639.5, 479.5]])
    for R, p in zip(s.world_R_body, s.p_W):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        g = ground_intersection(cam, T @ nadir_body_T_cam(), corners)
        assert np.all((g[:, 0] > e0) & (g[:, 0] < e1) & (g[:, 1] > n0) & (g[:, 1] < n1))
    user = TerrainScene.from_map_image(np.zeros((10, 10, 3), np.uint8), 0.0, 0.0, 1.0)
    assert SurveyTerrainFactory(user_map=user)(ctx, np.random.default_rng(0)) is user


@pytest.mark.parametrize("kwargs, match", [
    (dict(extent_en=(10.0, -10.0, 0.0, 5.0)), "east_min < east_max"),
    (dict(extent_en=(0.0, 10.0, 0.0, 10.0), gsd=0.0), "gsd"),
    (dict(extent_en=(0.0, 10.0, 0.0, 10.0), rng=None), "Generator"),
    (dict(extent_en=(0.0, 2000.0, 0.0, 2000.0), cfg=TerrainConfig(max_pixels=1e6)), "max_pixels"),
])
def test_bad_input_is_a_clear_error(kwargs, match):
    args = dict(gsd=0.3, rng=np.random.default_rng(0), cfg=TerrainConfig()) | kwargs
    with pytest.raises(VgnavError, match=match):
        build_terrain(**args)


def test_bad_config_is_a_clear_error():
    with pytest.raises(VgnavError, match="district_weights"):
        TerrainConfig(district_weights=(1.0, 2.0))
    with pytest.raises(VgnavError, match="block_size"):
        TerrainConfig(block_size=(300.0, 100.0))
