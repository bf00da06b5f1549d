"""Run estimators over a flight, write their outputs, compare them.

Library side of ``vgnav run`` and ``vgnav demo``. Output files per mode
(``DIR/<mode>.tum`` etc.) are listed in docs/cli.md. TUM times are absolute
seconds (flight stamps / 1e9), so ``vgnav eval DIR/batch.tum FLIGHT`` works.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vgnav.errors import VgnavError
from vgnav.estimation.config import DelayPolicy, EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import RunResult, run_estimator
from vgnav.estimation.health import VOCABULARY, HealthFlag, HealthTrack, covariance_ok, health_track
from vgnav.estimation.measurements import LandmarkPoseFix, PositionFix
from vgnav.estimation.stream import StreamOptions, flight_stream, groundtruth_trajectory
from vgnav.flight import NS_PER_S, Flight
from vgnav.io.atomic import atomic_path
from vgnav.io.health_csv import write_health_csv, write_innovations_csv
from vgnav.io.tum import write_cov_csv, write_tum
from vgnav.metrics.align import Alignment
from vgnav.metrics.evaluate import EvalReport, evaluate
from vgnav.pipelines.flight_vision import (Baseline, VisionContext, VisionOptions, frontends_for,
                                          run_satloc_kf_on_flight, run_val_ekf_on_flight)
from vgnav.trajectory import Trajectory


@dataclass(frozen=True)
class RunOptions:
    """What ``run_flight`` runs.

    Attributes:
        modes: back-ends to run, in order: :class:`EstimatorMode` (factor graph) or
            :class:`~vgnav.pipelines.flight_vision.Baseline` (paper-faithful VAL EKF /
            SatLoc KF).
        base: estimator options shared by all modes (mode and IMU noise are set per flight).
        stream: which sensors feed the estimators.
        vision: camera front-ends (landmark poses or SatLoc layers), by what the flight has.
    """

    modes: tuple = tuple(EstimatorMode)
    base: EstimatorConfig = field(default_factory=EstimatorConfig)
    stream: StreamOptions = field(default_factory=StreamOptions)
    vision: VisionOptions = field(default_factory=VisionOptions)


@dataclass(frozen=True)
class ModeOutcome:
    """One mode's result and (with ground truth) its evaluation."""

    result: RunResult
    final_report: EvalReport | None
    online_report: EvalReport | None


def estimator_config(flight: Flight, mode: EstimatorMode, base: EstimatorConfig) -> EstimatorConfig:
    """The estimator options for ``flight`` in ``mode`` (IMU noise and mounting from sensor.yaml)."""
    imu = replace(base.imu, noise=flight.imu.noise, body_T_imu=flight.imu.body_T_sensor)
    return replace(base, mode=mode, imu=imu)


def _evaluate(est: Trajectory, gt: Trajectory | None) -> EvalReport | None:
    """Unaligned evaluation (the world frame is absolute); None without ground truth or overlap."""
    if gt is None:
        return None
    try:
        return evaluate(est, gt, align=Alignment.NONE)  # association drops samples outside GT's span
    except VgnavError:
        return None


def run_flight(flight: Flight, opts: RunOptions = RunOptions(), progress=None, *, vision_context=None
               ) -> dict:
    """Run every requested mode over ``flight`` (measurements in arrival order).

    Args:
        vision_context: a prepared :class:`~vgnav.pipelines.flight_vision.VisionContext`
            (e.g. with the simulator's in-memory frames); default: built from the flight.

    Raises:
        VgnavError: when the flight cannot be estimated (e.g. nothing to initialise from).
    """
    stream = flight_stream(flight, opts.stream)
    gt = groundtruth_trajectory(flight)
    ctx = vision_context or VisionContext(flight, opts.vision)
    out: dict = {}
    for mode in opts.modes:
        cfg = estimator_config(flight, EstimatorMode.FILTER if isinstance(mode, Baseline) else mode, opts.base)
        try:
            if mode is Baseline.VAL_EKF:
                res, _loop = run_val_ekf_on_flight(ctx, stream)
            elif mode is Baseline.SATLOC_KF:
                res, _loop = run_satloc_kf_on_flight(ctx, stream, cfg)
            else:
                res = run_estimator(stream, cfg, frontends=frontends_for(ctx))
        except ValueError as exc:
            raise VgnavError(f"{flight.name}: {mode.value}: {exc}") from exc
        res = with_health(res, stream)
        out[mode] = ModeOutcome(res, _evaluate(res.final, gt),
                                None if res.online is None else _evaluate(res.online, gt))
        if progress is not None:
            progress(mode)
    return out


