"""The downward camera of ``vgnav simulate survey`` and the satellite map written with it.

:class:`SurveyCamera` is a simulator sensor (``cam0``, id 4): it renders the
procedural terrain (:mod:`vgnav.sim.terrain`) — or a user-supplied map
(``--map``) — under the survey flight with a nadir camera (default 640x480,
10 Hz, 70 deg horizontal field of view: 0.22-0.67 m/px at 100-300 m, the
SatLoc paper's UAV GSD range), and writes next to the flight a *different-looking*
satellite rendition of the same ground (:mod:`vgnav.sim.satmap_sim`: another
season, sun and blur, 0.52 m/px, lat/lon tiles with ``tiles.csv``) as
``FLIGHT/map``, referenced from flight.yaml (``map: {path: map, format: tiles}``).
The map's random stream is sensor id 5, so adding it changes no other sensor.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from vgnav.errors import VgnavError
from vgnav.flight import Flight
from vgnav.geo import LocalFrame
from vgnav.sim.camera_sim import CameraGenerator, CameraSimConfig
from vgnav.sim.satmap_sim import SatMapConfig, map_yaml_block, satellite_rendition, write_satellite_tiles
from vgnav.sim.simulate import CAMERA_SENSOR_ID, SATMAP_SENSOR_ID, SimContext, sensor_rng
from vgnav.sim.terrain import SurveyTerrainFactory, TerrainScene
from vgnav.vision.camera import nadir_body_T_cam

__all__ = ["MAP_DIR", "SurveyCamera", "survey_camera", "user_map_scene"]

MAP_DIR = "map"
"""Folder of the simulated satellite map inside the flight directory."""


def user_map_scene(map_dir: str | Path, frame: LocalFrame, gsd: float = 0.3) -> TerrainScene:
    """A user's tiles (``tiles.csv`` folder) resampled into an ENU ground texture about ``frame``."""
    from vgnav.maps.pyramid import resample_source, source_bounds_en
    from vgnav.maps.tiles import read_tiles

    src = read_tiles(map_dir)
    bounds = source_bounds_en(src, frame)
    color, _valid = resample_source(src, frame, gsd, bounds)
    return TerrainScene.from_map_image(color, bounds[0], bounds[3], gsd)


class SurveyCamera:
    """Simulator sensor: nadir camera over the survey ground + the satellite map of that ground.

    Args:
        cfg: the camera (default nadir 640x480 at 10 Hz).
        satmap: how the map rendition differs from the views.
        user_map: a ground scene to fly over instead of the procedural terrain.
    """

    name = "cam0"
    sensor_id = CAMERA_SENSOR_ID

    def __init__(self, cfg: CameraSimConfig, satmap: SatMapConfig = SatMapConfig(),
                 user_map: TerrainScene | None = None) -> None:
        self.cfg = cfg
        self.satmap = satmap
        self.user_map = user_map
        self.gen = CameraGenerator(SurveyTerrainFactory(camera=cfg.camera(), user_map=user_map), cfg)
        self._seed: int | None = None

    def generate(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        if self.user_map is not None:
            e0, e1, n0, n1 = self.user_map.extent_en
            need = SurveyTerrainFactory(camera=self.cfg.camera()).extent_for(ctx)
            if need[0] < e0 or need[1] > e1 or need[2] < n0 or need[3] > n1:
                raise VgnavError(f"--map covers E {e0:.0f}..{e1:.0f} m, N {n0:.0f}..{n1:.0f} m about the origin, "
                                 f"but the survey camera sees E {need[0]:.0f}..{need[1]:.0f}, "
                                 f"N {need[2]:.0f}..{need[3]:.0f} m: use a larger map")
        self._seed = int(ctx.config.seed)
        return self.gen.generate(ctx, rng)

    def describe(self) -> dict[str, Any]:
        d = self.gen.describe()
        d["kind"] = "survey-nadir"
        d["user_map"] = self.user_map is not None
        return d

    def finish(self, flight: Flight) -> Flight:
        """The flight with its ``map:`` entry (the map is written by :meth:`image_writer`)."""
        return replace(flight, extra={**flight.extra, **map_yaml_block(MAP_DIR)})

    def frames(self, flight: Flight | None = None):
        """In-memory frames (the same pixels as written)."""
        return self.gen.frames(flight)

    def map_image(self, flight: Flight) -> tuple[np.ndarray, float, float, float]:
        """The satellite rendition (image, east0, north0, gsd) of this flight's ground."""
        scene = self.gen.frames(flight).scene
        rng = sensor_rng(self._seed if self._seed is not None else 0, SATMAP_SENSOR_ID)
        return satellite_rendition(scene, rng, self.satmap)

    def image_writer(self, flight: Flight, **kw) -> Callable[[Path], None]:
        """Writes the cam0 frames and, beside ``mav0``, the satellite map folder."""
        frames_writer = self.gen.image_writer(flight, **kw)
        frame = LocalFrame.from_origin(flight.origin)

        def write(data_dir: Path) -> None:
            frames_writer(data_dir)
            root = Path(data_dir).parents[2]  # <flight>/mav0/cam0/data -> <flight>
            image, east0, north0, gsd = self.map_image(flight)
            write_satellite_tiles(root / MAP_DIR, image, east0, north0, gsd, frame, self.satmap.tile_px)

        return write


def survey_camera(rate_hz: float = 10.0, resolution: tuple[int, int] = (640, 480), fov_h_deg: float = 70.0,
                  map_path: str | Path | None = None, origin_frame: LocalFrame | None = None,
                  **camera_options: Any) -> SurveyCamera:
    """The nadir camera of ``vgnav simulate survey`` (square pixels; ``map_path``: fly over those tiles)."""
    import math

    w, h = resolution
    fov_v = math.degrees(2 * math.atan(math.tan(math.radians(fov_h_deg) / 2) * h / w))
    cfg = CameraSimConfig(rate_hz=rate_hz, resolution=(int(w), int(h)), fov_h_deg=fov_h_deg, fov_v_deg=fov_v,
                          body_T_cam=nadir_body_T_cam(), **camera_options)
    user = None
    if map_path is not None:
        if origin_frame is None:
            raise VgnavError("a user map needs the world frame origin")
        user = user_map_scene(map_path, origin_frame)
    return SurveyCamera(cfg, user_map=user)
