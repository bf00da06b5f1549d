"""The SatLoc-Fusion survey experiment and its ablation (the paper's Table 5), on simulated flights.

Per seed, :func:`run_satloc_survey` simulates a survey flight with the nadir
camera (:mod:`vgnav.sim.survey_camera`: frames rendered from the procedural
terrain, the satellite map a different-season rendition of it), GNSS fixes until
``gnss_until`` (the initialisation; denied afterwards), barometer and IMU; builds
the map pyramid once and renders every frame once; then, for each ablation row
(full; without Layer 1, 2 or 3; static instead of adaptive fusion), runs

* vgnav's estimator (``mode``) with the SatLoc layers in its loop
  (:class:`~vgnav.pipelines.satloc.SatlocFrontendInLoop`), and
* the paper-faithful SatLoc KF with its own front-end loop
  (:func:`~vgnav.pipelines.flight_vision.run_satloc_kf_on_flight`: the layers get
  attitude and height from an INS-only vgnav filter).

Metrics (GNSS-denied part, ``t >= eval_from``, horizontal): MLE = RMSE of the
horizontal position error [m] (online and, for vgnav, final), success rate = share
of the ground-truth path length with horizontal error < 25 m
(:func:`vgnav.metrics.stats.success_rate`), output rate = estimates per second,
and per layer the accepted share, mean confidence, error against ground truth
and cost. Outputs: ``tables.txt``, ``metrics.json``, PNG plots per seed and a
Rerun recording (``satloc_survey.rrd``; ``satloc_survey_seed<N>.rrd`` for several
seeds). The runs of a seed go to ``workers`` forked processes (frames rendered
once, shared copy-on-write).

This module holds the experiment (configuration, flights, runs, metrics); the
table formatting, the PNG plots and the Rerun logging live in
:mod:`vgnav.experiments.satloc_survey_report`.
"""

from __future__ import annotations

import multiprocessing
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path

import numpy as np

from vgnav.errors import VgnavError
from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.stream import StreamOptions, flight_stream, groundtruth_trajectory
from vgnav.geo import LocalFrame
from vgnav.io.atomic import write_json_atomic, write_text_atomic
from vgnav.maps.pyramid import MapPyramid
from vgnav.maps.tiles import MapSource, tiles_from_enu_raster
from vgnav.metrics.stats import SUCCESS_THRESHOLD_M, success_rate
from vgnav.experiments.heading_aid import CompassConfig, compass_fixes
from vgnav.pipelines.flight_vision import VisionContext, VisionMode, VisionOptions, run_satloc_kf_on_flight
from vgnav.pipelines.satloc import LayerId, LayerRecord, SatlocFrontendInLoop, SatlocPipelineConfig, SatlocSource
from vgnav.runner import estimator_config
from vgnav.sim import FixParams, Scenario, SimConfig, default_sensors, simulate
from vgnav.sim.survey_camera import survey_camera
from vgnav.trajectory import Trajectory

__all__ = ["Ablation", "Estimator", "SatlocSurveyConfig", "SatlocSurveyReport", "SurveyRun", "horizontal_errors",
           "layer_errors", "layer_stats", "run_satloc_survey", "trajectory_metrics"]

PAPER_COST_MS = {LayerId.ABSOLUTE: 482.0, LayerId.VO: 28.0, LayerId.FLOW: 20.0}
LAYER_NAMES = {LayerId.ABSOLUTE: "Layer 1", LayerId.VO: "Layer 2", LayerId.FLOW: "Layer 3"}


class Ablation(Enum):
    """The rows of the paper's Table 5."""

    FULL = "full"
    NO_LAYER1 = "no-layer1"
    NO_LAYER2 = "no-layer2"
    NO_LAYER3 = "no-layer3"
    STATIC = "static"

    @property
    def label(self) -> str:
        return {"full": "Full pipeline", "no-layer1": "Remove Layer 1 (absolute)",
                "no-layer2": "Remove Layer 2 (relative)", "no-layer3": "Remove Layer 3 (velocity)",
                "static": "Static fusion (not adaptive)"}[self.value]

    def pipeline(self, base: SatlocPipelineConfig) -> SatlocPipelineConfig:
        """``base`` with this row's switch applied."""
        if self is Ablation.NO_LAYER1:
            return replace(base, layer1=False)
        if self is Ablation.NO_LAYER2:
            return replace(base, layer2=False)
        if self is Ablation.NO_LAYER3:
            return replace(base, layer3=False)
        if self is Ablation.STATIC:
            return replace(base, adaptive=False)
        return base


