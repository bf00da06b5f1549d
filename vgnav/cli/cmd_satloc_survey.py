"""``vgnav satloc-survey --out DIR``: the SatLoc-Fusion survey experiment and its ablation (Table 5)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vgnav.cli import defaults as D
from vgnav.cli.options import (CAMERA_RATE_HZ, SEED_MAX, SIM_DURATION_S, TIME_S, Range, check_number, command_of,
                               integer, number, output_dir)
from vgnav.errors import VgnavError

WORKERS = Range(1, 64)
# What the experiment writes into DIR (removed there before a new run; docs/satloc.md).
SATLOC_FILES = ("tables.txt", "satloc_survey.rrd", "satloc_survey_seed*.rrd", "trajectories_seed*.png",
                "layer_confidence_seed*.png", "horizontal_error_seed*.png", "ablation_error_seed*.png")


def add_options(p: argparse.ArgumentParser) -> None:
    """The experiment's options (shared with examples/satloc_survey.py)."""
    p.add_argument("--out", required=True, type=output_dir, metavar="DIR", help="output directory (created if needed)")
    p.add_argument("--seeds", type=integer(0, SEED_MAX), nargs="+", default=list(D.SATLOC_SEEDS), metavar="N",
                   help=f"simulation seeds in [0, {SEED_MAX}], one survey flight each "
                        f"(default: {' '.join(map(str, D.SATLOC_SEEDS))})")
    p.add_argument("--duration", type=number(SIM_DURATION_S.lo, SIM_DURATION_S.hi, lo_open=True, unit="s"),
                   default=D.SATLOC_DURATION_S, metavar="S",
                   help=f"flight length in seconds, in {SIM_DURATION_S} (default: {D.SATLOC_DURATION_S:g})")
    p.add_argument("--gnss-until", type=number(TIME_S.lo, TIME_S.hi, unit="s"), default=D.SATLOC_GNSS_UNTIL_S,
                   metavar="S",
                   help=f"GNSS fixes (initialisation) before S seconds only, S in {TIME_S}; metrics are computed "
                        f"after S (default: {D.SATLOC_GNSS_UNTIL_S:g})")
    p.add_argument("--camera-rate", type=number(CAMERA_RATE_HZ.lo, CAMERA_RATE_HZ.hi, lo_open=True, unit="Hz"),
                   default=D.SATLOC_CAMERA_RATE_HZ, metavar="HZ",
                   help=f"nadir camera frame rate, in {CAMERA_RATE_HZ} (default: {D.SATLOC_CAMERA_RATE_HZ:g})")
    w, h = D.SATLOC_RESOLUTION
    p.add_argument("--resolution", default=f"{w}x{h}", metavar="WxH",
                   help=f"nadir camera resolution at 70 deg horizontal FOV, each side in [2, 16384] px "
                        f"(default: {w}x{h})")
    p.add_argument("--mode", choices=D.ESTIMATOR_MODES, default=D.SATLOC_MODE,
                   help=f"vgnav back-end fed with the SatLoc layers (default: {D.SATLOC_MODE})")
    p.add_argument("--no-ablation", action="store_true",
                   help="run the full pipeline only (not the rows without Layer 1, 2, 3 and with static fusion)")
    p.add_argument("--no-baseline", action="store_true", help="skip the paper's SatLoc KF")
    p.add_argument("--kf-no-compass", action="store_true",
                   help="give the SatLoc KF's INS no simulated compass (its heading then drifts with the gyro "
                        "bias; default: a 1 Hz compass, 1 deg noise, 2 deg per-flight bias)")
    p.add_argument("--workers", type=integer(WORKERS.lo, WORKERS.hi), default=D.SATLOC_WORKERS, metavar="N",
                   help=f"processes for the runs of a flight, in {WORKERS} (default: {D.SATLOC_WORKERS})")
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
                    "DIR/metrics.json, PNG plots and DIR/satloc_survey.rrd; result files of an older run in DIR "
                    "are removed first, DIR/complete.json is written last.")
    add_options(p)
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace):
    """The experiment configuration (a SatlocSurveyConfig) of parsed arguments (VgnavError on bad values)."""
    from vgnav.estimation.config import EstimatorMode
    from vgnav.experiments.heading_aid import CompassConfig
    from vgnav.experiments.satloc_survey import SatlocSurveyConfig
    from vgnav.sim.camera_sim import parse_resolution

    check_number("--camera-rate", "camera rate", args.camera_rate, CAMERA_RATE_HZ)
    check_number("--duration", "duration", args.duration, SIM_DURATION_S)
    if not WORKERS.lo <= args.workers <= WORKERS.hi:
        raise VgnavError(f"--workers must be in {WORKERS}, got {args.workers}")
    # The experiment's own checks, here so that they fail before the results folder is touched.
    if not args.gnss_until > 3.0:
        raise VgnavError(f"--gnss-until {args.gnss_until:g} s leaves no time to initialise (needs > 3 s)")
    if not args.duration > args.gnss_until + 5.0:
        raise VgnavError(f"--duration {args.duration:g} s must exceed --gnss-until {args.gnss_until:g} s "
                         "by more than 5 s")
    return SatlocSurveyConfig(seeds=tuple(args.seeds), duration=args.duration, gnss_until=args.gnss_until,
                              camera_rate=args.camera_rate, resolution=parse_resolution(args.resolution),
                              mode=EstimatorMode(args.mode), ablation=not args.no_ablation,
                              baseline=not args.no_baseline,
                              kf_compass=None if args.kf_no_compass else CompassConfig(),
                              workers=args.workers, rerun=not args.no_rerun, plots=not args.no_plots)


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav satloc-survey``."""
    from vgnav.experiments.satloc_survey import run_satloc_survey
    from vgnav.io.results_dir import prepare_results_dir, write_complete

    cfg = config_from_args(args)
    out = prepare_results_dir(Path(args.out), extra_patterns=SATLOC_FILES)
    report = run_satloc_survey(cfg, out, progress=lambda s: print(f"[satloc-survey] {s}", file=sys.stderr))
    write_complete(out, command=command_of(args), config=cfg, files=report.files)
    print(report.tables)
    print(f"wrote {len(report.files)} files to {args.out}", file=sys.stderr)
    return 0
