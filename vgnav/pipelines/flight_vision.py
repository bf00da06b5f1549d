"""Which image front-ends a flight gets, and the two paper baselines run over a flight.

* A flight with ``cam0`` and a landmark table (``landmarks.csv``) gets the VAL
  landmark-pose front-end (:mod:`vgnav.pipelines.val`).
* A flight with ``cam0`` and a satellite map (flight.yaml ``map:``) gets the
  SatLoc layers (:mod:`vgnav.pipelines.satloc`).

Front-ends are stateful: :func:`frontends_for` builds fresh ones for every
estimator run from a :class:`VisionContext` (one per flight: frames decoded once). :func:`run_val_ekf_on_flight` and :func:`run_satloc_kf_on_flight`
run the paper-faithful baselines and return a :class:`~vgnav.estimation.driver.RunResult`
so they sit in the same comparison tables as the factor-graph modes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path

import numpy as np

from vgnav.errors import VgnavError
from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import MeasurementStream, RunResult, RunStats, run_estimator
from vgnav.estimation.val_ekf import ValEkfConfig
from vgnav.flight import Flight
from vgnav.geo import LocalFrame
from vgnav.landmarks import landmarks_enu
from vgnav.pipelines.bootstrap import bootstrap_prior
from vgnav.pipelines.satloc import SatlocFrontendInLoop, SatlocKfInLoop, SatlocPipelineConfig, SatlocSource
from vgnav.pipelines.val import (LandmarkFrontendInLoop, LandmarkPoseSource, LandmarkSelection, ValPipelineConfig,
                                 run_val_ekf_loop)
from vgnav.trajectory import Trajectory
from vgnav.vision.landmark_detectors import Detector

__all__ = ["Baseline", "CachedFrames", "VisionContext", "VisionMode", "VisionOptions", "flight_map_pyramid", "frontends_for", "resolve_vision",
           "run_satloc_kf_on_flight", "run_val_ekf_on_flight"]


class VisionMode(Enum):
    """Which camera front-end feeds the estimators."""

    AUTO = "auto"            # landmarks if the flight has a landmark table, satloc if it has a map
    LANDMARKS = "landmarks"  # VAL: known landmarks -> COPOSIT/PnP poses
    SATLOC = "satloc"        # SatLoc layers 1-3 against the flight's satellite map
    NONE = "none"            # no camera


class Baseline(Enum):
    """The paper-faithful baselines (run beside the factor-graph modes)."""

    VAL_EKF = "val-ekf"
    SATLOC_KF = "satloc-kf"

    @property
    def online(self) -> bool:
        return True


@dataclass(frozen=True)
class VisionOptions:
    """Options of the camera front-ends.

    Attributes:
        mode: which front-end.
        val: VAL landmark chain. satloc: SatLoc layers.
        map_gsd: GSD of the map pyramid [m/px] (the paper's satellite GSD ~0.52).
        cache_dir: where the map pyramid cache goes (None: no cache).
        frame_cache: keep decoded frames in memory between estimator runs (each
            run reads every frame; a 10 Hz 1024x540 landing is ~0.9 GB).
    """

    mode: VisionMode = VisionMode.AUTO
    val: ValPipelineConfig = field(default_factory=ValPipelineConfig)
    satloc: SatlocPipelineConfig = field(default_factory=SatlocPipelineConfig)
    map_gsd: float = 0.52
    cache_dir: Path | None = None
    frame_cache: bool = True


class CachedFrames:
    """A frame source that keeps decoded gray frames (one decode per frame for all runs)."""

    def __init__(self, frames) -> None:
        self._f = frames
        self.stamps_ns = frames.stamps_ns
        self.camera = frames.camera
        self.body_T_cam = frames.body_T_cam
        self._gray: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self._f)

    def gray(self, i: int) -> np.ndarray:
        g = self._gray.get(i)
        if g is None:
            g = self._f.gray(i)
            g.flags.writeable = False
            self._gray[i] = g
        return g

    def color(self, i: int) -> np.ndarray:
        return self._f.color(i)


def resolve_vision(flight: Flight, mode: VisionMode) -> VisionMode:
    """The front-end a flight supports under ``mode`` (raises VgnavError when it cannot)."""
    if mode is VisionMode.NONE:
        return mode
    has_lm = flight.landmarks is not None and len(flight.landmarks.names) > 0
    has_map = "map" in flight.extra
    if mode is VisionMode.AUTO:
        if flight.cam0 is None:
            return VisionMode.NONE
        return VisionMode.LANDMARKS if has_lm else VisionMode.SATLOC if has_map else VisionMode.NONE
    if flight.cam0 is None:
        raise VgnavError(f"{flight.name}: --vision {mode.value} needs camera frames (mav0/cam0)")
    if mode is VisionMode.LANDMARKS and not has_lm:
        raise VgnavError(f"{flight.name}: --vision landmarks needs landmarks.csv")
    if mode is VisionMode.SATLOC and not has_map:
        raise VgnavError(f"{flight.name}: --vision satloc needs a satellite map (flight.yaml 'map:')")
    if flight.origin is None:
        raise VgnavError(f"{flight.name}: vision front-ends need the geodetic origin in flight.yaml")
    return mode


def _night(flight: Flight) -> bool:
    return bool(flight.extra.get("simulator", {}).get("cam0", {}).get("night", False))


def _frames(flight: Flight, opts: VisionOptions, frames=None):
    if frames is None:
        from vgnav.vision.frames import DiskFrames

        frames = DiskFrames(flight.cam0)
    return CachedFrames(frames) if opts.frame_cache and not isinstance(frames, CachedFrames) else frames


def _val_cfg(flight: Flight, opts: VisionOptions) -> ValPipelineConfig:
    """Night: every landmark is a light (the FATO/SA corners too), found by the bright-blob
    light detector; by day the cones only, with Harris + blob detection."""
    if not _night(flight):
        return opts.val
    return replace(opts.val, landmarks=LandmarkSelection.ALL,
                   frontend=replace(opts.val.frontend, detector=Detector.BLOBS))


def flight_map_pyramid(flight: Flight, opts: VisionOptions):
    """The map pyramid of a flight's ``map:`` entry (cached in ``opts.cache_dir``)."""
    from vgnav.maps import load_flight_map
    from vgnav.maps.pyramid import MapPyramid

    if flight.path is None:
        raise VgnavError(f"{flight.name}: the satellite map is found relative to the flight directory")
    src = load_flight_map(flight.extra, flight.path)
    return MapPyramid.build(src, LocalFrame.from_origin(flight.origin), opts.map_gsd, cache_dir=opts.cache_dir)


class VisionContext:
    """What the front-ends of one flight share across estimator runs: the frames (decoded once),
    the landmarks in ENU, the map pyramid.

    Args:
        flight: the flight. opts: front-end options.
        frames: a frame source to use instead of the flight's cam0 files (e.g. the simulator's).
        pyramid: a prebuilt map pyramid (else built from the flight's ``map:``).
    """

    def __init__(self, flight: Flight, opts: VisionOptions, frames=None, pyramid=None) -> None:
        self.flight, self.opts = flight, opts
        self.mode = resolve_vision(flight, opts.mode)
        self.frames = None if self.mode is VisionMode.NONE else _frames(flight, opts, frames)
        self.pyramid = pyramid
        if self.mode is VisionMode.SATLOC and pyramid is None:
            self.pyramid = flight_map_pyramid(flight, opts)
        self.points = None
        if self.mode is VisionMode.LANDMARKS:
            self.points = landmarks_enu(flight.landmarks, LocalFrame.from_origin(flight.origin))


def frontends_for(b: VisionContext) -> tuple:
    """Fresh front-ends for one estimator run (empty when the flight has no camera front-end)."""
    flight, opts = b.flight, b.opts
    if b.mode is VisionMode.LANDMARKS:
        src = LandmarkPoseSource(b.frames, flight.landmarks.names, b.points, _val_cfg(flight, opts), flight.t0_ns)
        return (LandmarkFrontendInLoop(src),)
    if b.mode is VisionMode.SATLOC:
        return (SatlocFrontendInLoop(SatlocSource(b.frames, b.pyramid, opts.satloc, flight.t0_ns)),)
    return ()


def _stats(wall: float, per_frame: np.ndarray) -> RunStats:
    st = RunStats()
    st.wall_time = wall
    st.update_times = [float(x) for x in per_frame]
    st.updates = len(st.update_times)
    return st


def run_val_ekf_on_flight(b: VisionContext, stream: MeasurementStream, ekf_cfg: ValEkfConfig = ValEkfConfig()):
    """The VAL EKF closed loop over the context's flight; returns (RunResult, ValEkfLoopResult)."""
    flight, opts = b.flight, b.opts
    if b.mode is not VisionMode.LANDMARKS:
        raise VgnavError(f"{flight.name}: val-ekf needs camera frames and a landmark table")
    boot = bootstrap_prior(stream)
    if boot is None:
        raise VgnavError(f"{flight.name}: val-ekf could not initialise (no usable position fixes)")
    _t_state, t_avail, prior = boot
    src = LandmarkPoseSource(b.frames, flight.landmarks.names, b.points, _val_cfg(flight, opts), flight.t0_ns)
    w0 = time.perf_counter()
    loop = run_val_ekf_loop(src, stream.imu_t, stream.imu_gyro, stream.imu_accel, ekf_cfg, t_avail, prior)
    res = RunResult(mode=Baseline.VAL_EKF, final=loop.trajectory, online=loop.trajectory,
                    stats=_stats(time.perf_counter() - w0, loop.time_ekf))
    return res, loop


def run_satloc_kf_on_flight(b: VisionContext, stream: MeasurementStream, base: EstimatorConfig = EstimatorConfig(),
                            ins_aids: tuple = ()):
    """The SatLoc KF with its own front-end loop over a flight; returns (RunResult, SatlocKfInLoop).

    The layers take attitude and height from a vgnav filter fed with IMU, barometer and
    the fixes only (the flight controller's INS); the KF's own state is Layer 1's prior.
    ``ins_aids``: extra measurements for that INS only (e.g. a simulated compass,
    :mod:`vgnav.experiments.heading_aid`).
    """
    flight, opts = b.flight, b.opts
    if b.mode is not VisionMode.SATLOC:
        raise VgnavError(f"{flight.name}: satloc-kf needs camera frames and a satellite map")
    boot = bootstrap_prior(stream)
    if boot is None:
        raise VgnavError(f"{flight.name}: satloc-kf could not initialise (no usable position fixes)")
    _t_state, t_avail, prior = boot
    P0 = np.diag(np.square(prior.sigma_pos[:2]))
    loop = SatlocKfInLoop(b.frames, b.pyramid, opts.satloc, flight.t0_ns, t_avail, prior.world_T_body[:2, 3], P0)
    w0 = time.perf_counter()
    if ins_aids:
        stream = replace(stream, measurements=tuple(stream.measurements) + tuple(ins_aids))
    ins = run_estimator(stream, replace(base, mode=EstimatorMode.FILTER, online_covariance=False,
                                        final_covariance=False), frontends=(loop,))
    t = np.asarray(loop.out_t)
    p_en = np.asarray(loop.out_p).reshape(-1, 2)
    cov2 = np.asarray(loop.out_cov).reshape(-1, 2, 2)
    # The KF is horizontal: its height and attitude are the INS's (for the evaluation files).
    ins_on = ins.online.interpolate(np.clip(t, ins.online.t[0], ins.online.t[-1]))
    cov = np.zeros((t.size, 3, 3))
    cov[:, :2, :2] = cov2
    cov[:, 2, 2] = np.nan_to_num(ins_on.cov_p[:, 2, 2], nan=1.0) if ins_on.cov_p is not None else 1.0
    traj = Trajectory(t=t, p=np.column_stack([p_en, ins_on.p[:, 2]]), q_wxyz=ins_on.q_wxyz, v=None, cov_p=cov)
    res = RunResult(mode=Baseline.SATLOC_KF, final=traj, online=traj, stats=_stats(time.perf_counter() - w0, []))
    return res, loop
