"""``vgnav afrc-landing --out DIR``: the VAL paper's AFRC landing experiment on a simulated flight."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vgnav.cli import defaults as D
from vgnav.cli.options import (CAMERA_RATE_HZ, SEED_MAX, TIME_S, check_number, command_of, integer, number,
                               output_dir)

# What the experiment writes into DIR (removed there before a new run; docs/vision-landing.md).
AFRC_FILES = ("tables.txt", "afrc_landing.rrd", "detections.png", "position_magnitude.png", "errors_*.png",
              "trajectories.png")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``afrc-landing`` subcommand."""
    p = subparsers.add_parser(
        "afrc-landing", help="reproduce the VAL paper's AFRC landing experiment on a simulated flight",
        description="Simulate the AFRC approach with the forward camera, run the paper's VAL EKF and vgnav's "
                    "estimators with the landmark front-end in their loops, print tables shaped like the paper's "
                    "(runtime per stage, errors with and without landmark poses, final 10 s) and write "
                    "DIR/tables.txt, DIR/metrics.json, PNG plots and DIR/afrc_landing.rrd; result files of an "
                    "older run in DIR are removed first, DIR/complete.json is written last.")
    p.add_argument("--out", required=True, type=output_dir, metavar="DIR",
                   help="output directory (created if needed)")
    p.add_argument("--seed", type=integer(0, SEED_MAX), default=D.AFRC_SEED, metavar="N",
                   help=f"simulation seed in [0, {SEED_MAX}] (default: {D.AFRC_SEED})")
    p.add_argument("--night", action="store_true", help="night flight: the landmarks are lights")
    p.add_argument("--camera-rate", type=number(CAMERA_RATE_HZ.lo, CAMERA_RATE_HZ.hi, lo_open=True, unit="Hz"),
                   default=D.AFRC_CAMERA_RATE_HZ, metavar="HZ",
                   help=f"camera frame rate, in {CAMERA_RATE_HZ} (default: {D.AFRC_CAMERA_RATE_HZ:g})")
    w, h = D.AFRC_RESOLUTION
    p.add_argument("--resolution", default=f"{w}x{h}", metavar="WxH",
                   help="camera resolution at the paper's 84 x 44.3 deg field of view, each side in [2, 16384] px "
                        f"(default: {w}x{h}, the paper's camera; at 1024x540 the cones are resolved only within "
                        "~110 m of the pad)")
    p.add_argument("--gnss-until", type=number(TIME_S.lo, TIME_S.hi, unit="s"), default=D.AFRC_GNSS_UNTIL_S,
                   metavar="S", help=f"GNSS fixes (initialisation) before S seconds only, S in {TIME_S} "
                                     f"(default: {D.AFRC_GNSS_UNTIL_S:g})")
    p.add_argument("--modes", nargs="+", default=list(D.AFRC_MODES),
                   choices=D.ESTIMATOR_MODES, help="vgnav estimators to run (default: isam2 filter)")
    p.add_argument("--no-val-ekf", action="store_true", help="skip the paper's VAL EKF")
    p.add_argument("--no-rerun", action="store_true", help="do not write the .rrd file")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav afrc-landing``."""
    from vgnav.estimation.config import EstimatorMode
    from vgnav.experiments.afrc import AfrcConfig, run_afrc_landing
    from vgnav.io.results_dir import prepare_results_dir, write_complete
    from vgnav.sim.camera_sim import parse_resolution

    check_number("--camera-rate", "camera rate", args.camera_rate, CAMERA_RATE_HZ)
    cfg = AfrcConfig(seed=args.seed, night=args.night, camera_rate=args.camera_rate,
                     resolution=parse_resolution(args.resolution), gnss_until=args.gnss_until,
                     modes=tuple(EstimatorMode(m) for m in args.modes), val_ekf=not args.no_val_ekf,
                     rerun=not args.no_rerun, plots=not args.no_plots)
    out = prepare_results_dir(Path(args.out), extra_patterns=AFRC_FILES)
    report = run_afrc_landing(cfg, out, progress=lambda s: print(f"[afrc-landing] {s}", file=sys.stderr))
    write_complete(out, command=command_of(args), config=cfg, files=report.files)
    print(report.tables)
    print(f"wrote {len(report.files)} files to {args.out}", file=sys.stderr)
    return 0