def with_health(res: RunResult, stream) -> RunResult:
    """``res`` with health tracks: a baseline filter's result gets them from the stream's
    absolute measurements and its covariances (the factor-graph modes compute their own)."""
    if res.health_final is not None and (res.online is None or res.health_online is not None):
        return res
    aids = np.array([m.t for m in stream.measurements if isinstance(m, (PositionFix, LandmarkPoseFix))])

    def track(traj: Trajectory | None, causal: bool) -> HealthTrack | None:
        if traj is None:
            return None
        ok = None if traj.cov_p is None else np.array([covariance_ok(c) for c in traj.cov_p])
        return health_track(traj.t, aids, causal=causal, cov_ok=ok, faults=tuple(stream.faults))

    return replace(res, health_final=res.health_final or track(res.final, False),
                   health_online=res.health_online or track(res.online, True))


def inconsistent_outputs(outcomes: dict) -> list[str]:
    """Names of the outputs (``<mode>`` / ``<mode>_online``) with any ``inconsistent`` state."""
    bad = []
    for mode, oc in outcomes.items():
        for suffix, tr in (("", oc.result.health_final), ("_online", oc.result.health_online)):
            if tr is not None and tr.any_flag(HealthFlag.INCONSISTENT.value):
                bad.append(f"{mode.value}{suffix}")
    return bad


def health_summary(track: HealthTrack | None) -> str:
    """A short health cell for the table: the worst condition and its share of states."""
    if track is None or not track.flags:
        return "-"
    n = len(track.flags)
    c = track.counts()
    faults = sorted({k[len("fault_"):] for f in track.flags for k in f if k.startswith("fault_")})
    if c[HealthFlag.INCONSISTENT.value]:
        return f"INCONSISTENT {100 * c[HealthFlag.INCONSISTENT.value] / n:.0f}%"
    if faults:
        return "fault " + ",".join(faults)
    if c[HealthFlag.DEAD_RECKONING.value]:
        return f"dr {100 * c[HealthFlag.DEAD_RECKONING.value] / n:.0f}%"
    if c[HealthFlag.INIT.value]:
        return f"init {100 * c[HealthFlag.INIT.value] / n:.0f}%"
    return "ok"


def _abs_times(traj: Trajectory, t0_ns: int) -> Trajectory:
    return replace(traj, t=traj.t + t0_ns / NS_PER_S)


