"""``vgnav satloc-survey --out DIR``: the SatLoc-Fusion survey experiment and its ablation (Table 5)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vgnav.errors import VgnavError
from vgnav.estimation.config import EstimatorMode
from vgnav.experiments.satloc_survey import SatlocSurveyConfig, run_satloc_survey


def add_options(p: argparse.ArgumentParser) -> None:
    """The experiment's options (shared with examples/satloc_survey.py)."""
    d = SatlocSurveyConfig()
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if needed)")
    p.add_argument("--seeds", type=int, nargs="+", default=list(d.seeds), metavar="N",
                   help=f"simulation seeds, one survey flight each (default: {' '.join(map(str, d.seeds))})")
    p.add_argument("--duration", type=float, default=d.duration, metavar="S",
                   help=f"flight length in seconds (default: {d.duration:g})")
    p.add_argument("--gnss-until", type=float, default=d.gnss_until, metavar="S",
                   help="GNSS fixes (initialisation) before S seconds only; metrics are computed after S "
                        f"(default: {d.gnss_until:g})")
    p.add_argument("--camera-rate", type=float, default=d.camera_rate, metavar="HZ",
                   help=f"nadir camera frame rate (default: {d.camera_rate:g})")
    p.add_argument("--resolution", default=f"{d.resolution[0]}x{d.resolution[1]}", metavar="WxH",
                   help="nadir camera resolution at 70 deg horizontal FOV "
                        f"(default: {d.resolution[0]}x{d.resolution[1]})")
    p.add_argument("--mode", choices=[m.value for m in EstimatorMode], default=d.mode.value,
                   help=f"vgnav back-end fed with the SatLoc layers (default: {d.mode.value})")
    p.add_argument("--no-ablation", action="store_true",
                   help="run the full pipeline only (not the rows without Layer 1, 2, 3 and with static fusion)")
    p.add_argument("--no-baseline", action="store_true", help="skip the paper's SatLoc KF")
    p.add_argument("--kf-no-compass", action="store_true",
                   help="give the SatLoc KF's INS no simulated compass (its heading then drifts with the gyro "
                        "bias; default: a 1 Hz compass, 1 deg noise, 2 deg per-flight bias)")
    p.add_argument("--workers", type=int, default=d.workers, metavar="N",
                   help=f"processes for the runs of a flight (default: {d.workers})")
    p.add_argument("--no-rerun", action="store_true", help="do not write the .rrd file")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``satloc-survey`` subcommand."""
    p = subparsers.add_parser(
        "satloc-survey", help="reproduce SatLoc-Fusion's survey experiment and ablation on simulated flights",
        description="Simulate survey flights with the nadir camera over procedural terrain (the satellite map a "
                    "different-season rendition), GNSS-denied after --gnss-until; run vgnav's estimator and the "
                    "paper's SatLoc KF with the three SatLoc layers for the full pipeline and each ablation "
                    "(without Layer 1, 2, 3; static fusion); print a table shaped like the paper's Table 5 "
                    "(MLE, success rate, output rate) with per-layer figures and write DIR/tables.txt, "
                    "DIR/metrics.json, PNG plots and DIR/satloc_survey.rrd.")
    add_options(p)
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> SatlocSurveyConfig:
    """The experiment configuration of parsed arguments (VgnavError on bad values)."""
    from vgnav.experiments.heading_aid import CompassConfig
    from vgnav.sim.camera_sim import parse_resolution

    if not args.camera_rate > 0:
        raise VgnavError(f"--camera-rate must be > 0, got {args.camera_rate}")
    if not args.duration > 0:
        raise VgnavError(f"--duration must be > 0, got {args.duration}")
    if args.workers < 1:
        raise VgnavError(f"--workers must be >= 1, got {args.workers}")
    return SatlocSurveyConfig(seeds=tuple(args.seeds), duration=args.duration, gnss_until=args.gnss_until,
                              camera_rate=args.camera_rate, resolution=parse_resolution(args.resolution),
                              mode=EstimatorMode(args.mode), ablation=not args.no_ablation,
                              baseline=not args.no_baseline,
                              kf_compass=None if args.kf_no_compass else CompassConfig(),
                              workers=args.workers, rerun=not args.no_rerun, plots=not args.no_plots)


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav satloc-survey``."""
    cfg = config_from_args(args)
    report = run_satloc_survey(cfg, Path(args.out), progress=lambda s: print(f"[satloc-survey] {s}", file=sys.stderr))
    print(report.tables)
    print(f"wrote {len(report.files)} files to {args.out}", file=sys.stderr)
    return 0
