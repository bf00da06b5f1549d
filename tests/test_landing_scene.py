"""AFRC landing scene: paint on the landmark geometry; cones and lights where the camera projects them."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

from vgnav.errors import VgnavError
from vgnav.geo import LocalFrame
from vgnav.landmarks import afrc_helipad_centre, afrc_landmarks, landmarks_enu
from vgnav.sim.landing_scene import LandingScene, LandingSceneConfig
from vgnav.vision.camera import PinholeCamera, forward_body_T_cam, nadir_body_T_cam
from vgnav.vision.render import GroundTexture, project_world

# Full-resolution pad layer (the geometry under test), a small lakebed to keep the build short.
SMALL_LAKEBED = dict(coarse_size=1000.0, coarse_gsd=1.0, n_buildings=6, n_far_vehicles=10, n_tracks=8,
                     n_cracks=100)


def _table():
    lm = afrc_landmarks()
    enu = landmarks_enu(lm, LocalFrame.from_origin(afrc_helipad_centre()))
    return lm.names, enu


@pytest.fixture(scope="module")
def day():
    names, enu = _table()
    return LandingScene.build(names, enu, np.random.default_rng(11), LandingSceneConfig(**SMALL_LAKEBED))


@pytest.fixture(scope="module")
def night():
    names, enu = _table()
    return LandingScene.build(names, enu, np.random.default_rng(11),
                              LandingSceneConfig(night=True, **SMALL_LAKEBED))


def _pose(p, yaw, body_T_cam):
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = p
    return T @ body_T_cam


VIEWS = {
    # forward camera on the approach, 45 m out, 20 m up, pitched 30 deg down
    "approach": (PinholeCamera.from_fov(640, 360, 84.0, 44.3),
                 _pose([45 * math.cos(0.35), 45 * math.sin(0.35), 20.0], 0.35 + math.pi,
                       forward_body_T_cam(pitch_deg=-30.0))),
    # nadir camera 30 m above the pad, with lens distortion
    "nadir": (PinholeCamera.from_fov(600, 600, 80.0, dist=(-0.15, 0.03, 5e-4, -5e-4)),
              _pose([3.0, 4.0, 30.0], 0.3, nadir_body_T_cam())),
}


def _gray_f(img):
    return img.astype(np.float64).sum(axis=2)


def _centroid_errors(scene, view, names_prefix):
    cam, T = VIEWS[view]
    full = _gray_f(scene.render(cam, T))
    ground = _gray_f(scene.render_ground(cam, T))
    diff = np.abs(full - ground)
    names, pts = scene.landmark_points()
    sel = [i for i, n in enumerate(names) if n.startswith(names_prefix)]
    uv, ok = project_world(cam, T, pts[sel], margin_px=15.0)
    errs = []
    for k in np.flatnonzero(ok):
        others = np.delete(uv[ok], np.flatnonzero(ok).tolist().index(k), axis=0)
        if others.size and np.min(np.hypot(*(others - uv[k]).T)) < 24.0:
            continue   # overlapping sprites: centroid not defined by one landmark
        u, v = uv[k]
        c0, c1, r0, r1 = int(u) - 10, int(u) + 12, int(v) - 10, int(v) + 12
        w = diff[r0:r1, c0:c1]
        assert w.sum() > 50.0, f"no sprite at {names[sel[k]]} ({u:.1f}, {v:.1f})"
        vv, uu = np.mgrid[r0:r1, c0:c1]
        errs.append(np.hypot((w * uu).sum() / w.sum() - u, (w * vv).sum() / w.sum() - v))
    return np.array(errs)


@pytest.mark.parametrize("view", list(VIEWS))
@pytest.mark.parametrize("prefix", ["TLOF_", "LIC_"])
def test_day_cone_blob_centred_on_projection(day, view, prefix):
    # On a uniform ground the difference image is the cone's own (symmetric) footprint; on the
    # real texture the contrast varies across a cone (paint under half of it), which would bias
    # a contrast-weighted centroid without moving the sprite.
    flat = GroundTexture(np.full((8, 8, 3), 180, np.uint8), -5000.0, 5000.0, 1250.0, day.height)
    errs = _centroid_errors(dataclasses.replace(day, layers=(flat,)), view, prefix)
    assert errs.size >= 2
    assert errs.max() < 0.5, errs


@pytest.mark.parametrize("view", list(VIEWS))
@pytest.mark.parametrize("prefix", ["TLOF_", "LIC_", "FATO_", "SA_"])
def test_night_light_centred_on_projection(night, view, prefix):
    errs = _centroid_errors(night, view, prefix)
    assert errs.size >= 1
    assert errs.max() < 0.5, errs


def test_distant_cone_has_minimum_size(day):
    cam = PinholeCamera.from_fov(640, 360, 84.0, 44.3)
    T = _pose([800 * math.cos(0.35), 800 * math.sin(0.35), 120.0], 0.35 + math.pi, forward_body_T_cam(-8.0))
    diff = np.abs(_gray_f(day.render(cam, T)) - _gray_f(day.render_ground(cam, T)))
    uv, ok = project_world(cam, T, day.cone_points[:1])
    assert ok[0]
    u, v = np.rint(uv[0]).astype(int)
    spot = diff[v - 3:v + 4, u - 3:u + 4]
    assert (spot > 0.25 * spot.max()).sum() >= 4        # >= ~2.5 px across though 0.7 m is < 0.5 px here


# --------------------------------------------------------------------------- paint geometry


def _paint_mask(scene):
    tex = scene.layers[1]
    gray = cv2.cvtColor(tex.image, cv2.COLOR_BGR2GRAY).astype(float)
    return tex, gray > 203.0   # paint ~237 over concrete <= ~190: above the 50 % coverage level


def _texels_near(tex, mask, c, radius):
    col, row = tex.en_to_pixel(np.array([c[0]]), np.array([c[1]]))
    r = int(radius / tex.gsd)
    c0, r0 = int(col[0]) - r, int(row[0]) - r
    sub = mask[r0:r0 + 2 * r, c0:c0 + 2 * r]
    rr, cc = np.nonzero(sub)
    e = tex.east0 + (cc + c0 + 0.5) * tex.gsd
    n = tex.north0 - (rr + r0 + 0.5) * tex.gsd
    return np.column_stack([e, n])


OUTLINES = {"TLOF": ("TLOF_1", "TLOF_3", "TLOF_5", "TLOF_7"),
            "FATO": ("FATO_NE", "FATO_NW", "FATO_SW", "FATO_SE"),
            "SA": ("SA_NE", "SA_NW", "SA_SW", "SA_SE")}


@pytest.mark.parametrize("outline", list(OUTLINES))
def test_painted_corners_coincide_with_landmark_table(day, outline):
    names, enu = _table()
    tex, mask = _paint_mask(day)
    quad = enu[[names.index(n) for n in OUTLINES[outline]], :2]   # NE, NW, SW, SE: a ring
    g, w = tex.gsd, day.config.paint_width
    arm = {"TLOF": None, "FATO": day.config.fato_corner_dash, "SA": day.config.sa_corner_dash}[outline]
    for k in range(4):
        c = quad[k]
        a = quad[(k + 1) % 4] - c
        b = quad[(k - 1) % 4] - c
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        pts = _texels_near(tex, mask, c, 3.5)
        st = np.linalg.solve(np.column_stack([a, b]), (pts - c).T).T   # oblique (s along a, t along b)
        near = np.all(np.abs(st) < 3.0, axis=1)
        st = st[near]
        assert st.shape[0] > 100
        # no paint outside the corner, and paint reaching the corner, to one texel
        assert st.min() > -g, (outline, k, st.min())
        assert np.min(np.hypot(*st.T)) < 1.5 * g
        # the arms: width w inward, corner dash length along each edge
        on_a = st[st[:, 1] < w - g]
        assert abs(st[st[:, 0] > w + g][:, 1].max() - w) < 1.5 * g
        if arm is not None:
            assert abs(on_a[:, 0].max() - arm) < 1.5 * g, (outline, k, on_a[:, 0].max())


@pytest.mark.parametrize("outline,dash,corner,gap_range", [("FATO", 1.5, 2.3, (1.45, 1.65)),
                                                            ("SA", 1.5, 2.3, (1.65, 1.9))])
def test_dash_pattern_along_edges(day, outline, dash, corner, gap_range):
    names, enu = _table()
    tex, mask = _paint_mask(day)
    quad = enu[[names.index(n) for n in OUTLINES[outline]], :2]
    centre = quad.mean(axis=0)
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        d = (b - a) / np.linalg.norm(b - a)
        nrm = np.array([-d[1], d[0]])
        nrm = nrm if np.dot(centre - a, nrm) > 0 else -nrm
        s = np.arange(0.0, np.linalg.norm(b - a), tex.gsd / 4)
        p = a + s[:, None] * d + 0.5 * day.config.paint_width * nrm
        col, row = tex.en_to_pixel(p[:, 0], p[:, 1])
        on = mask[np.rint(row).astype(int), np.rint(col).astype(int)].astype(int)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on, [0]])))
        runs = (edges[1::2] - edges[::2]) * tex.gsd / 4
        gaps = (edges[2::2] - edges[1:-1:2]) * tex.gsd / 4
        tol = 2 * tex.gsd
        assert abs(runs[0] - corner) < tol and abs(runs[-1] - corner) < tol
        assert np.all(np.abs(runs[1:-1] - dash) < tol), runs
        assert np.all((gaps > gap_range[0] - tol) & (gaps < gap_range[1] + tol)), gaps
        assert np.ptp(gaps) < tol   # gaps equal along an edge


def test_clutter_keeps_clear_of_landmarks(day):
    tex = day.layers[1]
    gray = cv2.cvtColor(tex.image, cv2.COLOR_BGR2GRAY)
    dark = gray < 110          # shadows, windows, fence posts; natural ground and joints stay above
    rr, cc = np.nonzero(dark)
    assert rr.size > 1000      # there is clutter
    en = np.column_stack([tex.east0 + (cc + 0.5) * tex.gsd, tex.north0 - (rr + 0.5) * tex.gsd])
    _, pts = day.landmark_points()
    dmin = np.min(np.hypot(en[:, None, 0] - pts[None, :, 0], en[:, None, 1] - pts[None, :, 1]), axis=1)
    assert dmin.min() > day.config.clutter_clearance - 0.1


def test_landmark_points_are_the_table(day):
    names, enu = _table()
    got_names, got = day.landmark_points()
    assert set(got_names) == set(names) and len(got_names) == 20
    np.testing.assert_allclose(got, enu[[names.index(n) for n in got_names]])


def test_night_ground_dark_markings_invisible_lights_saturated(night, day):
    tex = night.layers[1]
    gray = cv2.cvtColor(tex.image, cv2.COLOR_BGR2GRAY).astype(float)
    assert gray.mean() < 0.06 * 255
    _, day_paint = _paint_mask(day)
    assert abs(gray[day_paint].mean() - gray[~day_paint].mean()) < 2.0
    cam, T = VIEWS["approach"]
    img = night.render(cam, T)
    uv, ok = project_world(cam, T, night.points)
    peaks = [img[int(round(v)), int(round(u))].max() for u, v in uv[ok]]
    assert min(peaks) >= 250
    distract = night.lights.pos[len(night.points):]
    assert distract.shape[0] >= 4
    d = np.hypot(distract[:, None, 0] - night.points[None, :, 0],
                 distract[:, None, 1] - night.points[None, :, 1])
    assert d.min() > night.config.clutter_clearance


def test_sky_above_horizon_and_night_moving_car(night):
    cam = PinholeCamera.from_fov(320, 180, 84.0, 44.3)
    T = _pose([300.0, 100.0, 50.0], math.pi + 0.3, forward_body_T_cam())
    img = night.render(cam, T)
    assert tuple(img[0, 160]) == pytest.approx(night.config.night_sky_bgr, abs=6)
    L = night.lights
    moving = np.any(L.velocity != 0, axis=1)
    assert moving.any()
    p0, p1 = L.at(0.0)[moving], L.at(10.0)[moving]
    np.testing.assert_allclose(np.linalg.norm(p1 - p0, axis=1), 60.0, rtol=1e-9)   # 6 m/s


def test_build_is_deterministic_and_seed_dependent():
    names, enu = _table()
    cfg = LandingSceneConfig(coarse_size=300.0, coarse_gsd=1.0, fine_size=80.0, fine_gsd=0.1,
                             n_buildings=2, n_far_vehicles=3, n_tracks=2, n_cracks=20, n_vehicles=3)
    a = LandingScene.build(names, enu, np.random.default_rng(5), cfg)
    b = LandingScene.build(names, enu, np.random.default_rng(5), cfg)
    c = LandingScene.build(names, enu, np.random.default_rng(6), cfg)
    for la, lb, lc in zip(a.layers, b.layers, c.layers):
        assert np.array_equal(la.image, lb.image)
        assert not np.array_equal(la.image, lc.image)


def test_bad_input_rejected():
    names, enu = _table()
    keep = [i for i, n in enumerate(names) if n != "FATO_SW"]
    with pytest.raises(VgnavError, match="FATO_SW"):
        LandingScene.build([names[i] for i in keep], enu[keep], np.random.default_rng(0))
    with pytest.raises(VgnavError, match="fine_gsd"):
        LandingSceneConfig(fine_gsd=0.0)
    with pytest.raises(VgnavError, match="concrete_slabs"):
        LandingSceneConfig(concrete_slabs=3)
