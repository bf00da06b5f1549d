"""``vgnav`` entry point: one parser, one module per subcommand.

Each command module exposes ``register(subparsers)`` which adds its parser and
sets ``func`` to a callable ``(args) -> int``. ``register`` imports nothing
heavy (no gtsam, cv2, rerun, pycolmap, matplotlib): the work's modules are
imported inside ``func``, so ``vgnav --help`` and ``vgnav info`` start fast.

Exit status: 0 done; 2 a user error — a bad flag or option value (argparse), a bad
file or flight (:class:`VgnavError`) — one line on stderr; 3 the system failed
while working (an ``OSError`` such as a full disk), one line on stderr; 130
interrupted (Ctrl-C), one line on stderr, at any point including start-up.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from vgnav import __version__
from vgnav.errors import VgnavError

# Subcommand modules, in the order ``--help`` lists them.
COMMANDS = ("simulate", "info", "eval", "run", "convert", "demo", "afrc_landing", "satloc_survey")

EXIT_USAGE = 2
EXIT_SYSTEM = 1  # 3 is --strict's "an output is inconsistent" (docs/cli.md)
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``vgnav run: error: argument --out: ...``), exit status 2."""

    def error(self, message: str):  # noqa: D102 (argparse API)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (commands whose module is missing are skipped)."""
    parser = _Parser(
        prog="vgnav",
        description="Factor-graph estimation for GNSS-denied UAV navigation.",
        epilog="exit status: 0 done, 2 bad input (one line on stderr), 3 system error while "
               "working (e.g. disk full), 130 interrupted",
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


def _interrupted() -> int:
    """One line, exit 130; a second Ctrl-C while printing it is ignored."""
    import signal

    previous = None
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except (ValueError, OSError):  # not the main thread
        pass
    try:
        print("vgnav: interrupted", file=sys.stderr)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return EXIT_INTERRUPTED


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit status (argparse usage errors exit with 2)."""
    # The estimators work on tiny dense matrices, where multi-threaded BLAS on
    # a 2-core machine costs more in thread hand-offs than it saves (measured:
    # filter step 3 ms -> 0.35 ms). Set before numpy is first imported.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    argv = list(sys.argv[1:] if argv is None else argv)
    command = "vgnav"
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        command = f"vgnav {args.command}"
        args.vgnav_argv = ["vgnav", *argv]  # recorded in complete.json
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return _interrupted()
    except VgnavError as exc:
        print(f"{command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # the system, not the input: disk full, permission lost, I/O error
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"{command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_SYSTEM


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
