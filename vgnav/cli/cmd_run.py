"""``vgnav run FLIGHT --mode ... --out DIR``: run estimators over a flight directory.

Parsing imports nothing heavy; the estimators, the front-ends and Rerun are imported
when the command runs. Order of work: options checked (argparse), flight read,
results folder prepared (stale results removed), estimators run, files written,
``complete.json`` written last (docs/cli.md).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from vgnav.cli import defaults as D
from vgnav.cli.options import (RATE_HZ, TIME_S, Range, check_number, command_of, number, output_dir, output_file,
                               time_window)

MODE_CHOICES = list(D.ESTIMATOR_MODES) + list(D.BASELINES) + ["all"]

LAG_S = Range(0.0, 86400.0, lo_open=True, unit="s")
FILTER_LAG_S = Range(0.0, 3600.0, unit="s")


def add_estimator_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``run`` and ``demo``."""
    p.add_argument("--delay-policy", choices=D.DELAY_POLICIES, default=D.DELAY_POLICY,
                   help="delayed fixes: 'capture' applies each at its capture time (inserting a state), "
                        "'shift-forward' shifts it by the IMU displacement over the delay and applies it on "
                        "arrival (SatLoc's suggestion), 'at-arrival' applies it on arrival as if current "
                        f"(default: {D.DELAY_POLICY})")
    p.add_argument("--keyframe-rate", type=number(RATE_HZ.lo, RATE_HZ.hi, lo_open=True, unit="Hz"),
                   default=D.KEYFRAME_RATE_HZ, metavar="HZ",
                   help=f"rate of the keyframe state schedule, in {RATE_HZ} (default: {D.KEYFRAME_RATE_HZ:g})")
    p.add_argument("--lag", type=number(LAG_S.lo, LAG_S.hi, lo_open=True, unit="s"), default=D.FIXED_LAG_S,
                   metavar="S", help=f"window of the fixed-lag smoother in seconds, in {LAG_S} "
                                     f"(default: {D.FIXED_LAG_S:g})")
    p.add_argument("--filter-lag", type=number(FILTER_LAG_S.lo, FILTER_LAG_S.hi, unit="s"), default=D.FILTER_LAG_S,
                   metavar="S",
                   help=f"window of the EKF-compatible filter in seconds, in {FILTER_LAG_S}; must exceed the "
                        f"largest fix delay for --delay-policy capture (default: {D.FILTER_LAG_S:g})")
    p.add_argument("--imu-noise", choices=D.IMU_NOISE_MODES, default=D.IMU_NOISE,
                   help="IMU white-noise densities: 'auto' scales those of imu0/sensor.yaml by the noise measured "
                        "in the flight's own IMU samples (batch: over the whole flight; online modes: from the "
                        "samples up to each moment; never below the file's values), 'fixed' keeps the file's "
                        f"values (default: {D.IMU_NOISE}; the scale goes into metrics.json as imu_noise)")
    p.add_argument("--vision", choices=D.VISION_MODES, default="auto",
                   help="camera front-end: 'landmarks' (known landmarks -> COPOSIT poses, VAL), 'satloc' "
                        "(satellite map fixes + homography VO + flow velocity), 'none', or 'auto' (landmarks "
                        "when the flight has landmarks.csv, satloc when flight.yaml names a map; default)")
    p.add_argument("--fix-until", type=number(TIME_S.lo, TIME_S.hi, unit="s"), default=None, metavar="S",
                   help=f"use absolute fixes only before S seconds from the first IMU sample, S in {TIME_S} "
                        "(GNSS denial after that; default: all fixes)")
    p.add_argument("--deny", type=time_window(TIME_S), action="append", default=None, metavar="A:B",
                   help="withhold the absolute fixes captured in [A, B), seconds from the first IMU sample (the "
                        "clock of --fix-until); repeatable, and adds up with --fix-until. The withheld fixes are "
                        "the reference of the 'error while denied' table and metrics.json entry")


