"""The VAL paper's AFRC approach-and-landing experiment, reproduced on a simulated flight.

``run_afrc_landing`` simulates the AFRC approach with the forward camera
(:mod:`vgnav.sim.camera_sim`, landing scene day or night), GNSS fixes until
``gnss_until`` (the initialisation; denied afterwards), barometer and IMU; runs
the paper's VAL EKF (landmark front-end in its loop, 2.38 s steps) and vgnav's
estimators with the same front-end in *their* loop (iSAM2 online and smoothed,
the EKF-compatible filter); and writes tables shaped like the paper's:

* Table 6 — runtime per stage (detection + correspondence, COPOSIT, EKF / smoother
  update): mean, median, min, max, std [ms];
* Tables 7-8 — per-axis error statistics with and without landmark poses (times
  within one frame of an accepted pose vs the rest after the start), plus the final
  10 s before touchdown;
* Fig. 21 — detections / predicted-in-view / matched landmarks per frame (PNG);
* Fig. 29 — position magnitude and error of every estimator (PNG);

per-axis errors with ±2σ/3σ bounds (PNG), and a Rerun recording with camera
frames (predicted, detected, matched landmarks), trajectories and bounds.
Outputs: ``tables.txt``, ``metrics.json``, ``*.png``, ``afrc_landing.rrd``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.stream import StreamOptions, flight_stream, groundtruth_trajectory
from vgnav.io.atomic import write_json_atomic, write_text_atomic
from vgnav.pipelines.flight_vision import (CachedFrames, VisionContext, VisionMode, VisionOptions, frontends_for,
                                          run_val_ekf_on_flight)
from vgnav.pipelines.val import FrameStatus, ValPipelineConfig
from vgnav.runner import estimator_config
from vgnav.sim import FixParams, Scenario, SimConfig, default_sensors, simulate
from vgnav.sim.camera_sim import landing_camera
from vgnav.sim.scenarios import LANDING
from vgnav.trajectory import Trajectory

__all__ = ["AfrcConfig", "AfrcReport", "run_afrc_landing", "stage_stats", "error_table"]

AXES = ("E", "N", "U")


@dataclass(frozen=True)
class AfrcConfig:
    """The experiment.

    Attributes:
        seed: simulation seed. duration: flight length [s] (the approach ends ~158.5 s).
        camera_rate: frame rate [Hz]. resolution: (width, height) [px] at 84 x 44.3 deg.
            Default: the paper's 4096 x 2160 camera at 2 Hz (rendering a 4K frame takes
            ~0.7 s here). At 1024 px the cones along the TLOF sides and the lead-in line
            are unresolved beyond ~110 m, and no pose is measured until then.
        night: night scene (landmarks are lights; the light detector is used).
        gnss_until: GNSS fixes only before this time [s] (initialisation), denied after.
        modes: vgnav estimators to run (each with the front-end in its loop).
        val_ekf: run the paper's VAL EKF too.
        rerun, plots: write the .rrd / the PNGs.
        overlay_every: log every k-th camera frame with its overlays to Rerun.
    """

    seed: int = 1
    duration: float = 160.0
    camera_rate: float = 2.0
    resolution: tuple[int, int] = (4096, 2160)
    night: bool = False
    gnss_until: float = 25.0
    modes: tuple[EstimatorMode, ...] = (EstimatorMode.ISAM2, EstimatorMode.FILTER)
    val_ekf: bool = True
    rerun: bool = True
    plots: bool = True
    overlay_every: int = 10


@dataclass(frozen=True)
class AfrcReport:
    """What the experiment produced.

    Attributes:
        tables: the printed tables. metrics: the JSON content.
        trajectories: name -> estimate (``<mode>-online`` causal, ``<mode>-final`` smoothed, ``val-ekf``).
        groundtruth: the truth. records: front-end records of the first vgnav run (one per frame).
        files: written paths.
    """

    tables: str
    metrics: dict
    trajectories: dict[str, Trajectory]
    groundtruth: Trajectory
    records: tuple = ()
    files: tuple[Path, ...] = ()
    landmark_times: np.ndarray = field(default_factory=lambda: np.zeros(0))


def stage_stats(seconds) -> dict:
    """mean/median/min/max/std in milliseconds (NaN-free input; empty -> None values)."""
    x = np.asarray([v for v in seconds if np.isfinite(v)], float) * 1e3
    if x.size == 0:
        return {k: None for k in ("n", "mean", "median", "min", "max", "std")}
    return {"n": int(x.size), "mean": float(x.mean()), "median": float(np.median(x)), "min": float(x.min()),
            "max": float(x.max()), "std": float(x.std())}


def _with_landmarks_mask(t: np.ndarray, accepted_t: np.ndarray, tol: float) -> np.ndarray:
    """True where a landmark pose was accepted within ``tol`` seconds."""
    if accepted_t.size == 0:
        return np.zeros(t.shape, bool)
    k = np.clip(np.searchsorted(accepted_t, t), 1, accepted_t.size - 1) if accepted_t.size > 1 else np.zeros(t.size, int)
    near = np.minimum(np.abs(t - accepted_t[k]), np.abs(t - accepted_t[np.maximum(k - 1, 0)]))
    return near <= tol


def error_table(traj: Trajectory, gt: Trajectory, mask: np.ndarray) -> dict | None:
    """Per-axis mean |error|, RMSE, max [m] over the masked samples (None when empty)."""
    inside = (traj.t >= gt.t[0]) & (traj.t <= gt.t[-1]) & mask
    if not inside.any():
        return None
    e = traj.p[inside] - gt.interpolate(traj.t[inside]).p
    return {"n": int(inside.sum()), "mean_abs": np.abs(e).mean(axis=0).tolist(),
            "rmse": np.sqrt(np.mean(e ** 2, axis=0)).tolist(), "max_abs": np.abs(e).max(axis=0).tolist(),
            "norm_rmse": float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))), "norm_max": float(np.linalg.norm(e, axis=1).max())}


def _fmt_row(name: str, d: dict | None, key: str) -> str:
    if d is None:
        return f"  {name:<18} {'-':>8} {'-':>8} {'-':>8}   (no samples)"
    v = d[key]
    return f"  {name:<18} {v[0]:>8.2f} {v[1]:>8.2f} {v[2]:>8.2f}   (n={d['n']}, |e| max {d['norm_max']:.2f} m)"


def _stage_line(name: str, s: dict) -> str:
    if s["n"] is None:
        return f"  {name:<32} {'-':>8}"
    return (f"  {name:<32} {s['mean']:>8.2f} {s['median']:>8.2f} {s['min']:>8.2f} {s['max']:>8.2f} "
            f"{s['std']:>8.2f} {s['n']:>6}")


def run_afrc_landing(cfg: AfrcConfig, out_dir: str | Path, progress=None) -> AfrcReport:
    """Simulate, estimate, tabulate, plot and log the AFRC landing (see the module docstring).

    Args:
        cfg: the experiment. out_dir: output folder (created).
        progress: optional callable(str) told about each step.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _s: None)
    cam = landing_camera(rate_hz=cfg.camera_rate, resolution=tuple(cfg.resolution), night=cfg.night)
    sim = SimConfig(scenario=Scenario.LANDING, seed=cfg.seed, duration=cfg.duration,
                    fix=replace(FixParams(), outages=((cfg.gnss_until, 1e6),)))
    say("simulating the flight and building the scene")
    flight = simulate(sim, sensors=default_sensors() + (cam,))
    frames = CachedFrames(cam.frames(flight))
    vopts = VisionOptions(mode=VisionMode.LANDMARKS, val=ValPipelineConfig(overlay_every=cfg.overlay_every))
    ctx = VisionContext(flight, vopts, frames=frames)
    stream = flight_stream(flight, StreamOptions())
    gt = groundtruth_trajectory(flight)
    trajs: dict[str, Trajectory] = {}
    stage: dict[str, dict] = {}
    records: tuple = ()
    wall: dict[str, float] = {}
    if cfg.val_ekf:
        say("VAL EKF (paper) with the landmark front-end in its loop")
        w0 = time.perf_counter()
        res, loop = run_val_ekf_on_flight(ctx, stream)
        wall["val-ekf"] = time.perf_counter() - w0
        trajs["val-ekf"] = res.online
        stage["val-ekf: EKF (propagate + update)"] = stage_stats(loop.time_ekf)
        solved = [r for r in loop.records if np.isfinite(r.time_detect_match)]
        stage["val-ekf: detection + correspondence"] = stage_stats([r.time_detect_match for r in solved])
        stage["val-ekf: COPOSIT"] = stage_stats([r.time_solve for r in solved])
    for mode in cfg.modes:
        say(f"vgnav {mode.value} with the landmark front-end in its loop")
        fes = frontends_for(ctx)
        w0 = time.perf_counter()
        r = run_estimator(stream, estimator_config(flight, mode, EstimatorConfig()), frontends=fes)
        wall[mode.value] = time.perf_counter() - w0
        recs = fes[0].source.records
        if not records:
            records = tuple(recs)
        trajs[f"{mode.value}-online" if r.online is not None else mode.value] = r.online if r.online is not None \
            else r.final
        if mode is not EstimatorMode.FILTER and r.online is not None:
            trajs[f"{mode.value}-final"] = r.final
        done = [x for x in recs if np.isfinite(x.time_detect_match)]
        stage[f"{mode.value}: detection + correspondence"] = stage_stats([x.time_detect_match for x in done])
        stage[f"{mode.value}: COPOSIT"] = stage_stats([x.time_solve for x in done])
        stage[f"{mode.value}: back-end update"] = stage_stats(r.stats.update_times)
    accepted_t = np.array([x.t for x in records if x.status is FrameStatus.ACCEPTED])
    tol = 1.0 / cfg.camera_rate + 1e-6
    touchdown = LANDING.touchdown_time
    t_start = float(max(tr.t[0] for tr in trajs.values()))
    tables, metrics = _tables(cfg, trajs, gt, accepted_t, tol, touchdown, t_start, stage, wall, records)
    files = [_write_text(out / "tables.txt", tables), _write_json(out / "metrics.json", metrics)]
    if cfg.plots:
        say("plots")
        files += _plots(out, trajs, gt, records, accepted_t, tol, flight, t_start)
    if cfg.rerun:
        say("Rerun recording")
        files.append(_rerun(out / "afrc_landing.rrd", trajs, gt, records, frames))
    return AfrcReport(tables=tables, metrics=metrics, trajectories=trajs, groundtruth=gt, records=records,
                      files=tuple(files), landmark_times=accepted_t)


