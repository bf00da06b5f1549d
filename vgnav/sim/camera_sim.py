"""Simulated forward camera: frames rendered from the ground truth, with exposure changes and noise.

:class:`CameraGenerator` is a simulator sensor (``name = "cam0"``, ``sensor_id =``
:data:`~vgnav.sim.simulate.CAMERA_SENSOR_ID`). ``generate`` plans the frames
(stamps at ``rate_hz`` on the flight's clock, file names ``<stamp_ns>.png``, the
camera pose of each frame ``world_T_cam = world_T_body(t) @ body_T_cam`` from
``ctx.truth``, the exposure gains) and builds the scene; the pixels are rendered
only when the flight is written (``write_flight(..., image_writer=gen.image_writer(flight))``)
or read from memory (:class:`RenderedFrames`, ``gen.frames(flight)``). Both
paths call :func:`render_frame`, so a frame is the same array either way.

Sensor model of frame i (all in digital numbers, DN, 0..255):

1. the scene renders BGR (the scene may use the frame's generator, e.g. night-light flicker);
2. mono sensor (default): BGR -> gray (OpenCV's BT.601 weights);
3. exposure: times ``gain_i`` (a slow Ornstein-Uhlenbeck drift of log-gain with stationary
   std ``exposure_jitter`` and time constant ``exposure_tau_s``, plus auto-exposure steps
   at ``exposure_step_rate_hz`` of log-size ~ N(0, ``exposure_step``), drawn once per flight);
4. vignetting: times ``1 - vignetting * (r / r_corner)^2`` (r from the principal point);
5. noise: Gaussian with variance ``noise_sigma^2 + shot_noise * signal`` (read + shot noise);
6. rounding and clipping to uint8.

The noise (and anything else random in frame i) comes from
``np.random.default_rng(SeedSequence([seed, CAMERA_SENSOR_ID, i]))``; the scene and the
exposure gains from the sensor's generator ``sensor_rng(seed, CAMERA_SENSOR_ID)``
(spawned into two independent streams). See docs/simulated-camera.md.

The sensor model (steps 3-6 and the per-frame generator: :func:`exposure_gains`,
:func:`apply_sensor`, :func:`frame_rng`) lives in :mod:`vgnav.sim.camera_sensor`;
all three are importable from here too.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from vgnav.errors import VgnavError
from vgnav.flight import NS_PER_S, CameraData, Flight
from vgnav.progress import Progress
from vgnav.sim.camera_sensor import apply_sensor, exposure_gains, frame_rng
from vgnav.sim.scenarios import Scenario, build_truth
from vgnav.sim.simulate import CAMERA_SENSOR_ID, SimConfig, SimContext, sensor_rng
from vgnav.vision.camera import PinholeCamera, forward_body_T_cam

__all__ = ["CameraGenerator", "CameraPlan", "CameraSimConfig", "RenderedFrames", "Scene",
           "UNRENDERED_IMAGE_DIR", "apply_sensor", "camera_from_description", "exposure_gains", "frame_rng",
           "landing_camera", "parse_resolution", "render_frame", "write_frames"]

UNRENDERED_IMAGE_DIR = Path("<cam0 frames not rendered: pass image_writer to write_flight>")
"""``CameraData.image_dir`` of a simulated flight before its frames are written."""


class Scene(Protocol):
    """What the camera looks at."""

    def render(self, camera: PinholeCamera, world_T_cam: np.ndarray, t: float,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """(h, w, 3) uint8 BGR seen by ``camera`` at ``world_T_cam`` at scene time ``t`` [s]."""
        ...


def _positive(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(v) or v <= 0:
        raise VgnavError(f"camera: {name} must be a positive number, got {v!r}")
    return float(v)


def _non_negative(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not math.isfinite(v) or v < 0:
        raise VgnavError(f"camera: {name} must be a number >= 0, got {v!r}")
    return float(v)


@dataclass(frozen=True, eq=False)
class CameraSimConfig:
    """The simulated camera.

    Attributes:
        rate_hz: frame rate [Hz].
        resolution: (width, height) [px] (the paper's RED camera: 4096x2160).
        fov_h_deg, fov_v_deg: full fields of view [deg] (paper: 84, 44.3).
        body_T_cam: (4, 4) camera (OpenCV axes) in the body frame (default: the Alta8
            mount, 0.43 m below the centre of mass, pitched down 5 deg).
        dist: radtan (k1, k2, p1, p2). near, far: culling planes [m].
        exposure_jitter: stationary std of the log-gain drift (0 = fixed exposure).
        exposure_tau_s: correlation time of the drift [s].
        exposure_step_rate_hz: mean rate of auto-exposure steps [1/s].
        exposure_step: std of a step in log-gain.
        noise_sigma: read noise std [DN]. shot_noise: shot-noise variance per DN of signal [DN].
        vignetting: relative darkening at the image corners, in [0, 1).
        color: BGR frames (default: mono8, as EuRoC).
        png_compression: PNG compression level 0..9 of written frames.
    """

    rate_hz: float = 30.0
    resolution: tuple[int, int] = (1024, 540)
    fov_h_deg: float = 84.0
    fov_v_deg: float = 44.3
    body_T_cam: np.ndarray = field(default_factory=forward_body_T_cam)
    dist: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    near: float = 1.0
    far: float = 4000.0
    exposure_jitter: float = 0.08
    exposure_tau_s: float = 6.0
    exposure_step_rate_hz: float = 0.05
    exposure_step: float = 0.2
    noise_sigma: float = 1.5
    shot_noise: float = 0.05
    vignetting: float = 0.25
    color: bool = False
    png_compression: int = 1

    def __post_init__(self) -> None:
        _positive("rate_hz", self.rate_hz)
        if NS_PER_S / self.rate_hz < 1.0:
            raise VgnavError(f"camera: rate {self.rate_hz} Hz is too high")
        res = tuple(self.resolution) if isinstance(self.resolution, (tuple, list)) else ()
        if len(res) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                                    and 2 <= v <= 16384 for v in res):
            raise VgnavError(f"camera: resolution must be (width, height), two integers in "
                             f"[2, 16384] px, got {self.resolution!r}")
        object.__setattr__(self, "resolution", (int(res[0]), int(res[1])))
        for name in ("fov_h_deg", "fov_v_deg"):
            v = _positive(name, getattr(self, name))
            if v >= 180.0:
                raise VgnavError(f"camera: {name} must be below 180 deg, got {v}")
        T = np.asarray(self.body_T_cam, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)) \
                or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6) \
                or np.linalg.det(T[:3, :3]) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
            raise VgnavError("camera: body_T_cam must be a 4x4 rigid transform (rotation + translation)")
        object.__setattr__(self, "body_T_cam", T.copy())
        if len(tuple(self.dist)) != 4 or not all(math.isfinite(float(d)) for d in self.dist):
            raise VgnavError(f"camera: dist must be 4 finite radtan coefficients, got {self.dist!r}")
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))
        _positive("near", self.near)
        if not self.far > self.near:
            raise VgnavError(f"camera: far ({self.far}) must exceed near ({self.near})")
        _positive("exposure_tau_s", self.exposure_tau_s)
        for name in ("exposure_jitter", "exposure_step_rate_hz", "exposure_step", "noise_sigma",
                     "shot_noise"):
            _non_negative(name, getattr(self, name))
        if not 0.0 <= _non_negative("vignetting", self.vignetting) < 1.0:
            raise VgnavError(f"camera: vignetting must be in [0, 1), got {self.vignetting}")
        if not isinstance(self.color, bool):
            raise VgnavError(f"camera: color must be True or False, got {self.color!r}")
        if not (isinstance(self.png_compression, int) and 0 <= self.png_compression <= 9):
            raise VgnavError(f"camera: png_compression must be an integer 0..9, got {self.png_compression!r}")

    def camera(self) -> PinholeCamera:
        """The pinhole model (principal point at the image centre)."""
        w, h = self.resolution
        return PinholeCamera.from_fov(w, h, self.fov_h_deg, self.fov_v_deg, self.dist, self.near, self.far)


def parse_resolution(text: str) -> tuple[int, int]:
    """``"WxH"`` (e.g. ``"4096x2160"``) -> (width, height); VgnavError if malformed."""
    parts = str(text).lower().replace(" ", "").split("x")
    try:
        if len(parts) != 2:
            raise ValueError
        w, h = int(parts[0]), int(parts[1])
    except ValueError:
        raise VgnavError(f"resolution must be WIDTHxHEIGHT in pixels (e.g. 1024x540), got {text!r}") from None
    if not (2 <= w <= 16384 and 2 <= h <= 16384):
        raise VgnavError(f"resolution {text!r}: width and height must be in [2, 16384] px")
    return w, h


# --------------------------------------------------------------------------- the frame plan


@dataclass(frozen=True, eq=False)
class CameraPlan:
    """Everything needed to render the frames of one flight.

    Attributes:
        seed: the flight's seed. t0_ns: the flight's t = 0 [ns].
        stamps_ns: (N,) frame stamps [ns]. t_s: (N,) [s since t0].
        world_T_cam: (N, 4, 4) true camera poses (world ENU, OpenCV camera axes).
        gains: (N,) exposure gains. camera: intrinsics. body_T_cam: (4, 4).
    """

    seed: int
    t0_ns: int
    stamps_ns: np.ndarray
    t_s: np.ndarray
    world_T_cam: np.ndarray
    gains: np.ndarray
    camera: PinholeCamera
    body_T_cam: np.ndarray

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    @property
    def filenames(self) -> tuple[str, ...]:
        return tuple(f"{int(s)}.png" for s in self.stamps_ns)


def render_frame(scene: Scene, plan: CameraPlan, cfg: CameraSimConfig, i: int) -> np.ndarray:
    """Frame ``i`` of ``plan`` as the camera records it (gray (h, w) or BGR (h, w, 3) uint8)."""
    if not 0 <= i < len(plan):
        raise IndexError(f"frame {i} out of range (0..{len(plan) - 1})")
    rng = frame_rng(plan.seed, i)
    bgr = scene.render(plan.camera, plan.world_T_cam[i], float(plan.t_s[i]), rng)
    return apply_sensor(bgr, float(plan.gains[i]), cfg, rng, plan.camera)


def write_frames(scene: Scene, plan: CameraPlan, cfg: CameraSimConfig, data_dir: str | Path, *,
                 workers: int | None = None, label: str = "rendering cam0",
                 show_progress: bool = True) -> None:
    """Render and write every frame as ``data_dir/<stamp_ns>.png``.

    Args:
        scene, plan, cfg: what to render (see :func:`render_frame`).
        data_dir: the cam0 ``data`` folder (created if missing).
        workers: rendering threads (default: the CPU count, at most 8). While more than
            one runs, OpenCV's own threading is set to 1 (restored afterwards).
        label, show_progress: the :class:`~vgnav.progress.Progress` bar (shown on a terminal).

    Raises:
        VgnavError: if an image cannot be written (the message names it).
    """
    d = Path(data_dir)
    d.mkdir(parents=True, exist_ok=True)
    n = len(plan)
    workers = max(1, min(int(workers or (os.cpu_count() or 1)), 8, max(n, 1)))
    names = plan.filenames
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(cfg.png_compression)]

    def one(i: int) -> None:
        path = d / names[i]
        if not cv2.imwrite(str(path), render_frame(scene, plan, cfg, i), params):
            raise VgnavError(f"{path}: could not write the image")

    prev = cv2.getNumThreads()
    if workers > 1:
        cv2.setNumThreads(1)
    try:
        with Progress(n, label, stream=None if show_progress else _Null()) as bar, \
                ThreadPoolExecutor(max_workers=workers) as pool:
            pending: deque = deque()
            for i in range(n):
                pending.append(pool.submit(one, i))
                if len(pending) >= 2 * workers:
                    _finish(pending.popleft(), pending, bar)
            while pending:
                _finish(pending.popleft(), pending, bar)
    finally:
        cv2.setNumThreads(prev)


class _Null:
    """A stream that is not a terminal (keeps the progress bar quiet)."""

    def isatty(self) -> bool:
        return False


def _finish(fut, pending: deque, bar: Progress) -> None:
    try:
        fut.result()
    except BaseException:
        for f in pending:
            f.cancel()
        raise
    bar.update(1)


# --------------------------------------------------------------------------- generator and frames


class RenderedFrames:
    """In-memory frame source over a simulated flight: the same arrays as the written PNGs.

    Implements :class:`vgnav.vision.frames.FrameSource`. The last frame is cached, so
    ``gray(i)`` then ``color(i)`` renders once.
    """

    def __init__(self, scene: Scene, plan: CameraPlan, cfg: CameraSimConfig) -> None:
        self.scene, self.plan, self.cfg = scene, plan, cfg
        self.stamps_ns = plan.stamps_ns
        self.camera = plan.camera
        self.body_T_cam = plan.body_T_cam
        self._cache: tuple[int, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.plan)

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` exactly as written to disk (gray, or BGR when the camera is colour)."""
        if self._cache is None or self._cache[0] != i:
            self._cache = (i, render_frame(self.scene, self.plan, self.cfg, i))
        return self._cache[1]

    def gray(self, i: int) -> np.ndarray:
        img = self.frame(i)
        return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)

    def color(self, i: int) -> np.ndarray:
        img = self.frame(i)
        return img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)

    def world_T_cam(self, i: int) -> np.ndarray:
        """The true camera pose of frame ``i`` (4, 4)."""
        return self.plan.world_T_cam[i].copy()


