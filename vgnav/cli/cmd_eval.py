"""``vgnav eval EST GT``: evaluate an estimated trajectory against ground truth."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from vgnav.cli import defaults as D
from vgnav.cli.options import number

TIME_MAX_S = 1e7      # --rpe-delta
THRESHOLD_MAX_M = 1e7  # --threshold


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``eval`` subcommand."""
    p = subparsers.add_parser(
        "eval", help="evaluate an estimated trajectory against ground truth",
        description="Associate EST with GT in time (GT interpolated at EST times) and "
                    "report position RMSE (MLE), mean/median/max, per-axis errors, success "
                    "rate, ATE after alignment, RPE, integrated squared error and NEES. "
                    "A file from a vgnav results folder is read only when the folder's "
                    "complete.json says its run finished. See docs/evaluation.md.")
    p.add_argument("est", type=Path, metavar="EST",
                   help="estimated trajectory: TUM file (t x y z qx qy qz qw, quaternion "
                        "xyzw), EuRoC ground-truth CSV or flight directory")
    p.add_argument("gt", type=Path, metavar="GT",
                   help="ground truth: flight directory "
                        "(mav0/state_groundtruth_estimate0/data.csv), that CSV, or a TUM file")
    p.add_argument("--align", choices=D.ALIGNMENTS, default=D.ALIGNMENT,
                   help="alignment before ATE/RPE: none, se3 / sim3 (Umeyama), affine "
                        "(general 3x3 A + b least squares, for unscaled monocular SLAM) or "
                        "affine-axis (per-axis scale + offset) (default: %(default)s)")
    p.add_argument("--cov", type=Path, metavar="FILE",
                   help="position-covariance CSV of EST (#t [s],c_xx,c_xy,c_xz,c_yy,c_yz,c_zz, "
                        "m^2, world ENU) to compute NEES")
    p.add_argument("--max-gap", type=number(0.0, math.inf, lo_open=True, unit="s", what="a number of seconds"),
                   default=1.0, metavar="S",
                   help="drop EST times inside GT gaps longer than S seconds, S in (0, inf]; 'inf' "
                        "disables (default: %(default)s)")
    p.add_argument("--rpe-delta", type=number(0.0, TIME_MAX_S, lo_open=True, unit="s", what="a number of seconds"),
                   default=1.0, metavar="S",
                   help="time delta of the relative pose error [s], in (0, 1e7] (default: %(default)s)")
    p.add_argument("--threshold", type=number(0.0, THRESHOLD_MAX_M, lo_open=True, unit="m"),
                   default=D.SUCCESS_THRESHOLD_M, metavar="M",
                   help="success-rate error threshold [m], in (0, 1e7] (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``vgnav eval``; returns the exit status."""
    from vgnav.io.results_dir import check_result_file
    from vgnav.io.tum import read_cov_csv
    from vgnav.loaders import load_trajectory_any  # also a log: its autopilot track (EST), GNSS track (GT)
    from vgnav.metrics import Alignment, evaluate, format_report, load_trajectory

    for path in (args.est, args.gt, args.cov):
        if path is not None:
            check_result_file(path)  # a results folder whose run did not finish is refused
    est = load_trajectory_any(args.est, "est")
    gt = load_trajectory_any(args.gt, "gt")
    cov = read_cov_csv(args.cov) if args.cov is not None else None
    report = evaluate(est, gt, Alignment(args.align), max_gap=args.max_gap,
                      rpe_delta=args.rpe_delta, success_threshold=args.threshold, cov=cov)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(format_report(report))
    return 0
