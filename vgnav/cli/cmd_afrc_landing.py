"""``vgnav afrc-landing --out DIR``: the VAL paper's AFRC landing experiment on a simulated flight."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vgnav.errors import VgnavError
from vgnav.estimation.config import EstimatorMode
from vgnav.experiments.afrc import AfrcConfig, run_afrc_landing


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``afrc-landing`` subcommand."""
    d = AfrcConfig()
    p = subparsers.add_parser(
        "afrc-landing", help="reproduce the VAL paper's AFRC landing experiment on a simulated flight",
        description="Simulate the AFRC approach with the forward camera, run the paper's VAL EKF and vgnav's "
                    "estimators with the landmark front-end in their loops, print tables shaped like the paper's "
                    "(runtime per stage, errors with and without landmark poses, final 10 s) and write "
                    "DIR/tables.txt, DIR/metrics.json, PNG plots and DIR/afrc_landing.rrd.")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if needed)")
    p.add_argument("--seed", type=int, default=d.seed, metavar="N", help=f"simulation seed (default: {d.seed})")
    p.add_argument("--night", action="store_true", help="night flight: the landmarks are lights")
    p.add_argument("--camera-rate", type=float, default=d.camera_rate, metavar="HZ",
                   help=f"camera frame rate (default: {d.camera_rate:g})")
    p.add_argument("--resolution", default=f"{d.resolution[0]}x{d.resolution[1]}", metavar="WxH",
                   help="camera resolution at the paper's 84 x 44.3 deg field of view (default: "
                        f"{d.resolution[0]}x{d.resolution[1]}, the paper's camera; at 1024x540 the cones "
                        "are resolved only within ~110 m of the pad)")
    p.add_argument("--gnss-until", type=float, default=d.gnss_until, metavar="S",
                   help=f"GNSS fixes (initialisation) before S seconds only (default: {d.gnss_until:g})")
    p.add_argument("--modes", nargs="+", default=[m.value for m in d.modes],
                   choices=[m.value for m in EstimatorMode], help="vgnav estimators to run (default: isam2 filter)")
    p.add_argument("--no-val-ekf", action="store_true", help="skip the paper's VAL EKF")
    p.add_argument("--no-rerun", action="store_true", help="do not write the .rrd file")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav afrc-landing``."""
    from vgnav.sim.camera_sim import parse_resolution

    if not args.camera_rate > 0:
        raise VgnavError(f"--camera-rate must be > 0, got {args.camera_rate}")
    cfg = AfrcConfig(seed=args.seed, night=args.night, camera_rate=args.camera_rate,
                     resolution=parse_resolution(args.resolution), gnss_until=args.gnss_until,
                     modes=tuple(EstimatorMode(m) for m in args.modes), val_ekf=not args.no_val_ekf,
                     rerun=not args.no_rerun, plots=not args.no_plots)
    report = run_afrc_landing(cfg, Path(args.out), progress=lambda s: print(f"[afrc-landing] {s}", file=sys.stderr))
    print(report.tables)
    print(f"wrote {len(report.files)} files to {args.out}", file=sys.stderr)
    return 0
