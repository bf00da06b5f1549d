"""``vgnav`` entry point: one parser, one module per subcommand.

Each command module exposes ``register(subparsers)`` which adds its parser and
sets ``func`` to a callable ``(args) -> int``. User errors (:class:`VgnavError`)
print one line on stderr and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from vgnav import __version__
from vgnav.errors import VgnavError

# Subcommand modules, in the order ``--help`` lists them.
COMMANDS = ("simulate", "info", "eval", "run", "demo", "afrc_landing", "satloc_survey")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (commands whose module is missing are skipped)."""
    parser = argparse.ArgumentParser(
        prog="vgnav",
        description="Factor-graph estimation for GNSS-denied UAV navigation.",
    )
    parser.add_argument("--version", action="version", version=f"vgnav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"vgnav.cli.cmd_{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"vgnav.cli.cmd_{name}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit status."""
    # The estimators work on tiny dense matrices, where multi-threaded BLAS on
    # a 2-core machine costs more in thread hand-offs than it saves (measured:
    # filter step 3 ms -> 0.35 ms). Set before numpy is first imported.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except VgnavError as exc:
        print(f"vgnav {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vgnav: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
