"""Run estimators over a flight, write their outputs, compare them.

Library side of ``vgnav run`` and ``vgnav demo``. Output files per mode
(``DIR/<mode>.tum`` etc.) are listed in docs/cli.md. TUM times are absolute
seconds (flight stamps / 1e9), so ``vgnav eval DIR/batch.tum FLIGHT`` works.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vgnav.errors import VgnavError
from vgnav.estimation.config import DelayPolicy, EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import RunResult, run_estimator
from vgnav.estimation.denial import deny_fixes, denied_errors, withheld_fixes
from vgnav.estimation.health import VOCABULARY, FaultEvent, HealthFlag, HealthTrack, covariance_ok, health_track
from vgnav.estimation.measurements import LandmarkPoseFix, PositionFix
from vgnav.estimation.stream import StreamOptions, flight_stream, groundtruth_trajectory
from vgnav.flight import NS_PER_S, Flight, ns_to_s
from vgnav.io.atomic import atomic_path
from vgnav.io.health_csv import write_health_csv, write_innovations_csv
from vgnav.io.tum import write_cov_csv, write_tum
from vgnav.loaders.common import IMU_RATE_MIN_HZ
from vgnav.metrics.align import Alignment
from vgnav.metrics.evaluate import EvalReport, evaluate
from vgnav.pipelines.flight_vision import (Baseline, VisionContext, VisionOptions, frontends_for,
                                          run_satloc_kf_on_flight, run_val_ekf_on_flight)
from vgnav.trajectory import Trajectory

#: A flight whose IMU is slower than ``IMU_RATE_MIN_HZ`` (the loaders' threshold) runs with a
#: warning and the health flag ``fault_imu_rate_low`` on every state (docs/faults.md).
IMU_RATE_LOW = "imu_rate_low"
#: Name of the autopilot's own estimate in the table, metrics.json and the output folder.
AUTOPILOT = "autopilot"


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
    """One mode's result and (with ground truth, else the GNSS track) its evaluation.

    Attributes:
        denied_final, denied_online: "error while denied": the error at the fixes that
            ``--deny`` / ``--fix-until`` withheld (:func:`vgnav.estimation.denial.denied_errors`);
            None without withheld fixes.
    """

    result: RunResult
    final_report: EvalReport | None
    online_report: EvalReport | None
    denied_final: dict | None = None
    denied_online: dict | None = None


@dataclass(frozen=True)
class TrackOutcome:
    """A reference track shown beside the modes (the autopilot's own estimate).

    Attributes:
        name: its row / metrics.json key (``autopilot``). source: where it came from.
        traj: the track on the estimator clock. report: its evaluation (as the modes').
        denied: its error at the withheld fixes (it had them: the autopilot was not denied).
    """

    name: str
    source: str
    traj: Trajectory
    report: EvalReport | None
    denied: dict | None = None


def estimator_config(flight: Flight, mode: EstimatorMode, base: EstimatorConfig) -> EstimatorConfig:
    """The estimator options for ``flight`` in ``mode`` (IMU noise and mounting from sensor.yaml)."""
    imu = replace(base.imu, noise=flight.imu.noise, body_T_imu=flight.imu.body_T_sensor)
    return replace(base, mode=mode, imu=imu)


def reference_of(flight: Flight) -> tuple[Trajectory | None, str | None]:
    """What the modes are scored against, on the estimator clock: the flight's ground truth,
    else its GNSS fixes (``fix0`` at their capture times: a position-only reference with
    identity orientations, e.g. for a flight log), else None. Returns (track, name)."""
    gt = groundtruth_trajectory(flight)
    if gt is not None:
        return gt, "groundtruth"
    fx = flight.fix
    if fx is None or len(fx.stamps_ns) < 2:
        return None, None
    t = ns_to_s(fx.stamps_ns, flight.t0_ns)
    keep = np.concatenate([[True], np.diff(t) > 0])  # the association needs increasing times
    p = np.asarray(fx.position, float).reshape(-1, 3)[keep]
    return Trajectory(t=np.asarray(t, float)[keep], p=p, q_wxyz=np.tile([1.0, 0.0, 0.0, 0.0], (p.shape[0], 1))), \
        "gnss_track"


def imu_rate_fault(stream) -> FaultEvent | None:
    """``imu_rate_low`` over the whole flight when the IMU's median rate is under
    :data:`IMU_RATE_MIN_HZ` (too slow for preintegration: a decimated log), else None."""
    t = np.asarray(stream.imu_t, float)
    if t.size < 2:
        return None
    d = np.diff(t)
    d = d[d > 0]
    if d.size == 0:
        return None
    rate = 1.0 / float(np.median(d))
    if rate >= IMU_RATE_MIN_HZ:
        return None
    return FaultEvent(kind=IMU_RATE_LOW, t_start=float(t[0]), t_end=float(t[-1]), count=int(t.size),
                      detail=f"IMU logged at {rate:.1f} Hz (median), under the {IMU_RATE_MIN_HZ:g} Hz IMU "
                             "preintegration needs: every estimate of this flight is poor")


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
    stream = deny_fixes(flight_stream(flight, opts.stream), opts.stream.deny)
    slow = imu_rate_fault(stream)
    if slow is not None:
        warnings.warn(f"{flight.name}: {slow.detail} (health flag fault_{IMU_RATE_LOW})", stacklevel=2)
        stream = replace(stream, faults=tuple(stream.faults) + (slow,))
    gt, _ = reference_of(flight)
    ref = withheld_fixes(flight, opts.stream.deny, opts.stream.fix_until)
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
                                None if res.online is None else _evaluate(res.online, gt),
                                denied_errors(res.final, ref), denied_errors(res.online, ref))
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


def write_outputs(flight: Flight, outcomes: dict[EstimatorMode, ModeOutcome], out_dir: str | Path,
                  tracks: tuple[TrackOutcome, ...] = (), denial: dict | None = None) -> list[Path]:
    """Write ``<mode>.tum``, ``<mode>_online.tum``, ``<mode>_cov.csv``, ``<mode>_online_cov.csv``,
    ``<mode>[_online]_health.csv``, ``<mode>_innovations.csv`` and ``metrics.json`` into
    ``out_dir`` (``tracks``: scored beside the modes in metrics.json; their TUM files are
    written by :func:`write_autopilot`). Returns the written paths."""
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
        metrics = metrics_dict(outcomes, tracks, reference=reference_of(flight)[1], denial=denial)
        path = out / "metrics.json"
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(metrics, indent=2, allow_nan=False))
        written.append(path)
    return written


def _summary(rep: EvalReport | None) -> dict | None:
    return None if rep is None else rep.to_dict()


def metrics_dict(outcomes: dict[EstimatorMode, ModeOutcome], tracks: tuple[TrackOutcome, ...] = (), *,
                 reference: str | None = None, denial: dict | None = None) -> dict:
    """JSON-friendly metrics per mode (final and online), then per reference track
    (``autopilot``: its ``final`` only), then ``reference`` (what was scored against:
    ``groundtruth`` or ``gnss_track``) and ``denial`` (the withheld windows) when given.
    Each mode and track has ``denied`` ("error while denied") when fixes were withheld."""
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
            "filter_handover_s": st.filter_handover_s,
            "wall_time_s": st.wall_time,
            "update_ms_median": float(np.median(ut)) if ut.size else None,
            "update_ms_p95": float(np.percentile(ut, 95)) if ut.size else None,
            "health": {"vocabulary": list(VOCABULARY),
                       "final": _counts(oc.result.health_final),
                       "online": _counts(oc.result.health_online),
                       "faults": [{"kind": e.kind, "t_start_s": e.t_start, "t_end_s": e.t_end,
                                   "count": e.count, "detail": e.detail} for e in oc.result.faults]},
            "innovations": _innovation_stats(oc.result),
            "imu_noise": None if oc.result.imu_noise is None else oc.result.imu_noise.to_dict(),
        }
        if getattr(st, "batch", None) is not None:  # batch: how LM ended (docs/estimation.md)
            out[mode.value]["convergence"] = st.batch.as_dict()
        if oc.denied_final is not None or oc.denied_online is not None:
            out[mode.value]["denied"] = {"final": oc.denied_final, "online": oc.denied_online}
    for tr in tracks:
        out[tr.name] = {"final": _summary(tr.report), "online": None, "reference_track": True, "source": tr.source,
                        "states": len(tr.traj)}
        if tr.denied is not None:
            out[tr.name]["denied"] = {"final": tr.denied, "online": None}
    if reference is not None:
        out["reference"] = reference
    if denial is not None:
        out["denial"] = denial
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


def comparison_table(outcomes: dict[EstimatorMode, ModeOutcome], tracks: tuple[TrackOutcome, ...] = (), *,
                     reference: str | None = None, denial: dict | None = None) -> str:
    """Plain-text comparison of the modes (RMSE = SatLoc's MLE; success = share of length under 25 m),
    the reference tracks (the autopilot's estimate) as extra rows, and an "error while denied"
    block when fixes were withheld."""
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
    for tr in tracks:
        fr = tr.report
        succ = fr.success_rate * 100 if fr is not None else None
        lines.append(f"{tr.name:<10} {f(fr.raw.rmse if fr else None, 10)} {f(fr.raw.max if fr else None, 9)} "
                     f"{f(None, 11)} {f(None, 10)} {f(succ, 6, 1)}% {f(None, 6)} {len(tr.traj):>6} {f(None, 6)} "
                     f"{f(None, 6)}  reference track: {tr.source}")
    lines.append("RMSE = SatLoc's MLE [m]; success = share of path length with error < 25 m and NEES = mean "
                 "position NEES (3 dof, ideal 3), both of the online estimate where a mode has one; "
                 "health = worst flag of that estimate without ground truth (INCONSISTENT > fault > dr = dead "
                 "reckoning > init) and its share of states")
    if reference == "gnss_track":
        lines.append("reference: the flight's GNSS fixes (no ground truth): position only, and not independent "
                     "of the modes that used them")
    denied = denied_table(outcomes, tracks, denial)
    if denied:
        lines += ["", denied]
    return "\n".join(lines)


def denial_summary(opts: RunOptions, flight: Flight) -> dict | None:
    """metrics.json's ``denial``: the windows and how many fixes each withheld (None: no denial)."""
    s = opts.stream
    if not s.deny and s.fix_until is None:
        return None
    ref = withheld_fixes(flight, s.deny, s.fix_until)
    return {"windows_s": [list(w) for w in ref.windows], "fix_until_s": s.fix_until, "withheld_fixes": len(ref),
            "clock": "seconds since the first IMU sample (capture times)",
            "reference": "the withheld fixes (positions at their capture times)"}


def denied_table(outcomes: dict, tracks: tuple[TrackOutcome, ...] = (), denial: dict | None = None) -> str:
    """The "error while denied" block: per mode (final, online) and per track the RMSE / max
    position error at the withheld fixes [m] (3-D; horizontal in brackets). Empty without any."""
    rows = [(m.value, oc.denied_final, oc.denied_online) for m, oc in outcomes.items()]
    rows += [(tr.name, tr.denied, None) for tr in tracks]
    if not any(d is not None for _, a, b in rows for d in (a, b)):
        return ""

    def cell(d: dict | None, key: str) -> str:
        a = (d or {}).get("all") or {}
        if key not in a:
            return f"{'-':>15}"
        return f"{a[key]:>7.2f} ({a[key + '_horizontal']:>5.2f})"

    windows = ", ".join(f"[{a:g}, {b:g})" for a, b in (denial or {}).get("windows_s", []))
    if (denial or {}).get("fix_until_s") is not None:
        windows += (", " if windows else "") + f"[{denial['fix_until_s']:g}, end)"
    n = (denial or {}).get("withheld_fixes")
    head = (f"error while denied{' in ' + windows if windows else ''} s{f' ({n} withheld fixes)' if n else ''}, "
            "against the withheld fixes [m], 3-D (horizontal)")
    sub = f"{'mode':<10} {'final RMSE':>15} {'final max':>15} {'online RMSE':>15} {'online max':>15}"
    lines = [head, sub, "-" * len(sub)]
    for name, fin, onl in rows:
        lines.append(f"{name:<10} {cell(fin, 'rmse')} {cell(fin, 'max')} {cell(onl, 'rmse')} {cell(onl, 'max')}")
    if tracks:
        lines.append("the autopilot's own estimate was NOT denied: it fused these fixes (a reference, not a "
                     "competitor in the gap)")
    return "\n".join(lines)


def write_autopilot(flight: Flight, source, out_dir: str | Path, opts: RunOptions) -> tuple[TrackOutcome | None, Path | None]:
    """Write ``DIR/autopilot.tum`` and score it like the modes.

    Args:
        source: the autopilot's estimate as a Trajectory (absolute seconds since boot, the
            flight's clock / 1e9, world ENU, body FLU), or the path of a TUM file holding it
            (a converted flight's ``autopilot.tum``: copied byte for byte), or None.

    Returns:
        (its outcome, the written file), both None without a source. The track is scored as
        read back from the written file, so a log and its conversion give identical numbers.
    """
    if source is None:
        return None, None
    import shutil

    from vgnav.io.tum import read_tum

    path = Path(out_dir) / f"{AUTOPILOT}.tum"
    if isinstance(source, (str, Path)):
        with atomic_path(path) as tmp:
            shutil.copyfile(source, tmp)
    else:
        write_tum(path, source)
    tr = read_tum(path)
    tr = replace(tr, t=tr.t - flight.t0_ns / NS_PER_S)  # the estimator clock
    gt, _ = reference_of(flight)
    ref = withheld_fixes(flight, opts.stream.deny, opts.stream.fix_until)
    src = str((flight.extra.get("log") or {}).get("autopilot_track", "the autopilot's own estimate"))
    return TrackOutcome(AUTOPILOT, src, tr, _evaluate(tr, gt), denied_errors(tr, ref)), path


__all__ = ["RunOptions", "ModeOutcome", "TrackOutcome", "run_flight", "write_autopilot", "reference_of",
           "denied_table", "denial_summary", "imu_rate_fault", "write_outputs", "comparison_table", "metrics_dict",
           "estimator_config", "DelayPolicy", "with_health", "inconsistent_outputs", "health_summary"]