class Estimator(Enum):
    """Which estimator consumed the layers."""

    VGNAV = "vgnav"
    SATLOC_KF = "satloc-kf"


@dataclass(frozen=True)
class SatlocSurveyConfig:
    """The experiment.

    Attributes:
        seeds: simulation seeds (one flight each). duration: flight length [s].
        gnss_until: GNSS fixes only before this time [s]; denied afterwards.
        eval_from: metrics over ``t >= eval_from`` [s] (None: ``gnss_until``).
        camera_rate: frame rate [Hz]. resolution: (width, height) [px], 70 deg horizontal FOV.
        mode: vgnav's back-end. ablation: all Table 5 rows (False: the full pipeline only).
        configs: explicit rows (overrides ``ablation``).
        baseline: also run the SatLoc KF.
        pipeline: SatLoc layer options (the ablation switches are applied on top).
        estimator: vgnav estimator options (mode and IMU noise set per flight).
        map_gsd: satellite map pyramid GSD [m/px]. success_threshold: [m].
        workers: processes for the runs of a seed (1: in this process).
        rerun, plots: write the .rrd / the PNGs.
        kf_compass: a simulated compass for the SatLoc KF's INS (its flight-controller
            attitude, which the paper takes from the UAV; :mod:`vgnav.experiments.heading_aid`);
            None: an INS without heading aid, whose heading drifts with the gyro bias.
        view_every: keep Layer 1's view and matches of every k-th query for Rerun.
        frame_log_period: log a camera frame to Rerun this often [s].
    """

    seeds: tuple[int, ...] = (1,)
    duration: float = 180.0
    gnss_until: float = 20.0
    eval_from: float | None = None
    camera_rate: float = 10.0
    resolution: tuple[int, int] = (640, 480)
    mode: EstimatorMode = EstimatorMode.FIXED_LAG
    ablation: bool = True
    configs: tuple[Ablation, ...] | None = None
    baseline: bool = True
    pipeline: SatlocPipelineConfig = field(default_factory=SatlocPipelineConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    map_gsd: float = 0.52
    success_threshold: float = SUCCESS_THRESHOLD_M
    workers: int = 2
    rerun: bool = True
    plots: bool = True
    kf_compass: CompassConfig | None = field(default_factory=CompassConfig)
    view_every: int = 4
    frame_log_period: float = 2.0

    @property
    def rows(self) -> tuple[Ablation, ...]:
        if self.configs is not None:
            return tuple(self.configs)
        return tuple(Ablation) if self.ablation else (Ablation.FULL,)

    @property
    def t_eval(self) -> float:
        return float(self.gnss_until if self.eval_from is None else self.eval_from)


@dataclass(frozen=True)
class SurveyRun:
    """One estimator run on one flight under one ablation row.

    Attributes:
        online: the causal estimate (the KF's per-frame output; vgnav's newest-state estimate;
            for ``batch``, which has none, the final one).
        final: vgnav's final (smoothed) estimate; None for the KF.
        records: every layer output of the run. views: Layer 1 ``(t, gray, AbsoluteFixResult)``
            kept for display (full vgnav run only). wall_s: run time [s].
        update_ms: median back-end update time [ms] (vgnav).
    """

    seed: int
    config: Ablation
    estimator: Estimator
    online: Trajectory
    final: Trajectory | None
    records: tuple[LayerRecord, ...]
    views: tuple = ()
    wall_s: float = float("nan")
    update_ms: float = float("nan")


@dataclass(frozen=True)
class SatlocSurveyReport:
    """What the experiment produced: tables, JSON metrics, runs, ground truth per seed, files."""

    tables: str
    metrics: dict
    runs: tuple[SurveyRun, ...]
    groundtruth: dict[int, Trajectory]
    files: tuple[Path, ...] = ()

    def run(self, seed: int, config: Ablation, estimator: Estimator) -> SurveyRun:
        for r in self.runs:
            if (r.seed, r.config, r.estimator) == (seed, config, estimator):
                return r
        raise KeyError((seed, config, estimator))


# ------------------------------------------------------------------ metrics (pure)

def horizontal_errors(traj: Trajectory, gt: Trajectory, t_from: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, p_gt (N, 3), horizontal error norm (N,)) of ``traj``'s samples in ``[t_from, end of GT]``."""
    sel = (traj.t >= max(t_from, gt.t[0]) - 1e-9) & (traj.t <= gt.t[-1] + 1e-9)
    t = traj.t[sel]
    g = gt.interpolate(np.clip(t, gt.t[0], gt.t[-1])).p
    return t, g, np.linalg.norm(traj.p[sel, :2] - g[:, :2], axis=1)


def trajectory_metrics(traj: Trajectory, gt: Trajectory, t_from: float,
                       threshold: float = SUCCESS_THRESHOLD_M) -> dict:
    """MLE (horizontal RMSE) [m], max [m], success rate, output rate [Hz] over ``t >= t_from``."""
    t, g, e = horizontal_errors(traj, gt, t_from)
    if t.size < 2:
        return {"n": int(t.size), "mle": None, "max": None, "success": None, "rate_hz": None}
    succ = success_rate(g, e, threshold)
    return {"n": int(t.size), "mle": float(np.sqrt(np.mean(e ** 2))), "max": float(e.max()),
            "success": None if not np.isfinite(succ) else float(succ),
            "rate_hz": float((t.size - 1) / (t[-1] - t[0])) if t[-1] > t[0] else None}


def _truth_at(gt: Trajectory, t: np.ndarray, lever: np.ndarray) -> np.ndarray:
    s = gt.interpolate(np.clip(t, gt.t[0], gt.t[-1]))
    return s.p[:, :2] + s.rotations.apply(lever)[:, :2]


def layer_errors(records, layer: LayerId, gt: Trajectory, body_T_cam: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(t, error norm) of a layer's accepted outputs against ground truth.

    Layer 1: the camera-centre (E, N) fix [m]; Layer 2: the (E, N) body displacement over
    its interval [m]; Layer 3: the mean (E, N) body velocity over its interval [m/s].
    """
    ok = [r for r in records if r.layer is layer and r.ok]
    if not ok:
        return np.zeros(0), np.zeros(0)
    t = np.array([r.t for r in ok])
    val = np.array([r.value for r in ok])
    if layer is LayerId.ABSOLUTE:
        return t, np.linalg.norm(val - _truth_at(gt, t, np.asarray(body_T_cam, float)[:3, 3]), axis=1)
    t0 = np.array([r.t_from for r in ok])
    dp = _truth_at(gt, t, np.zeros(3)) - _truth_at(gt, t0, np.zeros(3))
    truth = dp if layer is LayerId.VO else dp / np.maximum(t - t0, 1e-9)[:, None]
    return t, np.linalg.norm(val - truth, axis=1)


def layer_stats(records, gt: Trajectory, body_T_cam: np.ndarray) -> dict:
    """Per layer: attempts, accepted share, mean confidence, cost [ms], error vs truth (:func:`layer_errors`)."""
    out = {}
    for layer in LayerId:
        rs = [r for r in records if r.layer is layer]
        ok = [r for r in rs if r.ok]
        cost = np.array([r.cost_s for r in rs if np.isfinite(r.cost_s)]) * 1e3
        _t, err = layer_errors(records, layer, gt, body_T_cam)
        out[layer.name.lower()] = {
            "attempts": len(rs), "accepted": len(ok), "acceptance": len(ok) / len(rs) if rs else None,
            "mean_confidence": float(np.mean([r.confidence for r in ok])) if ok else None,
            "cost_ms_median": float(np.median(cost)) if cost.size else None,
            "cost_ms_p95": float(np.percentile(cost, 95)) if cost.size else None,
            "error_median": float(np.median(err)) if err.size else None,
            "error_p95": float(np.percentile(err, 95)) if err.size else None}
    return out


# ------------------------------------------------------------------ one flight

class _Frames:
    """A frame source over pre-rendered gray frames (``color`` renders again)."""

    def __init__(self, src, gray: list[np.ndarray]) -> None:
        self._src, self._gray = src, gray
        self.stamps_ns, self.camera, self.body_T_cam = src.stamps_ns, src.camera, src.body_T_cam

    def __len__(self) -> int:
        return len(self._gray)

    def gray(self, i: int) -> np.ndarray:
        return self._gray[i]

    def color(self, i: int) -> np.ndarray:
        return self._src.color(i)


@dataclass
class _Seed:
    cfg: SatlocSurveyConfig
    seed: int
    flight: object
    cam: object
    stream: object = None
    gt: Trajectory | None = None
    raw: object = None
    frames: _Frames | None = None
    pyramid: MapPyramid | None = None


_CTX: _Seed | None = None  # what forked workers read (set only while a pool runs)


def _render_chunk(idx: list[int]) -> list[np.ndarray]:
    return [_CTX.raw.gray(i) for i in idx]


def _job(key: tuple[Ablation, Estimator]) -> SurveyRun:
    return _execute(_CTX, *key)


@contextmanager
def _pool(n: int):
    """A fork pool of ``n`` workers. OpenCV runs single-threaded meanwhile (set in this process before the
    fork: a forked child must not reconfigure the thread pool it inherited), so the workers do not compete."""
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with multiprocessing.get_context("fork").Pool(n) as pool:
            yield pool
    finally:
        cv2.setNumThreads(threads)


def _can_fork(workers: int) -> bool:
    return workers > 1 and "fork" in multiprocessing.get_all_start_methods()


def _prepare(cfg: SatlocSurveyConfig, seed: int, say) -> _Seed:
    global _CTX
    cam = survey_camera(rate_hz=cfg.camera_rate, resolution=tuple(cfg.resolution))
    sim = SimConfig(scenario=Scenario.SURVEY, seed=seed, duration=cfg.duration,
                    fix=replace(FixParams(), outages=((cfg.gnss_until, 1e9),)))
    say(f"seed {seed}: simulating the {cfg.duration:g} s survey")
    s = _Seed(cfg, seed, simulate(sim, sensors=default_sensors() + (cam,)), cam)
    s.stream = flight_stream(s.flight, StreamOptions(fix_until=cfg.gnss_until))
    s.gt = groundtruth_trajectory(s.flight)
    say(f"seed {seed}: satellite map pyramid at {cfg.map_gsd:g} m/px")
    img, e0, n0, gsd = cam.map_image(s.flight)
    frame = LocalFrame.from_origin(s.flight.origin)
    s.pyramid = MapPyramid.build(MapSource(tuple(tiles_from_enu_raster(img, e0, n0, gsd, frame))), frame, cfg.map_gsd)
    s.raw = cam.frames(s.flight)
    n = len(s.raw)
    say(f"seed {seed}: rendering {n} frames")
    if _can_fork(cfg.workers) and n > 50:
        chunks = [list(range(k, min(n, k + 50))) for k in range(0, n, 50)]
        _CTX = s
        try:
            with _pool(cfg.workers) as pool:
                gray = [g for part in pool.map(_render_chunk, chunks) for g in part]
        finally:
            _CTX = None
    else:
        gray = [s.raw.gray(i) for i in range(n)]
    for g in gray:
        g.flags.writeable = False
    s.frames = _Frames(s.raw, gray)
    return s


def _execute(s: _Seed, row: Ablation, est: Estimator) -> SurveyRun:
    cfg, fl = s.cfg, s.flight
    pcfg = row.pipeline(cfg.pipeline)
    w0 = time.perf_counter()
    if est is Estimator.SATLOC_KF:
        vopts = VisionOptions(mode=VisionMode.SATLOC, satloc=pcfg, map_gsd=cfg.map_gsd, frame_cache=False)
        ctx = VisionContext(s.cam.finish(fl), vopts, frames=s.frames, pyramid=s.pyramid)
        aids = () if cfg.kf_compass is None else compass_fixes(
            s.gt, 0.0, cfg.duration, cfg.kf_compass, np.random.default_rng([s.seed, 0xC0]))
        res, loop = run_satloc_kf_on_flight(ctx, s.stream, estimator_config(fl, EstimatorMode.FILTER, cfg.estimator),
                                            ins_aids=aids)
        return SurveyRun(s.seed, row, est, res.online, None, tuple(loop.records), wall_s=time.perf_counter() - w0)
    keep = cfg.view_every if (row is Ablation.FULL and cfg.rerun) else 0
    src = SatlocSource(s.frames, s.pyramid, pcfg, fl.t0_ns, keep_views=keep)
    r = run_estimator(s.stream, estimator_config(fl, cfg.mode, cfg.estimator), frontends=(SatlocFrontendInLoop(src),))
    ut = np.asarray(r.stats.update_times, float)
    return SurveyRun(s.seed, row, est, r.online if r.online is not None else r.final, r.final, tuple(src.records),
                     views=tuple(src.views), wall_s=time.perf_counter() - w0,
                     update_ms=float(np.median(ut) * 1e3) if ut.size else float("nan"))


def _run_seed(s: _Seed, say) -> list[SurveyRun]:
    global _CTX
    cfg = s.cfg
    ests = (Estimator.VGNAV, Estimator.SATLOC_KF) if cfg.baseline else (Estimator.VGNAV,)
    cheap = {Ablation.NO_LAYER1: 2, Ablation.NO_LAYER2: 1, Ablation.NO_LAYER3: 1}
    keys = sorted(((row, e) for row in cfg.rows for e in ests), key=lambda k: cheap.get(k[0], 0))  # long ones first
    out: list[SurveyRun] = []
    if _can_fork(cfg.workers) and len(keys) > 1:
        _CTX = s
        try:
            with _pool(min(cfg.workers, len(keys))) as pool:
                for run in pool.imap_unordered(_job, keys):
                    say(f"seed {s.seed}: {run.config.value} / {run.estimator.value} done in {run.wall_s:.0f} s")
                    out.append(run)
        finally:
            _CTX = None
    else:
        for k in keys:
            out.append(_execute(s, *k))
            say(f"seed {s.seed}: {k[0].value} / {k[1].value} done in {out[-1].wall_s:.0f} s")
    order = {k: i for i, k in enumerate((row, e) for row in cfg.rows for e in ests)}
    return sorted(out, key=lambda r: order[(r.config, r.estimator)])


# ------------------------------------------------------------------ experiment

def _validate(cfg: SatlocSurveyConfig) -> None:
    if not cfg.seeds or any(int(x) < 0 for x in cfg.seeds):
        raise VgnavError(f"seeds must be non-negative integers, got {cfg.seeds}")
    if not cfg.duration > cfg.gnss_until + 5.0:
        raise VgnavError(f"duration {cfg.duration:g} s must exceed gnss_until {cfg.gnss_until:g} s by more than 5 s")
    if not cfg.gnss_until > 3.0:
        raise VgnavError(f"gnss_until {cfg.gnss_until:g} s leaves no time to initialise (needs > 3 s)")
    if not cfg.camera_rate > 0:
        raise VgnavError(f"camera_rate must be > 0 Hz, got {cfg.camera_rate}")
    if not cfg.rows:
        raise VgnavError("no ablation configuration to run")
    if int(cfg.workers) < 1:
        raise VgnavError(f"workers must be >= 1, got {cfg.workers}")


def run_satloc_survey(cfg: SatlocSurveyConfig, out_dir: str | Path, progress=None) -> SatlocSurveyReport:
    """Simulate, run the ablation for vgnav and the SatLoc KF, tabulate, plot and log (module docstring).

    Args:
        cfg: the experiment. out_dir: output folder (created).
        progress: optional callable(str) told about each step.

    Raises:
        VgnavError: on an invalid configuration.
    """
    # The output module imports this one (its data types and metrics): imported here, not at the top.
    from vgnav.experiments.satloc_survey_report import format_tables, write_plots, write_rerun

    _validate(cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _s: None)
    runs: list[SurveyRun] = []
    gts: dict[int, Trajectory] = {}
    files: list[Path] = []
    metrics: dict = {"config": _config_dict(cfg), "seeds": {}}
    for seed in cfg.seeds:
        w0 = time.perf_counter()
        s = _prepare(cfg, int(seed), say)
        seed_runs = _run_seed(s, say)
        runs += seed_runs
        gts[s.seed] = s.gt
        if cfg.plots:
            say(f"seed {s.seed}: plots")
            files += write_plots(out, s, seed_runs)
        if cfg.rerun:
            say(f"seed {s.seed}: Rerun recording")
            name = "satloc_survey.rrd" if len(cfg.seeds) == 1 else f"satloc_survey_seed{s.seed}.rrd"
            files.append(write_rerun(out / name, s, seed_runs))
        metrics["seeds"][str(s.seed)] = _seed_metrics(cfg, s, seed_runs, time.perf_counter() - w0)
        del s
    metrics["layer_cost_ms"] = _cost(runs)
    tables = format_tables(cfg, metrics)
    files = [_write_text(out / "tables.txt", tables), _write_json(out / "metrics.json", metrics)] + files
    return SatlocSurveyReport(tables=tables, metrics=metrics, runs=tuple(runs), groundtruth=gts, files=tuple(files))


def _config_dict(cfg: SatlocSurveyConfig) -> dict:
    return {"seeds": [int(x) for x in cfg.seeds], "duration": cfg.duration, "gnss_until": cfg.gnss_until,
            "eval_from": cfg.t_eval, "camera_rate": cfg.camera_rate, "resolution": list(cfg.resolution),
            "mode": cfg.mode.value, "rows": [r.value for r in cfg.rows], "baseline": cfg.baseline,
            "success_threshold_m": cfg.success_threshold, "map_gsd": cfg.map_gsd, "workers": cfg.workers,
            "kf_compass": None if cfg.kf_compass is None else {
                "rate_hz": cfg.kf_compass.rate_hz, "sigma_deg": cfg.kf_compass.sigma_deg,
                "bias_sigma_deg": cfg.kf_compass.bias_sigma_deg}}


def _seed_metrics(cfg: SatlocSurveyConfig, s: _Seed, runs: list[SurveyRun], wall: float) -> dict:
    d: dict = {"wall_s": wall, "frames": len(s.frames), "rows": {}}
    for r in runs:
        e = {"online": trajectory_metrics(r.online, s.gt, cfg.t_eval, cfg.success_threshold),
             "final": None if r.final is None else trajectory_metrics(r.final, s.gt, cfg.t_eval,
                                                                      cfg.success_threshold),
             "layers": layer_stats(r.records, s.gt, s.frames.body_T_cam), "wall_s": r.wall_s,
             "update_ms_median": None if not np.isfinite(r.update_ms) else r.update_ms}
        cost = sum(x.cost_s for x in r.records if np.isfinite(x.cost_s))
        n_frames = len({round(x.t, 6) for x in r.records})
        e["layer_throughput_hz"] = n_frames / cost if cost > 0 else None  # frames per second of layer compute
        d["rows"].setdefault(r.config.value, {})[r.estimator.value] = e
    return d


def _cost(runs: list[SurveyRun]) -> dict:
    cost = {}
    for layer in LayerId:
        c = np.array([x.cost_s for r in runs for x in r.records if x.layer is layer and np.isfinite(x.cost_s)]) * 1e3
        cost[layer.name.lower()] = {"n": int(c.size), "median_ms": float(np.median(c)) if c.size else None,
                                    "p95_ms": float(np.percentile(c, 95)) if c.size else None,
                                    "paper_ms": PAPER_COST_MS[layer]}
    return cost


def _write_text(path: Path, text: str) -> Path:
    return write_text_atomic(path, text)


def _write_json(path: Path, obj: dict) -> Path:
    return write_json_atomic(path, obj)
