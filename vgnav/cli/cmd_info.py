"""``vgnav info FLIGHT``: print a summary of a flight directory."""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``info`` subcommand."""
    p = subparsers.add_parser(
        "info", help="summarise a flight directory",
        description="Read and validate a flight directory (EuRoC/ASL layout, see "
                    "docs/flight-format.md) and print its name, origin, duration and, per "
                    "sensor, sample count, mean rate, time span and gaps (intervals longer "
                    "than 2x the median). Times are seconds after the first IMU stamp.")
    p.add_argument("flight", metavar="FLIGHT",
                   help="flight directory (the folder holding mav0/)")
    p.add_argument("--json", action="store_true",
                   help="print the summary as JSON instead of text")
    p.add_argument("--no-check-images", action="store_true",
                   help="do not check that every image listed in cam0/data.csv exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the summary; returns 0 (errors are raised as VgnavError)."""
    from vgnav.io.flight_summary import format_summary, summarize, summary_to_dict
    from vgnav.loaders import format_log_report, load_log, options_from_args

    loaded = load_log(args.flight, options_from_args(args), emit_warnings=False)  # a flight directory or a log
    flight = loaded.flight
    summary = summarize(flight)
    log = {"log": {"instances": loaded.instances, "warnings": loaded.warnings}} if loaded.instances else {}
    if args.json:
        print(json.dumps({**summary_to_dict(summary), **log}, indent=2))
    else:
        print("\n".join([format_summary(summary), *format_log_report(loaded)]))
    return 0
