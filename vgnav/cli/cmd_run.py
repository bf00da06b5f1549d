"""``vgnav run FLIGHT --mode ... --out DIR``: run estimators over a flight directory."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vgnav.errors import VgnavError
from vgnav.estimation.config import DelayPolicy, EstimatorConfig, EstimatorMode
from vgnav.estimation.stream import StreamOptions, groundtruth_trajectory
from vgnav.sensors.baro import BaroOptions
from vgnav.estimation.timeline import TimelineConfig
from vgnav.io.flight_reader import read_flight
from vgnav.pipelines.flight_vision import Baseline, VisionMode, VisionOptions
from vgnav.progress import Progress
from vgnav.runner import RunOptions, comparison_table, run_flight, write_outputs

MODE_CHOICES = [m.value for m in EstimatorMode] + [b.value for b in Baseline] + ["all"]


def add_estimator_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``run`` and ``demo``."""
    d = EstimatorConfig()
    p.add_argument("--delay-policy", choices=[x.value for x in DelayPolicy], default=d.delay_policy.value,
                   help="delayed fixes: 'capture' applies each at its capture time (inserting a state), "
                        "'shift-forward' shifts it by the IMU displacement over the delay and applies it on "
                        "arrival (SatLoc's suggestion), 'at-arrival' applies it on arrival as if current "
                        f"(default: {d.delay_policy.value})")
    p.add_argument("--keyframe-rate", type=float, default=d.timeline.keyframe_rate_hz, metavar="HZ",
                   help=f"rate of the keyframe state schedule (default: {d.timeline.keyframe_rate_hz:g})")
    p.add_argument("--lag", type=float, default=d.fixed_lag, metavar="S",
                   help=f"window of the fixed-lag smoother in seconds (default: {d.fixed_lag:g})")
    p.add_argument("--filter-lag", type=float, default=d.filter_lag, metavar="S",
                   help="window of the EKF-compatible filter in seconds; must exceed the largest fix "
                        f"delay for --delay-policy capture (default: {d.filter_lag:g})")
    p.add_argument("--vision", choices=[v.value for v in VisionMode], default=VisionMode.AUTO.value,
                   help="camera front-end: 'landmarks' (known landmarks -> COPOSIT poses, VAL), 'satloc' "
                        "(satellite map fixes + homography VO + flow velocity), 'none', or 'auto' (landmarks "
                        "when the flight has landmarks.csv, satloc when flight.yaml names a map; default)")
    p.add_argument("--fix-until", type=float, default=None, metavar="S",
                   help="use absolute fixes only before S seconds from the first IMU sample (GNSS denial "
                        "after that; default: all fixes)")


def options_from_args(args: argparse.Namespace, modes: tuple[EstimatorMode, ...]) -> RunOptions:
    """RunOptions from parsed arguments (validates the numbers)."""
    for name in ("keyframe_rate", "lag"):
        if not getattr(args, name) > 0:
            raise VgnavError(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if not args.filter_lag >= 0:
        raise VgnavError(f"--filter-lag must be >= 0, got {args.filter_lag}")
    base = EstimatorConfig(delay_policy=DelayPolicy(args.delay_policy),
                           timeline=TimelineConfig(keyframe_rate_hz=args.keyframe_rate),
                           fixed_lag=args.lag, filter_lag=args.filter_lag)
    fix_until = getattr(args, "fix_until", None)
    if fix_until is not None and not fix_until >= 0:
        raise VgnavError(f"--fix-until must be >= 0 seconds, got {fix_until}")
    sensors = {"baro": BaroOptions(use=False)} if getattr(args, "no_baro", False) else {}
    stream = StreamOptions(use_fix=not getattr(args, "no_fix", False), fix_until=fix_until, sensors=sensors)
    out = Path(getattr(args, "out", ".") or ".")
    vision = VisionOptions(mode=VisionMode(getattr(args, "vision", "auto")), cache_dir=out / ".map-cache")
    return RunOptions(modes=modes, base=base, stream=stream, vision=vision)


def parse_modes(text: str) -> tuple:
    """``all`` (the four factor-graph modes) or one mode name (a back-end or a baseline)."""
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
                    "covariances) and, with ground truth, DIR/metrics.json; prints a comparison table.")
    p.add_argument("flight", metavar="FLIGHT", help="flight directory (docs/flight-format.md)")
    p.add_argument("--mode", choices=MODE_CHOICES, default="all",
                   help="batch (whole flight, Levenberg-Marquardt), isam2 (incremental smoother), fixed-lag "
                        "(iSAM2 with a bounded window), filter (EKF-compatible), all (those four; default), or a "
                        "paper baseline: val-ekf (the VAL paper's 9-state COPOSIT EKF; needs cam0 + landmarks) or "
                        "satloc-kf (the SatLoc-Fusion Kalman filter; needs cam0 + a satellite map)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if needed)")
    p.add_argument("--rerun", metavar="FILE.rrd", default=None,
                   help="also write a Rerun recording comparing the modes with ground truth")
    p.add_argument("--no-baro", action="store_true", help="ignore the barometer")
    p.add_argument("--no-fix", action="store_true", help="ignore the absolute fixes")
    add_estimator_options(p)
    p.set_defaults(func=run)


def run_and_report(flight, opts: RunOptions, out: Path, rerun_path: str | None) -> int:
    """Run, write outputs, print the table (shared with ``demo``)."""
    with Progress(len(opts.modes), "estimating") as bar:
        outcomes = run_flight(flight, opts, progress=lambda _m: bar.update(1))
    written = write_outputs(flight, outcomes, out)
    gt = groundtruth_trajectory(flight)
    print(comparison_table(outcomes))
    if rerun_path is not None:
        from vgnav.viz.rerun_log import log_comparison

        log_comparison(rerun_path, gt, {m.value: (o.result.final, o.result.online) for m, o in outcomes.items()})
        written.append(Path(rerun_path))
    print(f"wrote {len(written)} files to {out}" + (f" and {rerun_path}" if rerun_path else ""), file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav run``."""
    opts = options_from_args(args, parse_modes(args.mode))
    flight = read_flight(args.flight)
    return run_and_report(flight, opts, Path(args.out), args.rerun)