def write_outputs(flight: Flight, outcomes: dict[EstimatorMode, ModeOutcome], out_dir: str | Path) -> list[Path]:
    """Write ``<mode>.tum``, ``<mode>_online.tum``, ``<mode>_cov.csv``, ``<mode>_online_cov.csv``,
    ``<mode>[_online]_health.csv``, ``<mode>_innovations.csv`` and ``metrics.json`` into
    ``out_dir``. Returns the written paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    t0 = flight.t0_ns
    for mode, oc in outcomes.items():
        name = mode.value
        res = oc.result
        for suffix, traj, health in (("", res.final, res.health_final), ("_online", res.online, res.health_online)):
            if traj is None:
                continue
            ta = _abs_times(traj, t0)
            write_tum(out / f"{name}{suffix}.tum", ta)
            written.append(out / f"{name}{suffix}.tum")
            if traj.cov_p is not None:
                write_cov_csv(out / f"{name}{suffix}_cov.csv", ta.t, traj.cov_p)
                written.append(out / f"{name}{suffix}_cov.csv")
            if health is not None:
                write_health_csv(out / f"{name}{suffix}_health.csv", health, t0)
                written.append(out / f"{name}{suffix}_health.csv")
        if res.innovations:
            write_innovations_csv(out / f"{name}_innovations.csv", res.innovations, t0)
            written.append(out / f"{name}_innovations.csv")
    if outcomes:
        metrics = metrics_dict(outcomes)
        path = out / "metrics.json"
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(metrics, indent=2, allow_nan=False))
        written.append(path)
    return written


def _summary(rep: EvalReport | None) -> dict | None:
    return None if rep is None else rep.to_dict()


def metrics_dict(outcomes: dict[EstimatorMode, ModeOutcome]) -> dict:
    """JSON-friendly metrics per mode (final and online)."""
    out = {}
    for mode, oc in outcomes.items():
        st = oc.result.stats
        ut = np.asarray(st.update_times) * 1e3
        out[mode.value] = {
            "final": _summary(oc.final_report),
            "online": _summary(oc.online_report),
            "states": st.states,
            "updates": st.updates,
            "rejected_old_measurements": st.rejected_old,
            "rebuilds": st.rebuilds,
            "wall_time_s": st.wall_time,
            "update_ms_median": float(np.median(ut)) if ut.size else None,
            "update_ms_p95": float(np.percentile(ut, 95)) if ut.size else None,
            "health": {"vocabulary": list(VOCABULARY),
                       "final": _counts(oc.result.health_final),
                       "online": _counts(oc.result.health_online),
                       "faults": [{"kind": e.kind, "t_start_s": e.t_start, "t_end_s": e.t_end,
                                   "count": e.count, "detail": e.detail} for e in oc.result.faults]},
            "innovations": _innovation_stats(oc.result),
        }
    return out


def _counts(track: HealthTrack | None) -> dict | None:
    if track is None:
        return None
    return {"states": len(track.flags), **track.counts()}


def _innovation_stats(res: RunResult) -> dict:
    nis = np.array([m.nis for m in res.innovations if np.isfinite(m.nis)])
    return {"count": len(res.innovations), "accepted": sum(bool(m.accepted) for m in res.innovations),
            "nis_mean": float(nis.mean()) if nis.size else None,
            "nis_median": float(np.median(nis)) if nis.size else None}


def comparison_table(outcomes: dict[EstimatorMode, ModeOutcome]) -> str:
    """Plain-text comparison of the modes (RMSE = SatLoc's MLE; success = share of length under 25 m)."""
    head = (f"{'mode':<10} {'final RMSE':>10} {'final max':>9} {'online RMSE':>11} {'online max':>10} "
            f"{'success':>7} {'NEES':>6} {'states':>6} {'upd ms':>6} {'time s':>6}  health")
    lines = [head, "-" * len(head)]

    def f(x: float | None, w: int, p: int = 2) -> str:
        return f"{x:>{w}.{p}f}" if x is not None and np.isfinite(x) else f"{'-':>{w}}"

    for mode, oc in outcomes.items():
        fr, orp = oc.final_report, oc.online_report
        st = oc.result.stats
        rep = orp or fr  # the online estimate where the mode has one
        succ = rep.success_rate * 100 if rep is not None else None
        nees = rep.nees.mean if rep is not None and rep.nees is not None else None
        lines.append(
            f"{mode.value:<10} {f(fr.raw.rmse if fr else None, 10)} {f(fr.raw.max if fr else None, 9)} "
            f"{f(orp.raw.rmse if orp else None, 11)} {f(orp.raw.max if orp else None, 10)} {f(succ, 6, 1)}% "
            f"{f(nees, 6)} {st.states:>6} {f(float(np.median(st.update_times)) * 1e3 if st.update_times else None, 6)} "
            f"{f(st.wall_time, 6, 1)}  {health_summary(oc.result.health_online or oc.result.health_final)}")
    lines.append("RMSE = SatLoc's MLE [m]; success = share of path length with error < 25 m and NEES = mean "
                 "position NEES (3 dof, ideal 3), both of the online estimate where a mode has one; "
                 "health = worst flag of that estimate without ground truth (INCONSISTENT > fault > dr = dead "
                 "reckoning > init) and its share of states")
    return "\n".join(lines)


__all__ = ["RunOptions", "ModeOutcome", "run_flight", "write_outputs", "comparison_table", "metrics_dict",
           "estimator_config", "DelayPolicy", "with_health", "inconsistent_outputs", "health_summary"]
