"""Procedural AFRC landing scene: lakebed, concrete helipad with its markings, cones, clutter, night lights.

Everything lies on the flat ground plane U = ``height`` of the world ENU frame
(the simulator's terrain) and is drawn into two north-up
:class:`~vgnav.vision.render.GroundTexture` layers:

* a coarse lakebed (default 3 km square at 0.5 m/px, shifted 400 m beyond the
  pad along the approach so the view ahead is covered): multi-scale noise, darker
  patches, cracks, tyre tracks, buildings, parking lots, a road and vehicles;
* a fine layer around the pad (default 130 m square at 0.04 m/px): the coarse
  lakebed resampled plus fine detail, a 61 m concrete square of 6.1 m slabs
  (the TLOF cones sit on slab joints, as on the real pad) and the helipad paint
  drawn *through the landmark positions*: the TLOF outline (solid), the FATO and
  safety-area (SA) outlines (dashes and gaps, L-shaped corner dashes whose outer
  corners are the FATO_*/SA_* landmarks), an "H"; clutter with strong corners
  (vehicles, sheds, fences) kept more than ``clutter_clearance`` from every landmark.

Cones (every ``TLOF_*`` and ``LIC_*``) and night lights are drawn per frame as
screen-space sprites centred on the projection of their ground point, radially
symmetric, so a detector's blob centre is the projected landmark. At night the
ground is dark (a few per cent of its daytime brightness, markings not painted)
and the cones and FATO/SA corners are point lights with a glow and a minimum
apparent radius, among a few distracting lights (vehicles, windows, street lamps,
one moving car).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from vgnav.errors import VgnavError
from vgnav.flight import GeodeticOrigin, Landmarks
from vgnav.vision.camera import PinholeCamera
from vgnav.vision.render import GroundTexture, project_world, render_ground

__all__ = ["LandingScene", "LandingSceneConfig", "LandingSceneFactory", "PointLights", "SLAB_SIZE_M"]

SLAB_SIZE_M = 6.1
"""Concrete slab size [m]: half the 12.2 m TLOF side, so TLOF corners/midpoints are joints."""

_SS = 4  # supersampling per texel axis when painting polygons

_TLOF_CORNERS = ("TLOF_1", "TLOF_3", "TLOF_5", "TLOF_7")
_FATO_CORNERS = ("FATO_NE", "FATO_NW", "FATO_SW", "FATO_SE")
_SA_CORNERS = ("SA_NE", "SA_NW", "SA_SW", "SA_SE")


@dataclass(frozen=True)
class LandingSceneConfig:
    """Options of the landing scene (lengths in metres, sizes on screen in pixels).

    Attributes:
        night: dark ground, landmarks shown as lights.
        coarse_size, coarse_gsd: lakebed layer side [m] and resolution [m/px].
        coarse_lookahead: shift of the lakebed centre beyond the pad, along the
            direction from the lead-in cones to the pad [m].
        fine_size, fine_gsd: pad layer side [m] and resolution [m/px].
        concrete_slabs: slabs per side of the concrete square (even: the pad
            centre is a joint).
        paint_width: width of the painted lines [m].
        fato_dash, fato_gap, fato_corner_dash: FATO outline [m] (paper Table 1).
        sa_dash, sa_gap, sa_corner_dash: safety-area outline [m] (paper Table 1
            gives 1.8 m gaps; the corner length is assumed equal to the FATO's).
        cone_diameter: apparent size of a cone [m]. min_sprite_diameter: [px].
        clutter_clearance: minimum distance of clutter and distracting lights
            from every landmark [m].
        n_vehicles, n_sheds, n_fences: clutter on the pad layer.
        n_buildings, n_far_vehicles, n_tracks, n_cracks: clutter on the lakebed.
        night_brightness: ground brightness at night relative to day.
        light_diameter: landmark light size [m]; min_light_radius: [px].
        n_distractor_lights: how many vehicles/buildings/lamps show lights at night.
        day_sky_bgr, night_sky_bgr: sky colours.
    """

    night: bool = False
    coarse_size: float = 3000.0
    coarse_gsd: float = 0.5
    coarse_lookahead: float = 400.0
    fine_size: float = 130.0
    fine_gsd: float = 0.04
    concrete_slabs: int = 10
    paint_width: float = 0.3
    fato_dash: float = 1.5
    fato_gap: float = 1.5
    fato_corner_dash: float = 2.3
    sa_dash: float = 1.5
    sa_gap: float = 1.8
    sa_corner_dash: float = 2.3
    cone_diameter: float = 0.7
    min_sprite_diameter: float = 2.5
    clutter_clearance: float = 4.0
    n_vehicles: int = 10
    n_sheds: int = 4
    n_fences: int = 3
    n_buildings: int = 30
    n_far_vehicles: int = 60
    n_tracks: int = 40
    n_cracks: int = 600
    night_brightness: float = 0.04
    light_diameter: float = 0.4
    min_light_radius: float = 1.5
    n_distractor_lights: int = 12
    day_sky_bgr: tuple[int, int, int] = (235, 206, 160)
    night_sky_bgr: tuple[int, int, int] = (22, 12, 8)

    def __post_init__(self) -> None:
        for name in ("coarse_size", "coarse_gsd", "fine_size", "fine_gsd", "paint_width",
                     "fato_dash", "fato_gap", "sa_dash", "sa_gap", "cone_diameter",
                     "min_sprite_diameter", "light_diameter", "min_light_radius"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise VgnavError(f"landing scene: {name} must be a positive number, got {v!r}")
        if self.coarse_size / self.coarse_gsd > 20000 or self.fine_size / self.fine_gsd > 12000:
            raise VgnavError("landing scene: a ground layer would exceed 20000 (coarse) or "
                             "12000 (fine) pixels per side; raise its gsd or shrink it")
        if self.fine_size > self.coarse_size:
            raise VgnavError("landing scene: fine_size must not exceed coarse_size")
        if not 0.0 < self.night_brightness <= 1.0:
            raise VgnavError(f"landing scene: night_brightness must be in (0, 1], "
                             f"got {self.night_brightness}")
        if self.concrete_slabs < 2 or self.concrete_slabs % 2:
            raise VgnavError(f"landing scene: concrete_slabs must be even and >= 2, "
                             f"got {self.concrete_slabs}")
        for name in ("n_vehicles", "n_sheds", "n_fences", "n_buildings", "n_far_vehicles",
                     "n_tracks", "n_cracks", "n_distractor_lights"):
            if int(getattr(self, name)) < 0:
                raise VgnavError(f"landing scene: {name} must be >= 0")


# --------------------------------------------------------------------------- painting helpers


class _Canvas:
    """A uint8 BGR north-up raster with ENU <-> texel mapping and anti-aliased polygon fills."""

    def __init__(self, image: np.ndarray, east0: float, north0: float, gsd: float) -> None:
        self.img, self.east0, self.north0, self.gsd = image, east0, north0, gsd

    def to_px(self, en: np.ndarray) -> np.ndarray:
        """(K, 2) ENU (E, N) -> (K, 2) texel (col, row), texel centres at integers."""
        en = np.asarray(en, float).reshape(-1, 2)
        return np.column_stack([(en[:, 0] - self.east0) / self.gsd - 0.5,
                                (self.north0 - en[:, 1]) / self.gsd - 0.5])

    def coverage(self, poly_en: np.ndarray) -> tuple[int, int, np.ndarray] | None:
        """Fraction of each texel inside a convex polygon: (row0, col0, alpha patch) or None."""
        p = self.to_px(poly_en)
        h, w = self.img.shape[:2]
        c0, r0 = max(int(math.floor(p[:, 0].min())), 0), max(int(math.floor(p[:, 1].min())), 0)
        c1, r1 = min(int(math.ceil(p[:, 0].max())) + 1, w), min(int(math.ceil(p[:, 1].max())) + 1, h)
        if c1 <= c0 or r1 <= r0:
            return None
        off = (np.arange(_SS) + 0.5) / _SS - 0.5
        xs = (np.arange(c0, c1)[:, None] + off[None, :]).reshape(-1)
        ys = (np.arange(r0, r1)[:, None] + off[None, :]).reshape(-1)
        X, Y = xs[None, :], ys[:, None]
        area = np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
        sign = 1.0 if area >= 0 else -1.0
        inside = np.ones((ys.size, xs.size), bool)
        for k in range(p.shape[0]):
            (x0, y0), (x1, y1) = p[k], p[(k + 1) % p.shape[0]]
            inside &= sign * ((x1 - x0) * (Y - y0) - (y1 - y0) * (X - x0)) >= 0.0
        alpha = inside.reshape(r1 - r0, _SS, c1 - c0, _SS).mean(axis=(1, 3), dtype=np.float32)
        return r0, c0, alpha

    def fill(self, poly_en: np.ndarray, bgr: Sequence[float], opacity: float = 1.0) -> None:
        """Paint a convex polygon in ``bgr``."""
        cov = self.coverage(poly_en)
        if cov is None:
            return
        r0, c0, a = cov
        a = (a * opacity)[..., None]
        patch = self.img[r0:r0 + a.shape[0], c0:c0 + a.shape[1]]
        patch[...] = np.rint(patch * (1.0 - a) + np.asarray(bgr, np.float32) * a).astype(np.uint8)

    def shade(self, poly_en: np.ndarray, factor: float) -> None:
        """Multiply the colours inside a convex polygon by ``factor`` (a shadow)."""
        cov = self.coverage(poly_en)
        if cov is None:
            return
        r0, c0, a = cov
        a = a[..., None]
        patch = self.img[r0:r0 + a.shape[0], c0:c0 + a.shape[1]]
        patch[...] = np.rint(patch * (1.0 - a * (1.0 - factor))).astype(np.uint8)

    def polyline(self, pts_en: np.ndarray, delta: float, thickness_px: int = 1) -> None:
        """Darken (delta < 0) or lighten along an anti-aliased polyline."""
        px = self.to_px(pts_en)
        h, w = self.img.shape[:2]
        pad = thickness_px + 2
        c0, r0 = max(int(px[:, 0].min()) - pad, 0), max(int(px[:, 1].min()) - pad, 0)
        c1, r1 = min(int(px[:, 0].max()) + pad + 1, w), min(int(px[:, 1].max()) + pad + 1, h)
        if c1 <= c0 or r1 <= r0:
            return
        layer = np.zeros((r1 - r0, c1 - c0), np.uint8)
        p = np.rint((px - [c0, r0]) * 16).astype(np.int32)
        cv2.polylines(layer, [p], False, 255, thickness_px, cv2.LINE_AA, shift=4)
        ys, xs = np.nonzero(layer)
        patch = self.img[r0:r1, c0:c1]
        a = layer[ys, xs, None].astype(np.float32) * np.float32(delta / 255.0)
        patch[ys, xs] = np.clip(patch[ys, xs] + a, 0, 255).astype(np.uint8)


def _noise(shape: tuple[int, int], cells_px: Sequence[float], amps: Sequence[float],
           rng: np.random.Generator) -> np.ndarray:
    """Multi-scale smooth value noise (float32, zero mean); octave k has feature size cells_px[k] [px].

    Built coarse to fine: each octave's random grid is added to the upsampled sum of the
    coarser ones, and the total is upsampled once to ``shape`` (cost ~ one full-size resize).
    """
    h, w = shape
    acc = None
    for k in np.argsort(np.asarray(cells_px, float))[::-1]:
        cell = float(cells_px[k])
        gh, gw = max(int(math.ceil(h / cell)) + 3, 4), max(int(math.ceil(w / cell)) + 3, 4)
        acc = (np.zeros((gh, gw), np.float32) if acc is None
               else cv2.resize(acc, (gw, gh), interpolation=cv2.INTER_CUBIC))
        acc += np.float32(amps[k]) * rng.standard_normal((gh, gw), dtype=np.float32)
    return cv2.resize(acc, (w, h), interpolation=cv2.INTER_CUBIC)


def _lakebed(gray: np.ndarray) -> np.ndarray:
    """Pale tan lakebed colours (uint8 BGR) from a gray level array."""
    return cv2.merge([cv2.convertScaleAbs(gray, alpha=t) for t in (0.86, 0.93, 1.0)])


def _rect(cx: float, cy: float, length: float, width: float, yaw: float,
          x0: float | None = None, x1: float | None = None, y0: float | None = None,
          y1: float | None = None) -> np.ndarray:
    """Rectangle (4, 2) in ENU: local x in [x0, x1] (default +-length/2) along ``yaw``, y likewise."""
    x0 = -length / 2 if x0 is None else x0
    x1 = length / 2 if x1 is None else x1
    y0 = -width / 2 if y0 is None else y0
    y1 = width / 2 if y1 is None else y1
    loc = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    c, s = math.cos(yaw), math.sin(yaw)
    return loc @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


_SUN = np.array([0.35, -0.25])  # shadow offset per metre of object height (sun in the north-west)


def _quad_order(pts: np.ndarray) -> np.ndarray:
    """Indices ordering four corners counter-clockwise around their centroid."""
    c = pts.mean(axis=0)
    return np.argsort(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]))


def _dash_layout(length: float, corner: float, dash: float, gap: float) -> list[tuple[float, float]]:
    """Painted intervals along an edge: corner dashes at both ends, equal dashes between, gaps stretched."""
    inner = length - 2.0 * corner
    m = max(int(round((inner - gap) / (dash + gap))), 0)
    g = (inner - m * dash) / (m + 1)
    out = [(0.0, corner)]
    s = corner + g
    for _ in range(m):
        out.append((s, s + dash))
        s += dash + g
    out.append((length - corner, length))
    return out


# --------------------------------------------------------------------------- the scene


@dataclass(frozen=True, eq=False)
class PointLights:
    """Night lights on the ground (landmark lights first, then the distracting ones).

    Attributes:
        pos: (N, 3) ENU at t = 0 [m]. bgr: (N, 3) colour, 0..1. diameter: (N,) [m].
        gain: (N,) brightness (1 = saturated core). velocity: (N, 3) [m/s].
        t_stop: (N,) time a moving light stops [s].
    """

    pos: np.ndarray
    bgr: np.ndarray
    diameter: np.ndarray
    gain: np.ndarray
    velocity: np.ndarray  # (N, 3) [m/s]: moving lights are at pos + velocity * clip(t, 0, t_stop)
    t_stop: np.ndarray    # (N,) [s]

    def at(self, t: float) -> np.ndarray:
        """Positions (N, 3) at scene time ``t`` [s]."""
        return self.pos + self.velocity * np.clip(float(t), 0.0, self.t_stop)[:, None]


@dataclass(frozen=True, eq=False)
class LandingScene:
    """The landing scene (build it with :meth:`build` or :meth:`from_landmarks`).

    Attributes:
        config: the options it was built with.
        layers: ground textures (coarse lakebed, then the pad), day or night versions.
        names: landmark names (cones and FATO/SA corners, table order).
        points: (N, 3) their ENU positions [m].
        cone_points: (M, 3) ENU ground points of the cones (TLOF_*, LIC_*).
        outlines: {"TLOF"|"FATO"|"SA": (4, 2) outer corners (E, N), counter-clockwise}.
        pad_centre: (E, N) of the helipad centre [m]; pad_yaw: its axis direction [rad].
        height: U of the ground plane [m].
    """

    config: LandingSceneConfig
    layers: tuple[GroundTexture, ...]
    names: tuple[str, ...]
    points: np.ndarray
    cone_points: np.ndarray
    outlines: dict[str, np.ndarray]
    pad_centre: np.ndarray
    pad_yaw: float
    height: float
    lights: PointLights | None = field(default=None, repr=False)

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_landmarks(cls, landmarks: Landmarks, origin: GeodeticOrigin, rng: np.random.Generator,
                       cfg: LandingSceneConfig = LandingSceneConfig()) -> LandingScene:
        """Build from a landmark table (lat/lon) and the world frame's origin."""
        from vgnav.geo import LocalFrame
        from vgnav.landmarks import landmarks_enu

        enu = landmarks_enu(landmarks, LocalFrame.from_origin(origin))
        return cls.build(tuple(landmarks.names), enu, rng, cfg)

    @classmethod
    def build(cls, names: Sequence[str], points_enu: np.ndarray, rng: np.random.Generator,
              cfg: LandingSceneConfig = LandingSceneConfig()) -> LandingScene:
        """Build the scene procedurally (deterministic given ``rng``; ~2-4 s).

        Args:
            names: landmark names of the AFRC table (``TLOF_1..7``, ``LIC_1..5``,
                ``FATO_NE|NW|SW|SE``, ``SA_NE|NW|SW|SE``).
            points_enu: (N, 3) their positions in the world ENU frame [m].
            rng: the random generator every procedural choice draws from.
            cfg: options.

        Raises:
            VgnavError: if a TLOF/FATO/SA corner landmark is missing.
        """
        names = tuple(str(n) for n in names)
        pts = np.asarray(points_enu, float).reshape(-1, 3)
        if len(names) != pts.shape[0]:
            raise VgnavError(f"landing scene: {len(names)} landmark names for {pts.shape[0]} points")
        idx = {n: i for i, n in enumerate(names)}
        missing = [n for n in _TLOF_CORNERS + _FATO_CORNERS + _SA_CORNERS if n not in idx]
        if missing:
            raise VgnavError(f"landing scene needs the AFRC helipad corners; missing {', '.join(missing)}")
        outlines = {}
        for key, corner_names in (("TLOF", _TLOF_CORNERS), ("FATO", _FATO_CORNERS), ("SA", _SA_CORNERS)):
            q = pts[[idx[n] for n in corner_names], :2]
            outlines[key] = q[_quad_order(q)]
        corners = np.concatenate(list(outlines.values()))
        centre = corners.mean(axis=0)
        phi = np.arctan2(corners[:, 1] - centre[1], corners[:, 0] - centre[0]) - math.pi / 4
        yaw = float(np.angle(np.mean(np.exp(4j * phi)))) / 4.0   # pad axis, modulo 90 deg
        height = float(np.mean(pts[:, 2]))
        is_cone = np.array([n.startswith(("TLOF_", "LIC_")) for n in names])
        is_mark = is_cone | np.array([n.startswith(("FATO_", "SA_")) for n in names])
        cones = pts[is_cone]
        lic = pts[[n.startswith("LIC_") for n in names], :2]
        toward = centre - lic.mean(axis=0) if lic.size else np.array([-1.0, 0.0])
        toward /= max(np.linalg.norm(toward), 1e-9)

        builder = _Builder(cfg, rng, centre, yaw, pts[:, :2], outlines, toward, height)
        coarse, fine, lights = builder.run()
        scene = cls(config=cfg, layers=(coarse, fine), names=tuple(n for n, m in zip(names, is_mark) if m),
                    points=pts[is_mark].copy(), cone_points=cones.copy(), outlines=outlines,
                    pad_centre=centre, pad_yaw=yaw, height=height,
                    lights=cls._landmark_lights(names, pts, is_mark, cfg, lights) if cfg.night else None)
        for layer in scene.layers:   # build every mip level and the mean now (thread-safe rendering later)
            layer.mip(14)
            _ = layer.mean_bgr
        return scene

    @staticmethod
    def _landmark_lights(names, pts, is_mark, cfg, distract: PointLights) -> PointLights:
        colours = {"TLOF_": (0.35, 1.0, 0.35), "LIC_": (0.85, 0.95, 1.0), "FATO_": (0.3, 0.85, 1.0),
                   "SA_": (0.3, 0.85, 1.0)}
        sel = [i for i in range(len(names)) if is_mark[i]]
        bgr = np.array([next(v for k, v in colours.items() if names[i].startswith(k)) for i in sel])
        n = len(sel)
        own = PointLights(pts[sel].copy(), bgr, np.full(n, cfg.light_diameter), np.full(n, 1.0),
                      np.zeros((n, 3)), np.zeros(n))
        return PointLights(*(np.concatenate([getattr(own, f), getattr(distract, f)])
                         for f in ("pos", "bgr", "diameter", "gain", "velocity", "t_stop")))

    # -- queries -----------------------------------------------------------------------
    def landmark_points(self) -> tuple[tuple[str, ...], np.ndarray]:
        """The landmarks the front-end should find: names and (N, 3) ENU [m] (cones + FATO/SA corners)."""
        return self.names, self.points.copy()

    # -- rendering -----------------------------------------------------------------------
    def render_ground(self, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
        """The ground layers and sky only (no cones or lights), BGR uint8."""
        cfg = self.config
        sky = cfg.night_sky_bgr if cfg.night else cfg.day_sky_bgr
        return render_ground(self.layers, camera, world_T_cam, sky_bgr=sky,
                             background_bgr=self.layers[0].mean_bgr)

    def render(self, camera: PinholeCamera, world_T_cam: np.ndarray, t: float = 0.0,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """Render the scene seen by ``camera`` at ``world_T_cam`` (OpenCV camera axes).

        Args:
            camera: intrinsics, distortion and culling planes.
            world_T_cam: (4, 4) camera pose in world ENU.
            t: scene time [s] (moves the one driving car at night).
            rng: if given, night lights flicker by a few per cent (drawn from it).

        Returns:
            (height, width, 3) uint8 BGR.
        """
        img = self.render_ground(camera, world_T_cam)
        if self.config.night:
            L = self.lights
            pos = L.at(t)
            gain = L.gain if rng is None else L.gain * (1.0 + 0.04 * rng.standard_normal(L.gain.shape))
            _draw_lights(img, camera, world_T_cam, pos, L.bgr, L.diameter, gain, self.config)
        else:
            _draw_cones(img, camera, world_T_cam, self.cone_points, self.config)
        return img


@dataclass(frozen=True)
class LandingSceneFactory:
    """``scene_factory`` for :class:`vgnav.sim.camera_sim.CameraGenerator`: the AFRC landing scene.

    Called as ``factory(ctx, rng)`` with the simulator's :class:`~vgnav.sim.simulate.SimContext`.
    """

    config: LandingSceneConfig = LandingSceneConfig()

    def __call__(self, ctx: Any, rng: np.random.Generator) -> LandingScene:
        from vgnav.sim.scenarios import scenario_landmarks

        lm = scenario_landmarks(ctx.config.scenario)
        if lm is None:
            raise VgnavError(f"the landing scene needs landmarks; scenario "
                             f"'{ctx.config.scenario.value}' has none")
        return LandingScene.from_landmarks(lm, ctx.origin, rng, self.config)


# --------------------------------------------------------------------------- sprites


def _sprite_geometry(camera, world_T_cam, pos, diameter, min_radius):
    """Pixels (K, 2), radii (K,) [px] and indices of the sprites that can touch the image."""
    uv, ok = project_world(camera, world_T_cam, pos, margin_px=-30.0)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return uv[:0], np.zeros(0), idx
    T = np.asarray(world_T_cam, float)
    z = ((pos[idx] - T[:3, 3]) @ T[:3, :3])[:, 2]
    r = np.maximum(0.5 * np.asarray(diameter)[idx] * math.sqrt(camera.fx * camera.fy) / z, min_radius)
    return uv[idx], r, idx


def _patch(img, u, v, reach):
    h, w = img.shape[:2]
    c0, c1 = max(int(math.floor(u - reach)), 0), min(int(math.ceil(u + reach)) + 1, w)
    r0, r1 = max(int(math.floor(v - reach)), 0), min(int(math.ceil(v + reach)) + 1, h)
    if c1 <= c0 or r1 <= r0:
        return None
    d = np.hypot(np.arange(c0, c1, dtype=np.float32)[None, :] - u,
                 np.arange(r0, r1, dtype=np.float32)[:, None] - v)
    return (slice(r0, r1), slice(c0, c1)), d


def _draw_cones(img, camera, world_T_cam, cones, cfg) -> None:
    """Orange discs, darker toward the rim, centred on each cone's projection."""
    uv, radius, _ = _sprite_geometry(camera, world_T_cam, cones, np.full(len(cones), cfg.cone_diameter),
                                     0.5 * cfg.min_sprite_diameter)
    order = np.argsort(-radius)  # far (small) cones last, over near ones
    for k in order:
        (u, v), r = uv[k], float(radius[k])
        p = _patch(img, u, v, r + 1.0)
        if p is None:
            continue
        sl, d = p
        a = np.clip(r + 0.5 - d, 0.0, 1.0)[..., None]
        col = np.empty(d.shape + (3,), np.float32)
        col[...] = (15.0, 70.0, 235.0)                       # BGR orange
        col *= (1.0 - 0.35 * np.clip(d / r, 0, 1) ** 2)[..., None]  # darker rim
        patch = img[sl].astype(np.float32)
        img[sl] = np.rint(patch * (1 - a) + col * a).astype(np.uint8)


def _draw_lights(img, camera, world_T_cam, pos, bgr, diameter, gain, cfg) -> None:
    """Saturated cores with a coloured Gaussian glow, added to the image."""
    uv, radius, idx = _sprite_geometry(camera, world_T_cam, pos, diameter, cfg.min_light_radius)
    for k, i in enumerate(idx):
        (u, v), r = uv[k], float(radius[k])
        sigma = 0.6 * r + 1.5
        p = _patch(img, u, v, r + 3.5 * sigma)
        if p is None:
            continue
        sl, d = p
        core = np.clip(r + 0.5 - d, 0.0, 1.0)
        glow = np.exp(-0.5 * (d / sigma) ** 2)
        c = np.asarray(bgr[i], np.float32)
        add = gain[i] * 255.0 * (core[..., None] * (0.6 + 0.8 * c) + 0.45 * glow[..., None] * c)
        img[sl] = np.clip(img[sl].astype(np.float32) + add, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- procedural builder


class _Builder:
    """Builds the two ground layers and the distracting lights."""

    def __init__(self, cfg, rng, centre, yaw, landmarks_en, outlines, toward, height) -> None:
        self.cfg, self.rng, self.centre, self.yaw = cfg, rng, np.asarray(centre, float), yaw
        self.height = height
        self.lm = landmarks_en
        self.outlines = outlines
        self.toward = toward
        self.axes = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
        self.half_concrete = 0.5 * cfg.concrete_slabs * SLAB_SIZE_M
        self.objects: list[tuple[np.ndarray, float]] = []   # (centre EN, radius) of placed clutter
        self.light_pos: list = []
        self.light_bgr: list = []
        self.light_d: list = []
        self.moving: list = []   # lights of the driving car: (EN, bgr, diameter, velocity EN, t_stop)

    def _pad_xy(self, en: np.ndarray) -> np.ndarray:
        return (np.asarray(en, float) - self.centre) @ self.axes.T

    def run(self) -> tuple[GroundTexture, GroundTexture, PointLights]:
        cfg, rng = self.cfg, self.rng
        n = int(round(cfg.coarse_size / cfg.coarse_gsd))
        cc = self.centre + self.toward * cfg.coarse_lookahead
        coarse = _Canvas(None, cc[0] - n * cfg.coarse_gsd / 2, cc[1] + n * cfg.coarse_gsd / 2, cfg.coarse_gsd)
        g = _noise((n, n), [600, 160, 40, 10, 3], [10, 7, 5, 3, 2.5], rng)
        m = max(n // 8, 4)   # darker (damper) patches, built at 1/8 resolution
        patches = _noise((m, m), [250 * m / n, 60 * m / n], [1.0, 0.6], rng)
        g -= cv2.resize(9.0 * np.clip(patches - 0.8, 0, 1.5), (n, n), interpolation=cv2.INTER_LINEAR)
        g += 188.0
        coarse.img = _lakebed(g)
        del g, patches
        self._cracks_and_tracks(coarse, cfg.n_cracks, cfg.n_tracks, scale=1.0)
        fine = self._fine_base(coarse)
        self._far_clutter(coarse)
        self._concrete(fine)
        self._near_clutter(fine)
        night_fine = fine.img.copy() if cfg.night else None
        self._paint(fine)
        lights = self._distractor_lights()
        if cfg.night:
            coarse.img = self._darken(coarse.img)
            fine.img = self._darken(night_fine)
        layers = [GroundTexture(c.img, c.east0, c.north0, c.gsd, height=self.height) for c in (coarse, fine)]
        return layers[0], layers[1], lights

    def _darken(self, img: np.ndarray) -> np.ndarray:
        tint = np.diag(np.array([1.25, 1.0, 0.8]) * self.cfg.night_brightness)
        return cv2.transform(img, tint)

    # -- lakebed ---------------------------------------------------------------------------
    def _cracks_and_tracks(self, cv: _Canvas, n_cracks: int, n_tracks: int, scale: float) -> None:
        rng = self.rng
        h, w = cv.img.shape[:2]
        ext = np.array([cv.east0, cv.north0 - h * cv.gsd, cv.east0 + w * cv.gsd, cv.north0])
        for _ in range(n_cracks):
            start = rng.uniform(ext[:2], ext[2:])
            steps = rng.normal(0, 1, (int(rng.integers(4, 14)), 2)) * scale * rng.uniform(2, 8)
            cv.polyline(start + np.cumsum(steps, axis=0), -rng.uniform(8, 18))
        for _ in range(n_tracks):
            start = rng.uniform(ext[:2], ext[2:])
            heading = rng.uniform(0, 2 * math.pi)
            length = rng.uniform(0.3, 1.0) * (ext[2] - ext[0]) * 0.5
            s = np.linspace(0, length, 200)
            hd = heading + rng.normal(0, 0.6) * np.sin(s / length * math.pi * rng.uniform(0.5, 2))
            path = start + np.column_stack([np.cumsum(np.cos(hd)), np.cumsum(np.sin(hd))]) * (length / 200)
            nrm = np.column_stack([-np.sin(hd), np.cos(hd)])
            delta = -rng.uniform(4, 9)
            for side in (-0.8, 0.8):
                cv.polyline(path + side * nrm, delta, max(1, int(round(0.25 / cv.gsd))) if scale < 1 else 1)

    def _fine_base(self, coarse: _Canvas) -> _Canvas:
        cfg, rng = self.cfg, self.rng
        n = int(round(cfg.fine_size / cfg.fine_gsd))
        fine = _Canvas(None, self.centre[0] - n * cfg.fine_gsd / 2, self.centre[1] + n * cfg.fine_gsd / 2,
                       cfg.fine_gsd)
        # Resample the lakebed (affine: fine texel -> coarse texel) so both layers match at the seam.
        ratio = cfg.fine_gsd / cfg.coarse_gsd
        ox = (fine.east0 - coarse.east0) / coarse.gsd - 0.5 + 0.5 * ratio
        oy = (coarse.north0 - fine.north0) / coarse.gsd - 0.5 + 0.5 * ratio
        M = np.array([[ratio, 0.0, ox], [0.0, ratio, oy]])
        base = cv2.warpAffine(coarse.img, M, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REFLECT)
        det = _noise((n, n), [25, 6, 2], [3.0, 2.5, 2.0], rng)
        fine.img = cv2.add(base, cv2.merge([det, det, det]), dtype=cv2.CV_8U)
        del det, base
        self._cracks_and_tracks(fine, 4 * self.cfg.n_cracks, 6, scale=0.08)
        return fine

    # -- concrete and paint ----------------------------------------------------------------------
    def _concrete(self, fine: _Canvas) -> None:
        """Concrete square of slabs, drawn axis-aligned in the pad frame and warped into the layer."""
        cfg, rng, gsd = self.cfg, self.rng, fine.gsd
        hc = self.half_concrete
        H = hc + 4 * gsd
        m = int(math.ceil(2 * H / gsd))
        xs = (-H + (np.arange(m, dtype=np.float32) + 0.5) * gsd)   # pad x of each column
        ys = (H - (np.arange(m, dtype=np.float32) + 0.5) * gsd)    # pad y of each row
        k = cfg.concrete_slabs
        shades = rng.normal(0.0, 4.0, (k + 2, k + 2)).astype(np.float32)
        ix = np.clip(np.floor(xs / SLAB_SIZE_M).astype(np.int32) + k // 2 + 1, 0, k + 1)
        iy = np.clip(np.floor(ys / SLAB_SIZE_M).astype(np.int32) + k // 2 + 1, 0, k + 1)
        g = shades[iy[:, None], ix[None, :]] + _noise((m, m), [12, 3, 1.2], [2.0, 2.0, 2.5], rng)

        def joint(v):  # 1 on a 3 cm joint line, anti-aliased
            return np.clip((0.015 - np.abs(v - SLAB_SIZE_M * np.round(v / SLAB_SIZE_M))) / gsd + 0.5, 0, 1)

        g -= 45.0 * np.maximum(joint(ys)[:, None], joint(xs)[None, :])
        g += 166.0
        colour = cv2.merge([cv2.convertScaleAbs(g, alpha=t) for t in (0.97, 0.98, 1.0)])
        inside = np.clip((hc - np.abs(xs)) / gsd + 0.5, 0, 1)
        alpha = np.minimum(np.clip((hc - np.abs(ys)) / gsd + 0.5, 0, 1)[:, None], inside[None, :])
        # Fine texel (c, r) -> pad image (j, i): affine, composed by hand.
        A = self.axes
        e0 = fine.east0 + 0.5 * gsd - self.centre[0]
        n0 = fine.north0 - 0.5 * gsd - self.centre[1]
        x0, y0 = A[0, 0] * e0 + A[0, 1] * n0, A[1, 0] * e0 + A[1, 1] * n0
        M = np.array([[A[0, 0], -A[0, 1], x0 / gsd + H / gsd - 0.5],
                      [-A[1, 0], A[1, 1], -y0 / gsd + H / gsd - 0.5]])
        size = (fine.img.shape[1], fine.img.shape[0])
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        col = cv2.warpAffine(colour, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        a = cv2.warpAffine(alpha, M, size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        rows, cols = np.flatnonzero(a.any(axis=1)), np.flatnonzero(a.any(axis=0))
        sl = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        aa = a[sl][..., None]
        fine.img[sl] = np.rint(fine.img[sl] * (1.0 - aa) + col[sl] * aa).astype(np.uint8)

    def _paint(self, fine: _Canvas) -> None:
        cfg = self.cfg
        white = (236.0, 238.0, 240.0)
        w = cfg.paint_width
        for key, quad in self.outlines.items():
            cen = quad.mean(axis=0)
            for j in range(4):
                a, b = quad[j], quad[(j + 1) % 4]
                d = b - a
                length = float(np.linalg.norm(d))
                d = d / length
                nrm = np.array([-d[1], d[0]])
                if np.dot(cen - a, nrm) < 0:
                    nrm = -nrm
                if key == "TLOF":
                    spans = [(0.0, length)]
                elif key == "FATO":
                    spans = _dash_layout(length, cfg.fato_corner_dash, cfg.fato_dash, cfg.fato_gap)
                else:
                    spans = _dash_layout(length, cfg.sa_corner_dash, cfg.sa_dash, cfg.sa_gap)
                for s0, s1 in spans:
                    fine.fill(np.array([a + s0 * d, a + s1 * d, a + s1 * d + w * nrm, a + s0 * d + w * nrm]),
                              white)
        # The "H": strokes along the approach axis (the pad axis closest to it).
        ax = self.axes
        along = 0 if abs(np.dot(ax[0], self.toward)) >= abs(np.dot(ax[1], self.toward)) else 1
        yaw = math.atan2(ax[along, 1], ax[along, 0])
        c = self.centre
        for x0, x1, y0, y1 in ((-1.5, 1.5, 0.5, 0.9), (-1.5, 1.5, -0.9, -0.5), (-0.2, 0.2, -0.5, 0.5)):
            fine.fill(_rect(c[0], c[1], 0, 0, yaw, x0, x1, y0, y1), white)

    # -- clutter ---------------------------------------------------------------------------
    def _free(self, en: np.ndarray, radius: float, near: bool) -> bool:
        """Can an object of ``radius`` go at ``en``? (clear of landmarks, concrete, other objects)."""
        cfg = self.cfg
        if np.min(np.hypot(*(self.lm - en).T)) < cfg.clutter_clearance + radius:
            return False
        xy = self._pad_xy(en)
        if near and np.max(np.abs(xy)) < self.half_concrete + radius + 1.0:
            return False
        if not near and np.max(np.abs(en - self.centre)) < 0.5 * cfg.fine_size + radius + 5.0:
            return False
        return all(np.hypot(*(c - en)) > r + radius + 0.5 for c, r in self.objects)

    def _place(self, radius: float, near: bool, sampler, tries: int = 200) -> np.ndarray | None:
        for _ in range(tries):
            en = sampler()
            if self._free(en, radius, near):
                self.objects.append((en, radius))
                return en
        return None

    def _vehicle(self, cv: _Canvas, en: np.ndarray, yaw: float, length: float, width: float,
                 truck: bool) -> None:
        rng = self.rng
        palette = [(235, 235, 235), (190, 190, 195), (35, 35, 40), (40, 40, 170), (150, 80, 30),
                   (60, 120, 60)]
        body = np.array(palette[int(rng.integers(len(palette)))], float)
        sh = _SUN * 1.6
        cv.shade(_rect(en[0] + sh[0], en[1] + sh[1], length, width, yaw), 0.55)
        if truck:
            cv.fill(_rect(en[0], en[1], length, width, yaw, -length / 2, 0.22 * length), (215, 218, 220))
            cv.fill(_rect(en[0], en[1], length, width * 0.95, yaw, 0.25 * length, length / 2), body)
            cv.fill(_rect(en[0], en[1], length, width * 0.8, yaw, 0.38 * length, 0.46 * length), (45, 40, 35))
            return
        cv.fill(_rect(en[0], en[1], length, width, yaw), body)
        dark = (45, 40, 35)
        cv.fill(_rect(en[0], en[1], length, width * 0.82, yaw, 0.12 * length, 0.3 * length), dark)
        cv.fill(_rect(en[0], en[1], length, width * 0.82, yaw, -0.36 * length, -0.24 * length), dark)
        cv.fill(_rect(en[0], en[1], length, width * 0.8, yaw, -0.24 * length, 0.12 * length),
                np.clip(body * 1.08 + 8, 0, 255))
        if len(self.light_pos) < 4 * self.cfg.n_distractor_lights:
            self._add_vehicle_lights(en, yaw, length, width)

    def _add_vehicle_lights(self, en, yaw, length, width, moving=None) -> None:
        c, s = math.cos(yaw), math.sin(yaw)
        fwd, left = np.array([c, s]), np.array([-s, c])
        for side in (-0.35, 0.35):
            for p, bgr, dia in ((en + 0.5 * length * fwd + side * width * left, (0.9, 0.97, 1.0), 0.25),
                                (en - 0.5 * length * fwd + side * width * left, (0.15, 0.15, 1.0), 0.15)):
                if moving is None:
                    self._light(p, bgr, dia)
                else:
                    self.moving.append((p, bgr, dia) + moving)

    def _light(self, en, bgr, diameter) -> None:
        self.light_pos.append([en[0], en[1], self.height])
        self.light_bgr.append(bgr)
        self.light_d.append(diameter)

    def _near_clutter(self, fine: _Canvas) -> None:
        cfg, rng = self.cfg, self.rng
        half = 0.5 * cfg.fine_size - 6.0

        def sampler():
            return self.centre + rng.uniform(-half, half, 2)

        for i in range(cfg.n_vehicles):
            truck = i % 4 == 3
            length, width = (7.5, 2.5) if truck else (rng.uniform(4.2, 5.2), rng.uniform(1.75, 1.95))
            en = self._place(0.5 * math.hypot(length, width) + 1.0, True, sampler)
            if en is not None:
                self._vehicle(fine, en, rng.uniform(0, 2 * math.pi), length, width, truck)
        for _ in range(cfg.n_sheds):
            L, W = rng.uniform(5, 10), rng.uniform(3.5, 6)
            en = self._place(0.5 * math.hypot(L, W) + 2.0, True, sampler)
            if en is None:
                continue
            yaw = self.yaw + rng.choice([0, math.pi / 2]) + rng.normal(0, 0.05)
            sh = _SUN * 3.0
            fine.shade(_rect(en[0] + sh[0], en[1] + sh[1], L, W, yaw), 0.5)
            base = rng.uniform(120, 200)
            fine.fill(_rect(en[0], en[1], L, W, yaw, y0=-W / 2, y1=0.0), (base * 0.9, base * 0.92, base))
            fine.fill(_rect(en[0], en[1], L, W, yaw, y0=0.0, y1=W / 2),
                      (base * 0.6, base * 0.62, base * 0.66))
            fine.fill(_rect(en[0], en[1], L, 0.12, yaw), (base * 0.4,) * 3)
            self._light(en + _rect(0, 0, L, W, yaw)[0] * 0.98, (0.45, 0.85, 1.0), 0.3)
        for _ in range(cfg.n_fences):
            self._fence(fine)

    def _fence(self, fine: _Canvas) -> None:
        cfg, rng = self.cfg, self.rng
        half = 0.5 * cfg.fine_size - 3.0
        for _ in range(100):
            a = self.centre + rng.uniform(-half, half, 2)
            heading = self.yaw + rng.choice([0.0, 0.5, 1.0, 1.5]) * math.pi + rng.normal(0, 0.03)
            length = rng.uniform(15, 45)
            d = np.array([math.cos(heading), math.sin(heading)])
            b = a + length * d
            pts = a + np.linspace(0, 1, 40)[:, None] * (b - a)
            if np.max(np.abs(b - self.centre)) > half:
                continue
            if all(self._free(p, 0.5, True) for p in pts):
                break
        else:
            return
        s = 0.0
        while s < length:
            p = a + s * d
            fine.fill(_rect(p[0], p[1], 0.18, 0.18, heading), (45, 45, 50))
            fine.fill(_rect(p[0], p[1], 0, 0, heading, 0.3, min(1.1, length - s), -0.04, 0.04), (70, 72, 78))
            s += 1.4
        for p in pts[::4]:
            self.objects.append((p, 0.5))

    def _far_clutter(self, coarse: _Canvas) -> None:
        cfg, rng = self.cfg, self.rng
        back = -self.toward
        side = np.array([-back[1], back[0]])

        def behind():  # behind the pad as seen on the approach, 100-800 m away
            return self.centre + back * rng.uniform(90, 800) + side * rng.uniform(-500, 500)

        def anywhere():
            h = 0.5 * cfg.coarse_size - 20
            return self.centre + self.toward * cfg.coarse_lookahead + rng.uniform(-h, h, 2)

        # A road toward the pad, with a dashed centre line and street lamps.
        start = self.centre + back * 0.5 * cfg.fine_size * 1.6 + side * 25.0
        end = start + back * 900.0 + side * 120.0
        d = (end - start) / np.linalg.norm(end - start)
        yaw = math.atan2(d[1], d[0])
        length = float(np.linalg.norm(end - start))
        mid = 0.5 * (start + end)
        for s0 in np.arange(0.0, length, 40.0):   # in pieces (small bounding boxes), overlapping
            p = start + s0 * d
            coarse.fill(_rect(p[0], p[1], 0, 0, yaw, 0.0, min(41.0, length - s0), -4.0, 4.0), (75, 75, 80))
        for s in np.arange(0, length, 12.0):
            p = start + s * d
            coarse.fill(_rect(p[0], p[1], 0, 0, yaw, 0, 3.0, -0.1, 0.1), (40, 190, 220))
        for s in np.arange(20, length, 60.0):
            self._light(start + s * d + 5.0 * np.array([-d[1], d[0]]), (0.2, 0.6, 1.0), 0.5)
        self.objects += [(start + s0 * d, 7.0) for s0 in np.arange(0.0, length, 8.0)]
        # The driving car (only its lights show, at night): 6 m/s toward the pad, stops at the road's end.
        speed = 6.0
        self._add_vehicle_lights(end - 2.0 * np.array([-d[1], d[0]]), yaw + math.pi, 4.5, 1.8,
                                 moving=(-speed * d, (length - 10.0) / speed))
        for i in range(cfg.n_buildings):
            L, W = rng.uniform(12, 70), rng.uniform(10, 40)
            en = self._place(0.5 * math.hypot(L, W) + 3.0, False, behind)
            if en is None:
                continue
            byaw = self.yaw + rng.choice([0, math.pi / 2]) + rng.normal(0, 0.03)
            sh = _SUN * rng.uniform(5, 12)
            coarse.shade(_rect(en[0] + sh[0], en[1] + sh[1], L, W, byaw), 0.5)
            roof = np.array([rng.uniform(150, 235)] * 3) * np.array([1.0, 0.99, rng.uniform(0.95, 1.02)])
            coarse.fill(_rect(en[0], en[1], L, W, byaw), roof * 0.7)
            coarse.fill(_rect(en[0], en[1], L - 1.2, W - 1.2, byaw), roof)
            for _ in range(int(rng.integers(0, 5))):
                off = rng.uniform(-0.35, 0.35, 2) * np.array([L, W])
                c = en + _rect(0, 0, 0, 0, byaw, off[0], off[0], off[1], off[1])[0]
                coarse.fill(_rect(c[0], c[1], rng.uniform(2, 5), rng.uniform(2, 4), byaw), roof * 0.55)
            if i % 3 == 0:
                corner = _rect(en[0], en[1], L + 3, W + 3, byaw)
                for t in np.linspace(0.1, 0.9, 4):
                    self._light(corner[0] + t * (corner[1] - corner[0]), (0.4, 0.8, 1.0), 0.6)
        for _ in range(cfg.n_far_vehicles):
            truck = rng.random() < 0.2
            length, width = (8.0, 2.5) if truck else (4.6, 1.85)
            en = self._place(0.5 * length + 0.5, False, anywhere if rng.random() < 0.4 else behind)
            if en is not None:
                self._vehicle(coarse, en, rng.uniform(0, 2 * math.pi), length, width, truck)

    def _distractor_lights(self) -> PointLights:
        """``n_distractor_lights`` static lights chosen at random, plus the driving car's."""
        allpos = np.asarray(self.light_pos, float).reshape(-1, 3)
        near = np.flatnonzero(np.max(np.abs(allpos[:, :2] - self.centre), axis=1) < 0.5 * self.cfg.fine_size)
        far = np.setdiff1d(np.arange(allpos.shape[0]), near)
        want = self.cfg.n_distractor_lights
        k_near = min(near.size, (want + 1) // 2)          # half of them around the pad (in view)
        k_far = min(far.size, want - k_near)
        keep = np.sort(np.concatenate([self.rng.choice(near, k_near, replace=False),
                                       self.rng.choice(far, k_far, replace=False)]).astype(int))
        pos = allpos[keep]
        bgr = np.asarray(self.light_bgr, float).reshape(-1, 3)[keep]
        dia = np.asarray(self.light_d, float)[keep]
        vel, stop = np.zeros((keep.size, 3)), np.zeros(keep.size)
        if self.moving:
            m = self.moving
            pos = np.vstack([pos, [[p[0], p[1], self.height] for p, *_ in m]])
            bgr = np.vstack([bgr, [b for _, b, *_ in m]])
            dia = np.concatenate([dia, [x[2] for x in m]])
            vel = np.vstack([vel, [[x[3][0], x[3][1], 0.0] for x in m]])
            stop = np.concatenate([stop, [x[4] for x in m]])
        return PointLights(pos, bgr, dia, self.rng.uniform(0.5, 1.0, dia.size), vel, stop)
