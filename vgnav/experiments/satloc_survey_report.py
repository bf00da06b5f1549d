"""Outputs of the SatLoc survey experiment: the text tables, the PNG plots and the Rerun recording.

Moved out of :mod:`vgnav.experiments.satloc_survey` (which runs the experiment and
computes the metrics, and calls these once per seed / once at the end):

* :func:`format_tables`: ``tables.txt`` from the experiment's metrics dict (Table 5
  ablation, per-layer acceptance / confidence / error, the mean over seeds and the
  per-frame layer cost);
* :func:`write_plots`: per seed ``trajectories_seed<N>.png``,
  ``layer_confidence_seed<N>.png``, ``horizontal_error_seed<N>.png`` and (with several
  ablation rows) ``ablation_error_seed<N>.png``;
* :func:`write_rerun`: per seed the ``.rrd`` recording (trajectories with 3 sigma
  bounds, horizontal errors, camera frames, Layer 1 view/map-window matches, layer
  confidences and errors against ground truth).

Errors are horizontal, in the local ENU frame [m] (Layer 3: [m/s]); times are seconds
since the flight's start.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vgnav.experiments.satloc_survey import (LAYER_NAMES, Ablation, Estimator, SatlocSurveyConfig, SurveyRun, _Seed,
                                             horizontal_errors, layer_errors)
from vgnav.maps.pyramid import MapPyramid
from vgnav.pipelines.satloc import LayerId
from vgnav.trajectory import Trajectory

__all__ = ["format_tables", "write_plots", "write_rerun"]


# ------------------------------------------------------------------ tables

def _f(x, w: int, p: int = 2, scale: float = 1.0) -> str:
    return f"{x * scale:>{w}.{p}f}" if x is not None and np.isfinite(x) else f"{'-':>{w}}"


def format_tables(cfg: SatlocSurveyConfig, m: dict) -> str:
    """The text of ``tables.txt`` from the metrics dict ``m`` built by
    :func:`~vgnav.experiments.satloc_survey.run_satloc_survey`."""
    ests = ("satloc-kf", "vgnav") if cfg.baseline else ("vgnav",)
    mode = cfg.mode.value
    lines: list[str] = []
    for seed, d in m["seeds"].items():
        w, h = cfg.resolution
        lines += [f"SatLoc survey (simulated), seed {seed}: {cfg.duration:g} s, {w}x{h} px @ {cfg.camera_rate:g} Hz, "
                  f"GNSS until {cfg.gnss_until:g} s; horizontal errors on t >= {cfg.t_eval:g} s; "
                  f"success = share of path with error < {cfg.success_threshold:g} m",
                  "SatLoc KF attitude: INS " + ("without heading aid" if cfg.kf_compass is None else
                                                f"+ simulated compass ({cfg.kf_compass.rate_hz:g} Hz, "
                                                f"{cfg.kf_compass.sigma_deg:g} deg noise, "
                                                f"{cfg.kf_compass.bias_sigma_deg:g} deg bias sigma)")
                  if cfg.baseline else "", "",
                  "Table 5 - ablation: MLE [m] (RMSE), success [%], output rate [Hz] (estimates per second)"]
        head = f"  {'configuration':<30}"
        if cfg.baseline:
            head += f" | {'KF MLE':>7} {'succ':>6} {'rate':>5}"
        head += f" | {mode + ' MLE':>14} {'final':>7} {'succ':>6} {'rate':>5} | {'KF/vgnav':>8}"
        lines += [head, "  " + "-" * (len(head) - 2)]
        for row in cfg.rows:
            rd = d["rows"].get(row.value, {})
            line = f"  {row.label:<30}"
            kf = rd.get("satloc-kf", {}).get("online") if cfg.baseline else None
            if cfg.baseline:
                line += (f" | {_f(kf and kf['mle'], 7)} {_f(kf and kf['success'], 5, 1, 100)}% "
                         f"{_f(kf and kf['rate_hz'], 5, 1)}")
            v = rd.get("vgnav", {})
            on, fi = v.get("online"), v.get("final")
            ratio = (kf["mle"] / on["mle"]) if (kf and on and kf["mle"] and on["mle"]) else None
            line += (f" | {_f(on and on['mle'], 14)} {_f(fi and fi['mle'], 7)} {_f(on and on['success'], 5, 1, 100)}% "
                     f"{_f(on and on['rate_hz'], 5, 1)} | {_f(ratio, 8)}")
            lines.append(line)
        lines += ["", "Layers in the vgnav runs: accepted/attempts, mean confidence, median error "
                      "(L1 fix [m], L2 displacement [m], L3 velocity [m/s])"]
        for row in cfg.rows:
            lay = d["rows"].get(row.value, {}).get("vgnav", {}).get("layers", {})
            parts = []
            for k in ("absolute", "vo", "flow"):
                x = lay.get(k) or {}
                if not x.get("attempts"):
                    parts.append(f"{'(off)':>22}")
                    continue
                parts.append(f"{x['accepted']:>5}/{x['attempts']:<5} {_f(x['mean_confidence'], 4)} "
                             f"{_f(x['error_median'], 6)}")
            lines.append(f"  {row.label:<30} " + "  ".join(parts))
        walls = [f"{row.value}/{e} {d['rows'][row.value][e]['wall_s']:.0f}" for row in cfg.rows for e in ests
                 if e in d["rows"].get(row.value, {})]
        lines += ["", "  run wall time [s]: " + ", ".join(walls),
                  f"  seed total (simulation, map, rendering, runs, outputs) [s]: {_f(d['wall_s'], 0, 0)}", ""]
    if len(m["seeds"]) > 1:
        lines += [f"Mean over seeds {', '.join(m['seeds'])}: online MLE [m] / success [%]"]
        for row in cfg.rows:
            parts = []
            for e, key in ((e, "online") for e in ests):
                xs = [d["rows"].get(row.value, {}).get(e, {}).get(key) for d in m["seeds"].values()]
                mle = [x["mle"] for x in xs if x and x["mle"] is not None]
                suc = [x["success"] for x in xs if x and x["success"] is not None]
                parts.append(f"{e} {_f(np.mean(mle) if mle else None, 7)} / "
                             f"{_f(np.mean(suc) if suc else None, 5, 1, 100)}")
            lines.append(f"  {row.label:<30} " + "   ".join(parts))
        lines.append("")
    c = m["layer_cost_ms"]
    lines += ["Per-frame layer cost [ms] over all runs (median / p95; paper, on an NPU):"]
    for layer in LayerId:
        x = c[layer.name.lower()]
        lines.append(f"  {LAYER_NAMES[layer]:<8} {_f(x['median_ms'], 7, 1)} / {_f(x['p95_ms'], 6, 1)}   "
                     f"(paper {x['paper_ms']:g}; n = {x['n']})")
    return "\n".join(lines) + "\n"

# ------------------------------------------------------------------ plots and Rerun

def _layer_series(records, layer: LayerId, max_gap: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """(t, confidence) of a layer's accepted outputs; a NaN after each gap over ``max_gap`` [s] breaks plot lines."""
    ok = [r for r in records if r.layer is layer and r.ok]
    t, c = np.array([r.t for r in ok]), np.array([r.confidence for r in ok])
    cut = np.flatnonzero(np.diff(t) > max_gap) + 1
    return np.insert(t, cut, t[cut - 1] if cut.size else []), np.insert(c, cut, np.nan)


