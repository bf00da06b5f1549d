"""``vgnav demo``: simulate a survey with delayed fixes and an outage, run every mode, compare."""

from __future__ import annotations

import argparse
from pathlib import Path

from vgnav.cli.cmd_run import add_estimator_options, options_from_args, run_and_report
from vgnav.demo import DemoConfig, demo_flight
from vgnav.estimation.config import EstimatorMode
from vgnav.io.flight_writer import write_flight


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    d = DemoConfig()
    p = subparsers.add_parser(
        "demo", help="simulate a survey flight and compare every estimator (no data needed)",
        description="Simulate a survey flight (2 Hz absolute fixes, sigma 3 m, 0.485 s delay, one fix outage), "
                    "write it to DIR/flight, run batch, isam2, fixed-lag and filter, write their outputs to "
                    "DIR/results, print the comparison table and write DIR/demo.rrd for Rerun.")
    p.add_argument("--out", default="vgnav-demo", metavar="DIR", help="output directory (default: ./vgnav-demo)")
    p.add_argument("--seed", type=int, default=d.seed, metavar="N", help=f"simulation seed (default: {d.seed})")
    p.add_argument("--duration", type=float, default=d.duration, metavar="S",
                   help=f"flight length in seconds (default: {d.duration:g})")
    p.add_argument("--outage", type=float, nargs=2, default=list(d.outage), metavar=("START", "DURATION"),
                   help=f"fix outage in seconds from the start (default: {d.outage[0]:g} {d.outage[1]:g})")
    p.add_argument("--no-rerun", action="store_true", help="do not write the .rrd file")
    add_estimator_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav demo``."""
    cfg = DemoConfig(seed=args.seed, duration=args.duration, outage=tuple(args.outage))
    out = Path(args.out)
    flight = demo_flight(cfg)
    flight_dir = out / "flight"
    write_flight(flight, flight_dir, overwrite=True)
    print(f"simulated {cfg.duration:g} s survey flight -> {flight_dir}")
    opts = options_from_args(args, tuple(EstimatorMode))
    return run_and_report(flight, opts, out / "results", None if args.no_rerun else str(out / "demo.rrd"))
