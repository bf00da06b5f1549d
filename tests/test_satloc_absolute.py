"""SatLoc Layer 1 on synthetic nadir views of a procedural ground, against a map rendered
differently (other palette, brightness, blur, own noise, own GSD, lat/lon tiles).

Views are rendered by casting every pixel's ray onto the ground plane (independent of
the localiser's homography code); the truth is the camera position that rendered them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vgnav.estimation.measurements import PositionFix
from vgnav.geo import LocalFrame
from vgnav.maps.pyramid import MapPyramid, PyramidConfig, orientation_blocks
from vgnav.maps.tiles import MapSource, tiles_from_enu_raster
from vgnav.satloc.absolute import (AbsoluteConfig, AbsoluteLocalizer, FixReason, LocalMatcher,
                                   SiftMatcher)
from vgnav.satloc.retrieval import (Footprint, GlobalDescriptor, HogDescriptor, RetrievalConfig,
                                    retrieve)

TEX_GSD = 0.25            # view texture [m/px]
TEX_HALF = 300.0          # the view texture spans [-300, 300] m in E and N
MAP_HALF = 250.0          # the map covers [-250, 250] m only
MAP_GSD = 0.5
W, H, F = 640, 480, 600.0
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])


def _ground(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Two renditions (view, map) of one random ground: fields, blobs, buildings, roads."""
    lab = np.zeros((n, n), np.uint8)
    for _ in range(n * n // 6000):                      # fields
        c = rng.uniform(0, n, 2)
        wh = rng.uniform(20, 160, 2)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(wh[0]), float(wh[1])),
                             float(rng.uniform(0, 180))))
        cv2.fillConvexPoly(lab, box.astype(np.int32), int(rng.integers(1, 6)))
    for _ in range(n * n // 8000):                      # trees
        cv2.circle(lab, tuple(int(v) for v in rng.integers(0, n, 2)), int(rng.integers(3, 15)),
                   6, -1)
    for _ in range(n * n // 20000):                     # buildings
        x, y = (int(v) for v in rng.integers(0, n, 2))
        a, b = (int(v) for v in rng.integers(6, 30, 2))
        cv2.rectangle(lab, (x, y), (x + a, y + b), 7, -1)
    for _ in range(n // 60):                            # roads
        p = [int(v) for v in rng.integers(0, n, 4)]
        cv2.line(lab, (p[0], p[1]), (p[2], p[3]), 8, int(rng.integers(2, 6)))
    pal_v = rng.uniform(30, 230, (9, 3)).astype(np.float32)
    pal_m = np.clip(pal_v * rng.uniform(0.6, 1.3, (9, 3)) + rng.uniform(-40, 40, (9, 3)), 0, 255)

    def grain() -> np.ndarray:
        return cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 2.0)[..., None]

    view = pal_v[lab] + 40 * grain()
    mp = cv2.GaussianBlur(pal_m.astype(np.float32)[lab] + 40 * grain(), (0, 0), 1.5) * 0.9 + 15
    return (np.clip(view, 0, 255).astype(np.uint8), np.clip(mp, 0, 255).astype(np.uint8))


def _world_R_cam(yaw: float, roll: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    """Nadir camera: at zero angles image x = east, image y = south, optical axis down."""
    base = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    rx = np.array([[1.0, 0, 0], [0, cp, -sp], [0, sp, cp]])
    ry = np.array([[cr, 0, sr], [0, 1.0, 0], [-sr, 0, cr]])
    return rz @ rx @ ry @ base


def _render(tex: np.ndarray, R: np.ndarray, cam_en, alt: float,
            dist: np.ndarray | None = None) -> np.ndarray:
    """Gray view: each pixel's (undistorted) ray meets the ground plane alt below the camera."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pts = np.column_stack([u.ravel(), v.ravel()])
    if dist is not None:
        norm = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, dist).reshape(-1, 2)
    else:
        norm = (pts - K[:2, 2]) / F
    d = R @ np.column_stack([norm, np.ones(len(norm))]).T
    t = alt / -d[2]
    e, n = cam_en[0] + t * d[0], cam_en[1] + t * d[1]
    mx = ((e + TEX_HALF) / TEX_GSD - 0.5).reshape(H, W).astype(np.float32)
    my = ((TEX_HALF - n) / TEX_GSD - 0.5).reshape(H, W).astype(np.float32)
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _ray_ground(R: np.ndarray, cam_en, alt: float, px: np.ndarray,
                dist: np.ndarray | None) -> np.ndarray:
    norm = cv2.undistortPoints(px.reshape(-1, 1, 2).astype(np.float64), K,
                               np.zeros(4) if dist is None else dist).reshape(-1, 2)
    d = R @ np.column_stack([norm, np.ones(len(norm))]).T
    t = alt / -d[2]
    return np.column_stack([cam_en[0] + t * d[0], cam_en[1] + t * d[1]])


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(11)
    view_tex, map_tex = _ground(rng, int(2 * TEX_HALF / TEX_GSD))
    frame = LocalFrame(34.0, -117.0, 700.0)
    # the map: its own rendition, cut into lat/lon tiles at 0.6 m/px, covering the centre
    crop = int((TEX_HALF - MAP_HALF) / TEX_GSD)
    inner = map_tex[crop:-crop, crop:-crop]
    tiles = tiles_from_enu_raster(inner, -MAP_HALF, MAP_HALF, TEX_GSD, frame, tile_px=300,
                                  tile_gsd=0.6)
    pyr = MapPyramid.build(MapSource(tuple(tiles)), frame, MAP_GSD,
                           config=PyramidConfig(max_levels=3))
    return view_tex, pyr, AbsoluteLocalizer(pyr)


CASES = [  # (camera E, N [m], altitude [m], yaw, roll, pitch [deg])
    ((-40.0, 25.0), 200.0, 0.0, 0.0, 0.0),
    ((60.0, -50.0), 150.0, 95.0, 2.0, -1.5),
    ((-80.0, -90.0), 230.0, -160.0, -2.5, 2.0),
    ((90.0, 80.0), 180.0, 40.0, 1.0, 3.0),
]


@pytest.mark.parametrize("cam, alt, yaw, roll, pitch", CASES)
def test_fix_within_a_few_metres(scene, cam, alt, yaw, roll, pitch) -> None:
    view_tex, pyr, loc = scene
    R = _world_R_cam(math.radians(yaw), math.radians(roll), math.radians(pitch))
    img = _render(view_tex, R, cam, alt)
    rng = np.random.default_rng(int(alt))
    prior = np.array(cam) + rng.normal(0, 15, 2)
    res = loc.localize(img, K, None, R, alt, prior, np.eye(2) * 20.0 ** 2, 12.5)
    assert res.reason is None and res.fix is not None, res.detail
    fix = res.fix
    err = float(np.linalg.norm(fix.p_en - np.array(cam)))
    assert err < 3.0
    assert err < 3 * fix.sigma_m
    assert fix.t == 12.5
    np.testing.assert_allclose(fix.cov_en, np.eye(2) * fix.sigma_m ** 2)
    assert 0 < fix.confidence <= 1 and fix.n_inliers >= loc.config.min_inliers
    assert abs(fix.scale - 1) < 0.05 and abs(fix.rotation_deg) < 2.0
    # the inlier matches join an image pixel and the map pixel of the same ground point
    assert fix.matches_image_px.shape == fix.matches_map_px.shape == (fix.n_inliers, 2)
    g_img = _ray_ground(R, cam, alt, fix.matches_image_px, None)
    g_map = pyr.pixel_to_en(fix.matches_map_px, fix.level)
    assert np.median(np.linalg.norm(g_img - g_map, axis=1)) < 1.5
    assert set(res.timings) >= {"prepare", "retrieval", "refinement", "total"}


def test_distorted_camera(scene) -> None:
    view_tex, _, loc = scene
    dist = np.array([-0.12, 0.03, 0.0005, -0.0003])
    cam, alt = (20.0, -30.0), 190.0
    R = _world_R_cam(math.radians(-70), math.radians(1.5), 0.0)
    img = _render(view_tex, R, cam, alt, dist)
    res = loc.localize(img, K, dist, R, alt, np.array(cam) + [12.0, -9.0], np.eye(2) * 400.0, 0.0)
    assert res.fix is not None, res.detail
    assert np.linalg.norm(res.fix.p_en - cam) < 3.0
    g_img = _ray_ground(R, cam, alt, res.fix.matches_image_px, dist)
    g_map = loc.pyramid.pixel_to_en(res.fix.matches_map_px, res.fix.level)
    # image matches are *distorted* pixels (near the corners distortion moves them ~6 m)
    assert np.percentile(np.linalg.norm(g_img - g_map, axis=1), 90) < 2.0


def test_pixel_scale_confidence(scene) -> None:
    """Nadir at 120 m: UAV GSD = 120 / 600 = 0.2 m/px, ratio 0.4 -> C_s = 0.4 / 0.8."""
    view_tex, _, loc = scene
    R = _world_R_cam(math.radians(30))
    img = _render(view_tex, R, (10.0, 10.0), 120.0)
    res = loc.localize(img, K, None, R, 120.0, np.array([5.0, 14.0]), np.eye(2) * 100.0, 0.0)
    fix = res.fix if res.fix is not None else res.rejected
    assert fix is not None, res.detail
    assert fix.gsd_ratio == pytest.approx(0.2 / MAP_GSD, rel=1e-6)
    assert fix.c_scale == pytest.approx(0.4 / 0.8, rel=1e-6)
    assert fix.c_inliers == pytest.approx(min(1.0, fix.n_inliers / loc.config.inlier_threshold))
    assert fix.confidence == pytest.approx(fix.c_concentration * fix.c_scale * fix.c_inliers)
    # sigma formula
    cfg = loc.config
    base = math.sqrt(cfg.sigma_floor_m ** 2
                     + (cfg.fit_sigma_factor * fix.rms_px * MAP_GSD) ** 2 / fix.n_inliers
                     + (120.0 * cfg.attitude_sigma_rad) ** 2)
    assert fix.sigma_m == pytest.approx(base / fix.confidence)


@pytest.mark.parametrize("wrong", ["altitude", "heading"])
def test_wrong_geometry_is_rejected(scene, wrong: str) -> None:
    """A 40 % altitude error or a 25-deg heading error must not give a fix."""
    view_tex, _, loc = scene
    cam, alt, yaw = (-30.0, 40.0), 200.0, math.radians(50)
    R = _world_R_cam(yaw)
    img = _render(view_tex, R, cam, alt)
    if wrong == "altitude":
        res = loc.localize(img, K, None, R, alt * 1.4, np.array(cam), np.eye(2) * 100.0, 0.0)
    else:
        res = loc.localize(img, K, None, _world_R_cam(yaw + math.radians(25)), alt,
                           np.array(cam), np.eye(2) * 100.0, 0.0)
    assert res.fix is None
    assert res.reason in (FixReason.GEOMETRY, FixReason.NO_MATCH)


def test_textureless_views_give_reasons(scene) -> None:
    _, _, loc = scene
    R = _world_R_cam(0.3)
    rng = np.random.default_rng(0)
    flat = np.full((H, W), 90, np.uint8)
    fog = np.clip(150 + rng.normal(0, 3, (H, W)), 0, 255).astype(np.uint8)
    noise = rng.integers(0, 256, (H, W), dtype=np.uint8)
    for img, alt in ((flat, 150.0), (flat, 250.0), (fog, 200.0)):
        res = loc.localize(img, K, None, R, alt, np.zeros(2), np.eye(2) * 400.0, 1.0)
        assert res.fix is None and res.reason is FixReason.NO_TEXTURE
    for alt in (120.0, 250.0):
        res = loc.localize(noise, K, None, R, alt, np.zeros(2), np.eye(2) * 400.0, 1.0)
        assert res.fix is None
        assert res.reason in (FixReason.NO_TEXTURE, FixReason.NO_MATCH, FixReason.GEOMETRY)


def test_outside_the_map(scene) -> None:
    view_tex, _, loc = scene
    R = _world_R_cam(0.0)
    img = _render(view_tex, R, (0.0, 0.0), 200.0)
    res = loc.localize(img, K, None, R, 200.0, np.array([3000.0, 0.0]), np.eye(2) * 400.0, 0.0)
    assert res.fix is None and res.reason is FixReason.OUTSIDE_MAP
    # camera over ground the map does not cover (the view texture is larger than the map)
    img = _render(view_tex, R, (275.0, -20.0), 150.0)
    res = loc.localize(img, K, None, R, 150.0, np.array([275.0, -20.0]), np.eye(2) * 25.0, 0.0)
    assert res.fix is None and res.reason in (FixReason.OUTSIDE_MAP, FixReason.NO_MATCH)


def test_invalid_inputs_never_raise(scene) -> None:
    view_tex, _, loc = scene
    R = _world_R_cam(0.0)
    img = _render(view_tex, R, (0.0, 0.0), 200.0)
    ok = dict(gray_image=img, K=K, dist=None, world_R_cam=R, altitude_m=200.0,
              prior_en=np.zeros(2), prior_cov=np.eye(2) * 100.0, t=0.0)
    bad = [dict(prior_en=np.array([np.nan, 0.0])), dict(prior_cov=np.full((2, 2), np.nan)),
           dict(prior_cov=np.array([[1.0, 2.0], [2.0, 1.0]])), dict(altitude_m=-5.0),
           dict(altitude_m=float("nan")), dict(world_R_cam=R * 2.0), dict(K=np.eye(2)),
           dict(gray_image=np.zeros((5, 5), np.uint8)), dict(t=float("inf")),
           dict(world_R_cam=_world_R_cam(0.0, math.radians(70))),     # far from nadir
           dict(dist=np.array([np.nan, 0, 0, 0])), dict(prior_en="here")]
    for change in bad:
        res = loc.localize(**{**ok, **change})
        assert res.fix is None and res.reason is FixReason.INVALID_INPUT, change
    assert loc.localize(**ok).fix is not None   # the baseline is valid


def test_to_position_fix(scene) -> None:
    view_tex, _, loc = scene
    R = _world_R_cam(1.0)
    img = _render(view_tex, R, (30.0, 30.0), 180.0)
    fix = loc.localize(img, K, None, R, 180.0, np.array([30.0, 30.0]), np.eye(2) * 100.0,
                       4.0).fix
    assert fix is not None
    pf = fix.to_position_fix(181.0, 25.0, arrival=4.485, lever_arm_body=np.array([0, 0, -0.2]))
    assert isinstance(pf, PositionFix)
    np.testing.assert_allclose(pf.p_world, [fix.p_en[0], fix.p_en[1], 181.0])
    np.testing.assert_allclose(pf.cov[:2, :2], fix.cov_en)
    assert pf.cov[2, 2] == 25.0 and pf.arrival == 4.485 and pf.t == 4.0


@pytest.mark.parametrize("err_deg", [-4.0, 2.5])
def test_rotation_measures_the_heading_error(scene, err_deg: float) -> None:
    """Ortho-normalised with a heading err_deg too far counter-clockwise, the homography's
    rotation is +err_deg (the camera's true heading = assumed - rotation_deg), within its sigma."""
    view_tex, _, loc = scene
    cam, alt, yaw = (25.0, -35.0), 190.0, math.radians(-120)
    img = _render(view_tex, _world_R_cam(yaw, math.radians(1.0), 0.0), cam, alt)
    R_assumed = _world_R_cam(yaw + math.radians(err_deg), math.radians(1.0), 0.0)
    res = loc.localize(img, K, None, R_assumed, alt, np.array(cam) + [8.0, 6.0], np.eye(2) * 400.0, 0.0)
    assert res.fix is not None, res.detail
    fix = res.fix
    assert abs(fix.rotation_deg - err_deg) < 0.5
    assert 0.0 < fix.rotation_sigma_deg < 2.0
    assert abs(fix.rotation_deg - err_deg) < 3 * fix.rotation_sigma_deg
    # the confidence scales the heading sigma like the position sigma
    cfg = loc.config
    assert fix.rotation_sigma_deg * fix.confidence >= cfg.rotation_sigma_floor_deg - 1e-9


# ------------------------------------------------------------------- retrieval

def test_window_descriptor_equals_direct_computation(scene) -> None:
    """The summed-area path equals normalising directly summed block histograms."""
    _, pyr, _ = scene
    lv = pyr.levels[0]
    desc = HogDescriptor()
    blocks = orientation_blocks(lv.gray, lv.valid, pyr.config)
    bx, by, bw, bh = np.array([10, 37]), np.array([5, 60]), 32, 24
    got = desc.describe_windows(lv, bx, by, bw, bh)
    for i, y in enumerate(by):
        for j, x in enumerate(bx):
            cells = np.array([blocks[y + (r * bh) // 4: y + ((r + 1) * bh) // 4,
                                     x + (c * bw) // 4: x + ((c + 1) * bw) // 4].sum(axis=(0, 1))
                              for r in range(4) for c in range(4)], np.float64)
            np.testing.assert_allclose(got[i, j], desc._normalise(cells[None])[0], atol=1e-5)
            assert np.linalg.norm(got[i, j]) == pytest.approx(1.0, abs=1e-5)


def test_retrieve_finds_the_window_and_respects_the_region(scene) -> None:
    _, pyr, _ = scene
    lv = pyr.levels[0]
    desc = HogDescriptor()
    bw = bh = 64                                          # 128 m window at 0.5 m/px
    tx, ty = 100, 90                                       # true window (blocks)
    q = desc.describe_windows(lv, np.array([tx]), np.array([ty]), bw, bh)[0, 0]
    true_c = lv.pixel_to_en(np.array([[(tx + bw / 2) * 4 - 0.5, (ty + bh / 2) * 4 - 0.5]]))[0]
    fp = Footprint(0, bw, bh, (5.0, -3.0))                 # window centre = camera + offset
    # the grid (step 4 blocks = 8 m here) is anchored on the prior: put the truth on it
    prior = true_c - [5.0, -3.0] + [16.0, -8.0]
    res = retrieve(pyr, q, prior, np.eye(2) * 30.0 ** 2, fp, descriptor=desc)
    best = res.candidates[0]
    np.testing.assert_allclose(best.center_en, true_c, atol=1e-6)
    assert best.score == pytest.approx(1.0, abs=1e-5)
    assert best.window_px == (tx * 4, ty * 4, bw * 4, bh * 4)
    np.testing.assert_allclose(np.array(best.center_en) - best.camera_en, (5.0, -3.0))
    scores = [c.score for c in res.candidates]
    assert scores == sorted(scores, reverse=True) and len(res.candidates) > 3
    cfg = RetrievalConfig()
    for c in res.candidates:                               # all inside the 3-sigma region
        d = np.array(c.center_en) - (prior + [5.0, -3.0])
        assert np.linalg.norm(d) <= 3 * 30.0 + 1e-6 or np.linalg.norm(d) <= cfg.min_radius_m
        x0, y0, w, h = c.window_px
        assert lv.valid[y0:y0 + h, x0:x0 + w].mean() >= cfg.min_valid_fraction - 1e-9
    # a huge prior is capped at max_radius_m; a far prior finds nothing
    big = retrieve(pyr, q, prior, np.eye(2) * 1e8, fp, descriptor=desc,
                   config=RetrievalConfig(max_radius_m=60.0))
    assert all(np.linalg.norm(np.array(c.center_en) - prior - [5.0, -3.0]) <= 60.0 + 1e-6
               for c in big.candidates)
    far = retrieve(pyr, q, prior + 5000.0, np.eye(2) * 100.0, fp, descriptor=desc)
    assert far.candidates == () and far.n_windows == 0


def test_plug_points(scene) -> None:
    """Descriptor and matcher are protocols: custom implementations are used as given."""
    view_tex, pyr, _ = scene
    assert isinstance(HogDescriptor(), GlobalDescriptor)
    assert isinstance(SiftMatcher(), LocalMatcher)

    class Counting(HogDescriptor):
        calls = 0

        def describe_windows(self, *a, **k):
            type(self).calls += 1
            return super().describe_windows(*a, **k)

    loc = AbsoluteLocalizer(pyr, AbsoluteConfig(), descriptor=Counting(cells=4))
    R = _world_R_cam(0.5)
    img = _render(view_tex, R, (0.0, 20.0), 200.0)
    res = loc.localize(img, K, None, R, 200.0, np.array([0.0, 20.0]), np.eye(2) * 100.0, 0.0)
    assert Counting.calls == 1 and res.fix is not None


def test_repetitive_ground_has_no_concentration() -> None:
    """On a periodic map the best window has equal twins: C_d -> 0, LOW_CONFIDENCE."""
    rng = np.random.default_rng(5)
    view_tex, map_tex = _ground(rng, 480)                 # 120 m pattern at 0.25 m/px
    big_v = np.tile(view_tex, (5, 5, 1))[: 2400, : 2400]   # 600 m, as the scene texture
    big_m = np.tile(map_tex, (3, 3, 1))                    # 360 m map
    frame = LocalFrame(10.0, 20.0, 0.0)
    tiles = tiles_from_enu_raster(big_m, -180.0, 180.0, TEX_GSD, frame, tile_px=400,
                                  tile_gsd=0.5)
    pyr = MapPyramid.build(MapSource(tuple(tiles)), frame, MAP_GSD,
                           config=PyramidConfig(max_levels=1))
    loc = AbsoluteLocalizer(pyr)
    R = _world_R_cam(0.2)
    cam = (0.0, 10.0)
    img = _render(big_v, R, cam, 140.0)
    res = loc.localize(img, K, None, R, 140.0, np.array(cam), np.eye(2) * 80.0 ** 2, 0.0)
    assert res.fix is None and res.reason is FixReason.LOW_CONFIDENCE, res.detail
    twins = [c for c in res.candidates if abs(c.score - res.candidates[0].score) < 0.05]
    assert len(twins) >= 2                      # a period away, (almost) the same score
    assert res.rejected is not None and res.rejected.c_concentration < 0.5