def _herr(traj: Trajectory, gt: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    t, _g, e = horizontal_errors(traj, gt, -np.inf)
    return t, e


def _named(runs: list[SurveyRun], mode: str) -> dict[str, Trajectory]:
    out = {}
    for r in runs:
        if r.config is not Ablation.FULL:
            continue
        if r.estimator is Estimator.SATLOC_KF:
            out["SatLoc KF"] = r.online
        else:
            out[f"vgnav {mode} online"] = r.online
            if r.final is not None:
                out[f"vgnav {mode} final"] = r.final
    return out


def write_plots(out: Path, s: _Seed, runs: list[SurveyRun]) -> list[Path]:
    """Write the PNG plots of one seed's runs into ``out``; returns their paths."""
    from vgnav.viz import plots

    cfg, tag = s.cfg, f"seed{s.seed}"
    files = []
    full = [r for r in runs if r.config is Ablation.FULL and r.estimator is Estimator.VGNAV]
    l1 = [x for x in full[0].records if x.layer is LayerId.ABSOLUTE and x.ok] if full else []
    pts = {"Layer 1 fixes": np.array([x.value for x in l1])} if l1 else None
    named = _named(runs, cfg.mode.value)
    files.append(plots.plot_trajectories_en(out / f"trajectories_{tag}.png", s.gt, named, points=pts,
                                            title=f"SatLoc survey, seed {s.seed}: trajectories (ENU)"))
    if full:
        files.append(plots.plot_series(out / f"layer_confidence_{tag}.png",
                                       {LAYER_NAMES[k]: _layer_series(full[0].records, k, 2.0) for k in LayerId},
                                       ylabel="confidence", title="Layer confidences (vgnav, full pipeline)"))
    err = {k: _herr(v, s.gt) for k, v in named.items()}
    files.append(plots.plot_series(out / f"horizontal_error_{tag}.png", err, ylabel="horizontal error [m]",
                                   title="Horizontal error: SatLoc KF vs vgnav (full pipeline)", logy=True))
    abl = {f"{r.estimator.value} {r.config.value}": _herr(r.online, s.gt) for r in runs}
    if len(cfg.rows) > 1:
        files.append(plots.plot_series(out / f"ablation_error_{tag}.png", abl, ylabel="horizontal error [m]",
                                       title="Horizontal error of every ablation run (online)", logy=True))
    return files


def _window_pair(pyr: MapPyramid, fx):
    """The map crop around a fix's retrieval window and matches, and the matches in crop pixels."""
    lvl = pyr.levels[fx.level]
    x0, y0, w, h = fx.window_px
    mp = np.asarray(fx.matches_map_px, float).reshape(-1, 2)
    xs, ys = np.r_[x0, x0 + w, mp[:, 0]], np.r_[y0, y0 + h, mp[:, 1]]
    H, W = lvl.shape
    bx0, by0 = int(max(0, np.floor(xs.min()) - 8)), int(max(0, np.floor(ys.min()) - 8))
    bx1, by1 = int(min(W, np.ceil(xs.max()) + 8)), int(min(H, np.ceil(ys.max()) + 8))
    if bx1 - bx0 < 2 or by1 - by0 < 2:
        return None, None
    return lvl.gray[by0:by1, bx0:bx1], mp - np.array([bx0, by0], float)


def _blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(rrb.Horizontal(
        rrb.Vertical(rrb.Spatial3DView(origin="/world", name="trajectories"),
                     rrb.Horizontal(rrb.Spatial2DView(origin="/camera", name="camera"),
                                    rrb.Spatial2DView(origin="/satloc", name="Layer 1: view | map window"))),
        rrb.Vertical(rrb.TimeSeriesView(origin="/horizontal_error", name="horizontal error [m]"),
                     rrb.TimeSeriesView(origin="/bounds", name="error and ±3σ [m]"),
                     rrb.TimeSeriesView(origin="/layers/confidence", name="layer confidence"),
                     rrb.TimeSeriesView(origin="/layers/error", name="layer error vs truth")),
        column_shares=[3, 2]), collapse_panels=True)


def write_rerun(path: Path, s: _Seed, runs: list[SurveyRun]) -> Path:
    """Write the Rerun recording of one seed's runs to ``path``; returns ``path``."""
    from vgnav.viz.rerun_frames import log_frame_image, log_satloc_match
    from vgnav.viz.rerun_log import close_recording, log_series, log_trajectories, open_recording

    cfg = s.cfg
    rec = open_recording(path, application_id="vgnav-satloc-survey", default_blueprint=_blueprint())
    res = {}
    for r in runs:
        if r.config is Ablation.FULL:
            res["satloc-kf" if r.estimator is Estimator.SATLOC_KF else cfg.mode.value] = (
                r.final if r.final is not None else r.online, r.online)
    log_trajectories(rec, s.gt, res, sigmas=(3.0,))
    for name, (final, online) in res.items():
        log_series(rec, f"horizontal_error/{name}/online", *_herr(online, s.gt), name=f"{name} online")
        if final is not online:
            log_series(rec, f"horizontal_error/{name}/final", *_herr(final, s.gt), name=f"{name} final")
    ft = (np.asarray(s.frames.stamps_ns) - s.flight.t0_ns) / 1e9
    step = max(1, int(round(cfg.frame_log_period * cfg.camera_rate)))
    for i in range(0, len(s.frames), step):
        log_frame_image(rec, "camera/image", float(ft[i]), s.frames.gray(i), max_width=640)
    full = [r for r in runs if r.config is Ablation.FULL and r.estimator is Estimator.VGNAV]
    if full:
        run = full[0]
        for t, gray, result in run.views:
            fx = result.fix if result.fix is not None else result.rejected
            window, uv = (None, None) if fx is None else _window_pair(s.pyramid, fx)
            log_satloc_match(rec, t, gray, window, None if window is None else fx.matches_image_px, uv)
        units = {LayerId.ABSOLUTE: "m", LayerId.VO: "m", LayerId.FLOW: "m/s"}
        for layer in LayerId:
            t, c = _layer_series(run.records, layer)
            log_series(rec, f"layers/confidence/layer{layer.value}", t, c, name=LAYER_NAMES[layer])
            t, e = layer_errors(run.records, layer, s.gt, s.frames.body_T_cam)
            log_series(rec, f"layers/error/layer{layer.value}", t, e, name=f"{LAYER_NAMES[layer]} [{units[layer]}]")
    close_recording(rec)
    return path