class CameraGenerator:
    """Simulator sensor "cam0": plans the frames in ``generate``, renders them on demand.

    Args:
        scene_factory: ``scene_factory(ctx, rng) -> Scene`` (e.g.
            :class:`vgnav.sim.landing_scene.LandingSceneFactory`).
        cfg: the camera.
    """

    name = "cam0"
    sensor_id = CAMERA_SENSOR_ID

    def __init__(self, scene_factory: Callable[[SimContext, np.random.Generator], Scene],
                 cfg: CameraSimConfig = CameraSimConfig()) -> None:
        if not isinstance(cfg, CameraSimConfig):
            raise VgnavError(f"camera config must be a CameraSimConfig, got {type(cfg).__name__}")
        self.scene_factory = scene_factory
        self.cfg = cfg
        self._last: tuple[CameraPlan, Scene] | None = None

    # -- SensorGenerator -----------------------------------------------------------------------
    def generate(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        """Plan the frames and build the scene; returns ``{"cam0": CameraData}`` (images not yet rendered)."""
        cfg = self.cfg
        offsets = ctx.uniform_offsets_ns(cfg.rate_hz)
        scene_rng, exposure_rng = rng.spawn(2)
        scene = self.scene_factory(ctx, scene_rng)
        t = offsets / NS_PER_S
        s = ctx.truth.sample(t)
        world_T_body = np.tile(np.eye(4), (t.size, 1, 1))
        world_T_body[:, :3, :3] = s.world_R_body
        world_T_body[:, :3, 3] = s.p_W
        camera = cfg.camera()
        plan = CameraPlan(seed=int(ctx.config.seed), t0_ns=int(ctx.t0_ns),
                          stamps_ns=offsets + np.int64(ctx.t0_ns), t_s=t,
                          world_T_cam=world_T_body @ cfg.body_T_cam,
                          gains=exposure_gains(t.size, cfg.rate_hz, cfg, exposure_rng),
                          camera=camera, body_T_cam=cfg.body_T_cam.copy())
        self._last = (plan, scene)
        return {"cam0": CameraData(stamps_ns=plan.stamps_ns.copy(), filenames=plan.filenames,
                                   image_dir=UNRENDERED_IMAGE_DIR,
                                   info=camera.to_info(cfg.rate_hz, cfg.body_T_cam))}

    # -- rendering -------------------------------------------------------------------------------
    def _plan_for(self, flight: Flight | None) -> tuple[CameraPlan, Scene]:
        if flight is None:
            if self._last is None:
                raise VgnavError("camera: nothing generated yet; run vgnav.sim.simulate with this "
                                 "generator first or pass the flight")
            return self._last
        if flight.cam0 is None:
            raise VgnavError(f"flight '{flight.name}' has no cam0")
        if self._last is not None and self._matches(self._last[0], flight):
            return self._last
        return self.replay(flight)

    @staticmethod
    def _matches(plan: CameraPlan, flight: Flight) -> bool:
        cam = flight.cam0
        return (cam is not None and plan.t0_ns == flight.t0_ns and plan.stamps_ns.shape == cam.stamps_ns.shape
                and bool(np.all(plan.stamps_ns == cam.stamps_ns))
                and tuple(cam.info.resolution) == (plan.camera.width, plan.camera.height))

    def replay(self, flight: Flight) -> tuple[CameraPlan, Scene]:
        """Rebuild the plan and scene of a simulated flight (e.g. read back from disk).

        Uses ``flight.extra["simulator"]`` (scenario, seed, duration), ``flight.t0_ns`` and
        ``flight.origin``; this generator's configs must be the ones the flight was made with.

        Raises:
            VgnavError: if the flight is not simulated or its cam0 does not match this camera.
        """
        sim = dict(flight.extra or {}).get("simulator")
        if not isinstance(sim, dict) or flight.origin is None:
            raise VgnavError(f"flight '{flight.name}' is not a simulated flight (no simulator block "
                             "and origin in flight.yaml); cannot re-render its frames")
        try:
            scenario, seed, duration = Scenario(sim["scenario"]), int(sim["seed"]), float(sim["duration_s"])
        except (KeyError, ValueError, TypeError) as exc:
            raise VgnavError(f"flight '{flight.name}': unreadable simulator block ({exc})") from None
        config = SimConfig(scenario=scenario, seed=seed, duration=duration, t0_ns=flight.t0_ns)
        ctx = SimContext(config=config, truth=build_truth(scenario, duration), origin=flight.origin,
                         t0_ns=flight.t0_ns, duration_s=duration)
        self.generate(ctx, sensor_rng(seed, CAMERA_SENSOR_ID))
        if not self._matches(self._last[0], flight):
            raise VgnavError(f"flight '{flight.name}': its cam0 (rate, resolution or stamps) does not "
                             "match this camera configuration")
        return self._last

    def frames(self, flight: Flight | None = None) -> RenderedFrames:
        """In-memory frames of ``flight`` (default: the last generated one)."""
        plan, scene = self._plan_for(flight)
        return RenderedFrames(scene, plan, self.cfg)

    def describe(self) -> dict[str, Any]:
        """Plain-YAML summary for the ``simulator`` block of flight.yaml (see camera_from_description)."""
        cfg = self.cfg
        scene_cfg = getattr(self.scene_factory, "config", None)
        return {"rate_hz": float(cfg.rate_hz), "resolution": [int(v) for v in cfg.resolution],
                "fov_deg": [float(cfg.fov_h_deg), float(cfg.fov_v_deg)], "color": bool(cfg.color),
                "night": bool(getattr(scene_cfg, "night", False))}

    def image_writer(self, flight: Flight | None = None, *, workers: int | None = None,
                     show_progress: bool = True) -> Callable[[Path], None]:
        """``image_writer`` for :func:`vgnav.io.write_flight`: renders every frame into the cam0 data dir.

        Args:
            flight: the flight being written (default: the last one generated); a flight this
                generator did not just generate is replayed (see :meth:`replay`).
            workers, show_progress: see :func:`write_frames`.
        """
        plan, scene = self._plan_for(flight)
        cfg = self.cfg

        def write(data_dir: Path) -> None:
            write_frames(scene, plan, cfg, data_dir, workers=workers, show_progress=show_progress)

        return write


def camera_from_description(d: dict[str, Any]) -> CameraGenerator:
    """The landing camera a :meth:`CameraGenerator.describe` dict came from (other options default)."""
    try:
        fov = d.get("fov_deg", (84.0, 44.3))
        return landing_camera(rate_hz=float(d["rate_hz"]), resolution=tuple(int(v) for v in d["resolution"]),
                              night=bool(d.get("night", False)), fov_h_deg=float(fov[0]),
                              fov_v_deg=float(fov[1]), color=bool(d.get("color", False)))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise VgnavError(f"camera description {d!r} is incomplete or malformed ({exc})") from None


def landing_camera(rate_hz: float = 30.0, resolution: tuple[int, int] = (1024, 540), night: bool = False,
                   **camera_options: Any) -> CameraGenerator:
    """The forward camera of ``vgnav simulate landing``: AFRC landing scene, day or night."""
    from vgnav.sim.landing_scene import LandingSceneConfig, LandingSceneFactory

    cfg = CameraSimConfig(rate_hz=rate_hz, resolution=tuple(resolution), **camera_options)
    return CameraGenerator(LandingSceneFactory(LandingSceneConfig(night=bool(night))), cfg)