def options_from_args(args: argparse.Namespace, modes: tuple):
    """RunOptions from parsed arguments (validates the numbers again, for hand-made namespaces)."""
    from vgnav.estimation.config import DelayPolicy, EstimatorConfig
    from vgnav.estimation.imu_noise import ImuNoiseConfig, ImuNoiseMode
    from vgnav.estimation.stream import StreamOptions
    from vgnav.estimation.timeline import TimelineConfig
    from vgnav.pipelines.flight_vision import VisionMode, VisionOptions
    from vgnav.runner import RunOptions
    from vgnav.sensors.baro import BaroOptions

    check_number("--keyframe-rate", "keyframe rate", args.keyframe_rate, RATE_HZ)
    check_number("--lag", "fixed lag", args.lag, LAG_S)
    check_number("--filter-lag", "filter lag", args.filter_lag, FILTER_LAG_S)
    base = EstimatorConfig(delay_policy=DelayPolicy(args.delay_policy),
                           timeline=TimelineConfig(keyframe_rate_hz=args.keyframe_rate),
                           fixed_lag=args.lag, filter_lag=args.filter_lag,
                           imu_noise=ImuNoiseConfig(mode=ImuNoiseMode(getattr(args, "imu_noise", D.IMU_NOISE))))
    fix_until = getattr(args, "fix_until", None)
    if fix_until is not None:
        check_number("--fix-until", "fix-until time", fix_until, TIME_S)
    sensors = {"baro": BaroOptions(use=False)} if getattr(args, "no_baro", False) else {}
    deny = tuple(getattr(args, "deny", None) or ())
    for a, b in deny:
        check_number("--deny", "denial start", a, TIME_S)
        check_number("--deny", "denial end", b, TIME_S)
        if not a < b:
            from vgnav.errors import VgnavError

            raise VgnavError(f"--deny: expected A < B (B is the end), got {a:g}:{b:g}")
    stream = StreamOptions(use_fix=not getattr(args, "no_fix", False), fix_until=fix_until, sensors=sensors,
                           deny=tuple(sorted(deny)))
    out = Path(getattr(args, "out", ".") or ".")
    vision = VisionOptions(mode=VisionMode(getattr(args, "vision", "auto")), cache_dir=out / ".map-cache")
    return RunOptions(modes=modes, base=base, stream=stream, vision=vision)