def _tables(cfg, trajs, gt, accepted_t, tol, touchdown, t_start, stage, wall, records):
    lines = [f"AFRC approach and landing (simulated): seed {cfg.seed}, {cfg.resolution[0]}x{cfg.resolution[1]} px "
             f"@ {cfg.camera_rate:g} Hz, {'night (lights)' if cfg.night else 'day'}, GNSS until {cfg.gnss_until:g} s",
             "", "Table 6 - runtime per stage [ms]: mean median min max std n"]
    lines += [_stage_line(k, v) for k, v in stage.items()]
    lines += ["  wall time per run [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in wall.items())]
    metrics: dict = {"config": {"seed": cfg.seed, "resolution": list(cfg.resolution), "camera_rate": cfg.camera_rate,
                                "night": cfg.night, "gnss_until": cfg.gnss_until, "duration": cfg.duration},
                     "runtime_ms": stage, "wall_s": wall, "errors": {}}
    final10 = None
    if gt.t[-1] >= touchdown - 1e-6:
        final10 = (touchdown - 10.0, touchdown)
    for title, key in (("Table 7 - with landmark poses (accepted within one frame): mean |error| per axis [m]",
                        "with"),
                       ("Table 8 - without landmark poses (after the start): mean |error| per axis [m]", "without"),
                       ("Final 10 s before touchdown (no landmarks in view): mean |error| per axis [m]", "final10")):
        lines += ["", title, f"  {'estimator':<18} {'E':>8} {'N':>8} {'U':>8}"]
        for name, tr in trajs.items():
            lm = _with_landmarks_mask(tr.t, accepted_t, tol)
            after = tr.t >= t_start
            if key == "with":
                mask = lm & after
            elif key == "without":
                mask = ~lm & after
            else:
                mask = np.zeros(tr.t.shape, bool) if final10 is None else (tr.t >= final10[0]) & (tr.t <= final10[1])
            d = error_table(tr, gt, mask)
            metrics["errors"].setdefault(name, {})[key] = d
            lines.append(_fmt_row(name, d, "mean_abs"))
    n = len(records)
    counts = {s.name: sum(1 for r in records if r.status is s) for s in FrameStatus}
    lines += ["", f"Frames: {n}; " + ", ".join(f"{k.lower()} {v}" for k, v in counts.items() if v),
              f"Landmark poses accepted from {accepted_t[0]:.1f} to {accepted_t[-1]:.1f} s" if accepted_t.size
              else "No landmark pose accepted"]
    metrics["frames"] = counts
    return "\n".join(lines) + "\n", metrics


def _write_text(path: Path, text: str) -> Path:
    return write_text_atomic(path, text)


def _write_json(path: Path, obj: dict) -> Path:
    return write_json_atomic(path, obj, default=float)


def _no_landmark_spans(t0: float, t1: float, accepted_t: np.ndarray, tol: float) -> list[tuple[float, float]]:
    if accepted_t.size == 0:
        return [(t0, t1)]
    spans, prev = [], t0
    for a in accepted_t:
        if a - prev > 2 * tol:
            spans.append((prev, a))
        prev = a
    if t1 - prev > 2 * tol:
        spans.append((prev, t1))
    return spans


def _plots(out: Path, trajs, gt, records, accepted_t, tol, flight, t_start) -> list[Path]:
    from vgnav.geo import LocalFrame
    from vgnav.landmarks import landmarks_enu
    from vgnav.viz import plots

    files = []
    t = np.array([r.t for r in records])
    files.append(plots.plot_detections(out / "detections.png", t, {
        "detections": np.array([r.n_detections for r in records]),
        "predicted in view": np.array([r.n_predicted for r in records]),
        "matched": np.array([r.n_matched for r in records])},
        title="Landmark detections per frame (VAL paper Fig. 21)"))
    files.append(plots.plot_position_magnitude(out / "position_magnitude.png", gt, trajs,
                                               title="Position magnitude (VAL paper Fig. 29)"))
    shade = _no_landmark_spans(t_start, gt.t[-1], accepted_t, tol)
    for name, tr in trajs.items():
        if tr.cov_p is not None:
            files.append(plots.plot_error_bounds(out / f"errors_{name}.png", gt, tr, name=name,
                                                 shade=shade))
    pts = landmarks_enu(flight.landmarks, LocalFrame.from_origin(flight.origin))
    files.append(plots.plot_trajectories_en(out / "trajectories.png", gt, trajs, points={"landmarks": pts},
                                            title="AFRC landing: trajectories (ENU about the helipad)"))
    return files


def _rerun(path: Path, trajs, gt, records, frames) -> Path:
    from vgnav.viz.rerun_frames import log_landmark_overlay
    from vgnav.viz.rerun_log import close_recording, log_series, log_trajectories, open_recording

    rec = open_recording(path, application_id="vgnav-afrc")
    log_trajectories(rec, gt, {k: (v, None) for k, v in trajs.items()}, sigmas=(2.0, 3.0))
    for i, r in enumerate(records):
        if r.overlay is not None:
            pred, det, mp, md = r.overlay
            log_landmark_overlay(rec, r.t, frames.gray(i), pred, det, mp, md)
    t = np.array([r.t for r in records])
    log_series(rec, "landmarks/matched", t, np.array([r.n_matched for r in records], float), name="matched")
    log_series(rec, "landmarks/detections", t, np.array([r.n_detections for r in records], float), name="detections")
    close_recording(rec)
    return path
