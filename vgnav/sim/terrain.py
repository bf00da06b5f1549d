"""Procedural nadir ground for the survey flight: a land-cover layout painted into a texture.

:func:`build_terrain` draws a :class:`TerrainSpec` (the *layout*: a rotated grid of
section roads, a highway, a river, blocks of farmland split into fields, villages,
industrial estates, orchards, solar farms, forests, scrub and lakes, plus
buildings, trees, parked cars and road markings, each with its appearance) and
paints it with :func:`paint` into a north-up BGR raster and a :class:`LandCover`
label raster on the same grid. Surfaces are closed-form functions of the ENU
position (crop rows, tramlines, furrows, windrows, orchard and solar grids,
value noise sampled from world-anchored lattices), so the same layout can be
painted at any ground sampling distance: the satellite rendition
(:mod:`vgnav.sim.satmap_sim`) repaints it with another season and sun.
Repetitive, genuinely hard areas are there on purpose: large uniform fields
(block-sized, faint rows, regular tramlines), orchards and solar farms.

Frames and rasters: world ENU [m], ground = plane U = 0. Raster row 0 is the north
edge, column 0 the west edge; pixel (c, r) centre = (east0 + (c + .5) gsd,
north0 - (r + .5) gsd) (the :class:`vgnav.vision.render.GroundTexture` convention).
Sun azimuth: compass degrees (clockwise from north) of the direction *to* the sun.

This module is the public face: :class:`TerrainScene`, :func:`build_terrain`,
:class:`SurveyTerrainFactory` and the extent helpers; it re-exports the data model
(:mod:`vgnav.sim.terrain_spec`), the layout generator
(:mod:`vgnav.sim.terrain_layout`) and the painter (:mod:`vgnav.sim.terrain_paint`,
surface models in :mod:`vgnav.sim.terrain_surfaces`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vgnav.errors import VgnavError
from vgnav.sim import terrain_spec as _spec
from vgnav.sim.terrain_layout import generate_layout
from vgnav.sim.terrain_paint import paint, paint_bands
from vgnav.sim.terrain_spec import (
    District, LandCover, Surface, TerrainConfig, TerrainSpec, _check_extent, _grid_shape,
)
from vgnav.vision.camera import PinholeCamera
from vgnav.vision.render import GroundTexture, render_ground

__all__ = ["DEFAULT_TERRAIN_GSD", "District", "LandCover", "Surface", "SurveyTerrainFactory", "TerrainConfig",
           "TerrainScene", "TerrainSpec", "build_terrain", "generate_layout", "paint", "paint_bands",
           "path_extent", "view_radius"]

DEFAULT_TERRAIN_GSD = 0.26
"""Texture GSD [m/px]: half the 0.52 m/px satellite map (exact 2x area resampling); a 640 px
view at 100-300 m sees 0.15-0.5 m/px (the renderer's mip levels take over above 0.26)."""


# Columns of TerrainSpec.params (defined in vgnav.sim.terrain_spec; re-exported here).
ANG, PA, PB, PC, AMP, PHS, HGT, BRI = (_spec.ANG, _spec.PA, _spec.PB, _spec.PC, _spec.AMP, _spec.PHS,
                                       _spec.HGT, _spec.BRI)


# ----------------------------------------------------------------------------- scene
@dataclass(frozen=True, eq=False)
class TerrainScene:
    """The ground of a survey flight: a north-up texture on U = 0, its labels and layout.

    Attributes:
        texture: the painted ground (:class:`~vgnav.vision.render.GroundTexture`).
        labels: (H, W) uint8 :class:`LandCover` on the texture's grid, or None (user map).
        spec: the layout it was painted from, or None (user map).
    """

    texture: GroundTexture
    labels: np.ndarray | None = None
    spec: TerrainSpec | None = None

    def __post_init__(self) -> None:
        # Build the whole mip chain now: GroundTexture.mip() grows it lazily without a lock,
        # and the camera renders frames from several threads.
        self.texture.mip(32)

    @property
    def layers(self) -> list[GroundTexture]:
        """Ground layers for :func:`vgnav.vision.render.render_ground`."""
        return [self.texture]

    @property
    def extent_en(self) -> tuple[float, float, float, float]:
        return self.texture.extent_en

    @property
    def gsd(self) -> float:
        return self.texture.gsd

    def render(self, camera: PinholeCamera, world_T_cam: np.ndarray, t: float = 0.0,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """Noise-free BGR view of the ground (the scene is static: ``t`` and ``rng`` are unused;
        vignetting and sensor noise belong to the camera model)."""
        return render_ground(self.layers, camera, world_T_cam)

    def label_at(self, east, north) -> np.ndarray:
        """Land cover at ENU points (nearest texel; UNKNOWN outside or without labels)."""
        e, n = np.broadcast_arrays(np.asarray(east, float), np.asarray(north, float))
        out = np.zeros(e.shape, np.uint8)
        if self.labels is None:
            return out
        c, r = self.texture.en_to_pixel(e, n)
        c, r = np.rint(c), np.rint(r)
        h, w = self.labels.shape
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        out[ok] = self.labels[r[ok].astype(int), c[ok].astype(int)]
        return out

    @classmethod
    def from_map_image(cls, image: np.ndarray, east0: float, north0: float, gsd: float) -> TerrainScene:
        """A user-supplied north-up map (BGR or gray uint8) as the ground (no labels, no layout).

        Args:
            image: (H, W, 3) or (H, W) uint8; row 0 = north edge.
            east0, north0: ENU of the outer top-left corner of pixel (0, 0) [m].
            gsd: [m/px].
        """
        return cls(GroundTexture(np.asarray(image), float(east0), float(north0), float(gsd)))


def build_terrain(extent_en: tuple[float, float, float, float], gsd: float = DEFAULT_TERRAIN_GSD,
                  rng: np.random.Generator | None = None,
                  cfg: TerrainConfig = TerrainConfig()) -> TerrainScene:
    """Generate and paint a procedural terrain covering ``extent_en``.

    Args:
        extent_en: (east_min, east_max, north_min, north_max) [m] (see :func:`path_extent`).
        gsd: texture ground sampling distance [m/px].
        rng: the random generator (layout and noise); same seed => identical terrain.
        cfg: layout options.

    Raises:
        VgnavError: bad extent / gsd, or a texture larger than ``cfg.max_pixels``.
    """
    if rng is None:
        raise VgnavError("build_terrain needs an explicit np.random.Generator")
    extent = _check_extent(extent_en)
    if not (math.isfinite(gsd) and gsd > 0):
        raise VgnavError(f"gsd must be a positive number of metres per pixel, got {gsd}")
    H, W = _grid_shape(extent, gsd)
    if H * W > cfg.max_pixels:
        raise VgnavError(f"terrain of {W}x{H} px ({H * W / 1e6:.0f} Mpx) exceeds max_pixels="
                         f"{cfg.max_pixels / 1e6:.0f} Mpx; use a smaller extent or a coarser gsd")
    spec = generate_layout(extent, rng, cfg)
    img, labels = paint(spec, gsd, rng, strip_rows=cfg.strip_rows)
    return TerrainScene(GroundTexture(img, extent[0], extent[3], gsd), labels, spec)


def view_radius(camera: PinholeCamera, height: float, max_tilt_deg: float = 10.0) -> float:
    """Largest horizontal distance [m] from the nadir point to ground seen by a nadir camera.

    Corner rays of ``camera`` at ``height`` [m] above the ground, the optical axis tilted
    up to ``max_tilt_deg`` from vertical in any direction (any yaw).
    """
    corners = np.array([[-0.5, -0.5], [camera.width - 0.5, -0.5], [-0.5, camera.height - 0.5],
                        [camera.width - 0.5, camera.height - 0.5]])
    rays = camera.unproject(corners)
    off = np.hypot(rays[:, 0], rays[:, 1])
    ang = np.arctan(off.max()) + math.radians(max_tilt_deg)
    if ang >= math.radians(85.0):
        raise VgnavError(f"camera corner rays reach {math.degrees(ang):.0f} deg from nadir; "
                         "too wide for a survey")
    return float(height * math.tan(ang))


def path_extent(positions_en: np.ndarray, margin: float) -> tuple[float, float, float, float]:
    """(east_min, east_max, north_min, north_max) [m] of ENU positions (N, >=2), grown by ``margin``."""
    p = np.asarray(positions_en, float)
    if p.ndim != 2 or p.shape[0] == 0 or p.shape[1] < 2 or not np.all(np.isfinite(p[:, :2])):
        raise VgnavError(f"positions must be a finite (N, 2+) array, got shape {p.shape}")
    lo, hi = p[:, :2].min(0) - margin, p[:, :2].max(0) + margin
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


@dataclass(frozen=True, eq=False)
class SurveyTerrainFactory:
    """``scene_factory(ctx, rng)`` for :class:`vgnav.sim.camera_sim.CameraGenerator`: the survey ground.

    Builds the procedural terrain over the flight's horizontal path grown by what the camera
    can see from the highest point (:func:`view_radius`, optical axis tilted up to
    ``max_tilt_deg``), or returns ``user_map`` (``--map``) as it is.

    Attributes:
        camera: the nadir camera (None: grow the path by ``margin_m``).
        config: layout options. gsd: texture GSD [m/px].
        margin_m: margin without a camera [m]. max_tilt_deg: roll/pitch allowance [deg].
        user_map: a :meth:`TerrainScene.from_map_image` scene to render instead.
    """

    camera: PinholeCamera | None = None
    config: TerrainConfig = TerrainConfig()
    gsd: float = DEFAULT_TERRAIN_GSD
    margin_m: float = 400.0
    max_tilt_deg: float = 10.0
    user_map: TerrainScene | None = None

    def extent_for(self, ctx) -> tuple[float, float, float, float]:
        """Ground extent [m] for a :class:`~vgnav.sim.simulate.SimContext` (its truth, duration)."""
        t = np.append(np.arange(0.0, ctx.duration_s, 0.5), ctx.duration_s)
        p = ctx.truth.sample(t).p_W
        margin = (self.margin_m if self.camera is None
                  else view_radius(self.camera, max(float(p[:, 2].max()), 1.0), self.max_tilt_deg))
        return path_extent(p, margin)

    def __call__(self, ctx, rng: np.random.Generator) -> TerrainScene:
        if self.user_map is not None:
            return self.user_map
        return build_terrain(self.extent_for(ctx), self.gsd, rng, self.config)