def parse_modes(text: str) -> tuple:
    """``all`` (the four factor-graph modes) or one mode name (a back-end or a baseline)."""
    from vgnav.estimation.config import EstimatorMode
    from vgnav.pipelines.flight_vision import Baseline

    if text == "all":
        return tuple(EstimatorMode)
    return (Baseline(text),) if text in {b.value for b in Baseline} else (EstimatorMode(text),)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``run`` subcommand."""
    p = subparsers.add_parser(
        "run", help="run estimators over a flight directory",
        description="Run vgnav's estimators over a flight (measurements in arrival order) and write, per mode, "
                    "DIR/<mode>.tum (final estimate at every state), DIR/<mode>_online.tum (online modes: the "
                    "newest state's estimate as known at that moment), DIR/<mode>[_online]_cov.csv (position "
                    "covariances) and, with ground truth, DIR/metrics.json; prints a comparison table. Result "
                    "files of an older run in DIR are removed first; DIR/complete.json is written last.")
    p.add_argument("flight", metavar="FLIGHT", help="flight directory (docs/flight-format.md)")
    p.add_argument("--mode", choices=MODE_CHOICES, default="all",
                   help="batch (whole flight, Levenberg-Marquardt), isam2 (incremental smoother), fixed-lag "
                        "(iSAM2 with a bounded window), filter (EKF-compatible), all (those four; default), or a "
                        "paper baseline: val-ekf (the VAL paper's 9-state COPOSIT EKF; needs cam0 + landmarks) or "
                        "satloc-kf (the SatLoc-Fusion Kalman filter; needs cam0 + a satellite map)")
    p.add_argument("--out", required=True, type=output_dir, metavar="DIR",
                   help="output directory: an existing writable directory or one that can be created")
    p.add_argument("--rerun", type=output_file, metavar="FILE.rrd", default=None,
                   help="also write a Rerun recording comparing the modes with ground truth (a file path whose "
                        "folder is writable)")
    p.add_argument("--no-baro", action="store_true", help="ignore the barometer")
    p.add_argument("--no-fix", action="store_true", help="ignore the absolute fixes")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 3 when any output is flagged 'inconsistent' (its errors exceed its own "
                        "covariance, or a covariance is not positive definite); the files are written either way. "
                        "Dead reckoning alone is not a failure")
    add_estimator_options(p)
    p.set_defaults(func=run)


def digest_config(opts, **extra) -> dict:
    """What ``complete.json``'s ``config_digest`` covers: the run options (without the output
    folder's map-cache path) and ``extra`` (e.g. the flight's path)."""
    vision = replace(opts.vision, cache_dir=None) if getattr(opts.vision, "cache_dir", None) is not None \
        else opts.vision
    return {"run_options": replace(opts, vision=vision), **extra}


def run_and_report(flight, opts, out: Path, rerun_path: str | None, *, command: list[str] | None = None,
                   config=None, strict: bool = False, autopilot=None) -> int:
    """Prepare ``out``, run, write outputs and ``complete.json``, print the table (shared with ``demo``).

    Args:
        command: argv recorded in complete.json (default: ``sys.argv``).
        config: what the config digest covers (default: :func:`digest_config` of ``opts``).
        strict: return 3 when an output is flagged inconsistent.
        autopilot: the autopilot's own estimate (a Trajectory on absolute seconds, or a TUM
            file's path): written as DIR/autopilot.tum and shown beside the modes.

    Returns:
        0, or 3 under ``strict`` with an inconsistent output (a warning line names them either way).
    """
    from vgnav.estimation.stream import groundtruth_trajectory
    from vgnav.io.results_dir import prepare_results_dir, write_complete
    from vgnav.progress import Progress
    from vgnav.runner import (comparison_table, denial_summary, inconsistent_outputs, reference_of, run_flight,
                              write_autopilot, write_outputs)

    out = prepare_results_dir(out)
    with Progress(len(opts.modes), "estimating") as bar:
        outcomes = run_flight(flight, opts, progress=lambda _m: bar.update(1))
    track, ap_file = write_autopilot(flight, autopilot, out, opts)
    tracks = (track,) if track is not None else ()
    denial = denial_summary(opts, flight)
    written = write_outputs(flight, outcomes, out, tracks, denial) + ([ap_file] if ap_file is not None else [])
    if rerun_path is not None:
        from vgnav.viz.rerun_log import log_comparison

        gt = groundtruth_trajectory(flight)
        results = {m.value: (o.result.final, o.result.online) for m, o in outcomes.items()}
        results.update({tr.name: (tr.traj, None) for tr in tracks})
        log_comparison(rerun_path, gt, results)
        written.append(Path(rerun_path))
    write_complete(out, command=command if command is not None else list(sys.argv),
                   config=config if config is not None else digest_config(opts), files=written)
    print(comparison_table(outcomes, tracks, reference=reference_of(flight)[1], denial=denial))
    print(f"wrote {len(written)} files to {out}" + (f" and {rerun_path}" if rerun_path else "")
          + f"; {out / 'complete.json'} marks them complete", file=sys.stderr)
    bad = inconsistent_outputs(outcomes)
    if bad:
        print(f"warning: inconsistent estimate (errors larger than its covariance says, or a covariance not "
              f"positive definite) in {', '.join(bad)}: see DIR/<name>_health.csv", file=sys.stderr)
        if strict:
            return 3
    return 0


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav run``."""
    from vgnav.loaders import digest_extra, load_log
    from vgnav.loaders import options_from_args as load_options
    from vgnav.loaders.convert import AUTOPILOT_TUM

    opts = options_from_args(args, parse_modes(args.mode))
    loaded = load_log(args.flight, load_options(args))  # a flight directory, a PX4 .ulg or an ArduPilot .bin
    autopilot = loaded.autopilot
    if autopilot is None and (Path(args.flight) / AUTOPILOT_TUM).is_file():  # a converted log
        autopilot = Path(args.flight) / AUTOPILOT_TUM
    config = digest_config(opts, flight=str(Path(args.flight).resolve()), **digest_extra(args.flight, load_options(args)))
    return run_and_report(loaded.flight, opts, Path(args.out), args.rerun, command=command_of(args), config=config,
                          strict=bool(getattr(args, "strict", False)), autopilot=autopilot)
