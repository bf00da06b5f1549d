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

The ground layers are painted by :mod:`vgnav.sim.helipad_paint` (raster primitives
in :mod:`vgnav.sim.helipad_canvas`); this module holds the options, the scene
(construction from the landmark table, sprite and light rendering) and the
camera simulator's factory.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgnav.errors import VgnavError
from vgnav.flight import GeodeticOrigin, Landmarks
from vgnav.sim.helipad_paint import SLAB_SIZE_M, PointLights, _Builder
from vgnav.vision.camera import PinholeCamera
from vgnav.vision.render import GroundTexture, project_world, render_ground

__all__ = ["LandingScene", "LandingSceneConfig", "LandingSceneFactory", "PointLights", "SLAB_SIZE_M"]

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


def _quad_order(pts: np.ndarray) -> np.ndarray:
    """Indices ordering four corners counter-clockwise around their centroid."""
    c = pts.mean(axis=0)
    return np.argsort(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]))


# --------------------------------------------------------------------------- the scene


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
