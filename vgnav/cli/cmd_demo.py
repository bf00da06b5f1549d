"""``vgnav demo``: simulate a survey with delayed fixes and an outage, run every mode, compare."""

from __future__ import annotations

import argparse
from pathlib import Path

from vgnav.cli.cmd_run import add_estimator_options, digest_config, options_from_args, run_and_report
from vgnav.cli.options import SEED_MAX, TIME_S, Range, check_number, command_of, integer, number, output_dir
from vgnav.demo import DemoConfig
from vgnav.errors import VgnavError

DEMO_DURATION_S = Range(30.0, 7200.0, lo_open=True, unit="s")
OUTAGE_DURATION_S = Range(0.0, TIME_S.hi, lo_open=True, unit="s")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    d = DemoConfig()
    p = subparsers.add_parser(
        "demo", help="simulate a survey flight and compare every estimator (no data needed)",
        description="Simulate a survey flight (2 Hz absolute fixes, sigma 3 m, 0.485 s delay, one fix outage), "
                    "write it to DIR/flight, run batch, isam2, fixed-lag and filter, write their outputs to "
                    "DIR/results (DIR/results/complete.json last), print the comparison table and write "
                    "DIR/demo.rrd for Rerun.")
    p.add_argument("--out", default="vgnav-demo", type=output_dir, metavar="DIR",
                   help="output directory (default: ./vgnav-demo)")
    p.add_argument("--seed", type=integer(0, SEED_MAX), default=d.seed, metavar="N",
                   help=f"simulation seed in [0, {SEED_MAX}] (default: {d.seed})")
    p.add_argument("--duration", type=number(DEMO_DURATION_S.lo, DEMO_DURATION_S.hi, lo_open=True, unit="s"),
                   default=d.duration, metavar="S",
                   help=f"flight length in seconds, in {DEMO_DURATION_S} (default: {d.duration:g})")
    p.add_argument("--outage", type=number(TIME_S.lo, TIME_S.hi, unit="s"), nargs=2, default=list(d.outage),
                   metavar=("START", "DURATION"),
                   help=f"fix outage in seconds from the start: START in {TIME_S}, DURATION in {OUTAGE_DURATION_S} "
                        f"(default: {d.outage[0]:g} {d.outage[1]:g})")
    p.add_argument("--no-rerun", action="store_true", help="do not write the .rrd file")
    add_estimator_options(p)
    p.set_defaults(func=run)


def _check_flight_target(path: Path) -> None:
    """``write_flight(..., overwrite=True)`` would refuse ``path``: say so before simulating."""
    if path.exists() and not path.is_dir():
        raise VgnavError(f"{path}: exists and is not a directory; cannot write the demo flight there")
    if path.is_dir() and any(path.iterdir()) and not ((path / "mav0").is_dir() or (path / "flight.yaml").is_file()):
        raise VgnavError(f"{path}: refusing to overwrite a non-empty directory that is not a flight")


def run(args: argparse.Namespace) -> int:
    """Execute ``vgnav demo``."""
    from vgnav.demo import demo_flight
    from vgnav.estimation.config import EstimatorMode
    from vgnav.io.flight_writer import write_flight
    from vgnav.io.results_dir import prepare_results_dir

    check_number("--outage", "outage duration", args.outage[1], OUTAGE_DURATION_S)
    cfg = DemoConfig(seed=args.seed, duration=args.duration, outage=tuple(args.outage))
    opts = options_from_args(args, tuple(EstimatorMode))
    out = Path(args.out)
    flight_dir = out / "flight"
    _check_flight_target(flight_dir)
    if not args.no_rerun and (out / "demo.rrd").is_dir():
        raise VgnavError(f"{out / 'demo.rrd'}: is a directory; cannot write the recording there")
    prepare_results_dir(out / "results")  # before the work: stale results go, bad folders fail now
    flight = demo_flight(cfg)
    write_flight(flight, flight_dir, overwrite=True)
    print(f"simulated {cfg.duration:g} s survey flight -> {flight_dir}")
    return run_and_report(flight, opts, out / "results", None if args.no_rerun else str(out / "demo.rrd"),
                          command=command_of(args), config=digest_config(opts, demo=cfg))
