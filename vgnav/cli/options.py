"""Checked option types of the ``vgnav`` command line (light: no numpy, no estimator imports).

Every number a command takes has a documented range (docs/cli.md); the
``type=`` callables here reject values outside it, NaN and infinities while
argparse parses, so a bad flag costs one line on stderr and exit status 2
before any data is read or anything is computed. ``--out`` and ``--rerun``
paths are checked the same way (:func:`output_dir`, :func:`output_file`).

A few options keep their historical behaviour of failing as a
:class:`~vgnav.errors.VgnavError` (``main`` returns 2) instead of an argparse
exit; they are checked with :func:`check_number` right after parsing, still
before any work.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from vgnav.errors import VgnavError

__all__ = ["Range", "number", "integer", "check_number", "output_dir", "output_file", "command_of",
           "SEED_MAX", "RATE_HZ", "CAMERA_RATE_HZ", "TIME_S", "SIM_DURATION_S"]


@dataclass(frozen=True)
class Range:
    """A closed or half-open interval of allowed values, with its unit for messages.

    ``hi = inf`` with ``hi_open=False`` admits ``inf`` itself (e.g. ``--max-gap inf``).
    """

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""

    def __contains__(self, value: float) -> bool:
        if math.isnan(value):
            return False
        if math.isinf(value) and not (value > 0 and self.hi == math.inf and not self.hi_open):
            return False
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    def __str__(self) -> str:
        def fmt(x: float) -> str:
            if x == math.inf:
                return "inf"
            if isinstance(x, int) or (x.is_integer() and abs(x) < 1e6):
                return str(int(x))
            return f"{x:g}".replace("e+0", "e").replace("e+", "e")

        text = f"{'(' if self.lo_open else '['}{fmt(self.lo)}, {fmt(self.hi)}{')' if self.hi_open else ']'}"
        return f"{text} {self.unit}".rstrip()


# Shared ranges (docs/cli.md lists every option's).
SEED_MAX = 2 ** 32 - 1
RATE_HZ = Range(0.0, 1000.0, lo_open=True, unit="Hz")        # keyframe schedule
CAMERA_RATE_HZ = Range(0.0, 200.0, lo_open=True, unit="Hz")  # rendered camera frames
TIME_S = Range(0.0, 1e7, unit="s")                          # instants from the flight start (~115 days)
SIM_DURATION_S = Range(0.0, 7200.0, lo_open=True, unit="s")  # simulated flights (200 Hz IMU)


def number(lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False, unit: str = "",
           what: str = "a number") -> Callable[[str], float]:
    """An argparse ``type=`` that parses a float in the range and raises ArgumentTypeError otherwise.

    NaN is always rejected; ``inf`` only where ``hi`` is ``inf`` and closed.
    """
    rng = Range(float(lo), float(hi), lo_open, hi_open, unit)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what} in {rng}, got {text!r}") from None
        if value not in rng:
            raise argparse.ArgumentTypeError(f"expected {what} in {rng}, got {text!r}")
        return value

    parse.__name__ = "number"
    parse.range = rng  # type: ignore[attr-defined]  # for docs/tests
    return parse


def integer(lo: int, hi: int, *, unit: str = "", what: str = "an integer") -> Callable[[str], int]:
    """An argparse ``type=`` that parses an integer in ``[lo, hi]``."""
    rng = Range(lo, hi, unit=unit)

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what} in {rng}, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected {what} in {rng}, got {text!r}")
        return value

    parse.__name__ = "integer"
    parse.range = rng  # type: ignore[attr-defined]
    return parse


def time_window(rng: Range = TIME_S) -> Callable[[str], tuple[float, float]]:
    """An argparse ``type=`` for ``A:B`` (seconds, both in ``rng``, A < B): ``--deny A:B``."""

    def parse(text: str) -> tuple[float, float]:
        parts = str(text).split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected A:B, two numbers of seconds in {rng}, got {text!r}") from None
        if a not in rng or b not in rng:
            raise argparse.ArgumentTypeError(f"expected A:B with A and B in {rng}, got {text!r}")
        if not a < b:
            raise argparse.ArgumentTypeError(f"expected A:B with A < B (B is the end), got {text!r}")
        return (a, b)

    parse.__name__ = "time window"
    return parse


def check_number(option: str, label: str, value: float, rng: Range) -> float:
    """``value`` if it lies in ``rng``, else VgnavError ``"<option>: <label> must be in <rng>, got <value>"``."""
    if value is None or value not in rng:
        raise VgnavError(f"{option}: {label} must be in {rng}, got {value}")
    return value


def _nearest_existing(path: Path) -> Path:
    """``path`` or its closest ancestor that exists (``.`` for a relative path with none)."""
    p = path
    while not os.path.lexists(p):
        parent = p.parent
        if parent == p:
            break
        p = parent
    return p


def _writable_dir(d: Path) -> bool:
    """True when files can be created in the existing directory ``d``.

    ``os.access`` first (honours mode bits for ordinary users, read-only mounts);
    then a real probe file, which also catches what access() cannot see (ACLs,
    root without CAP_DAC_OVERRIDE).
    """
    if not os.access(d, os.W_OK | os.X_OK):
        return False
    try:
        fd, name = tempfile.mkstemp(dir=d, prefix=".vgnav-probe-")
    except OSError:
        return False
    os.close(fd)
    try:
        os.unlink(name)
    except OSError:
        pass
    return True


def _creatable_dir(path: Path) -> str | None:
    """Why a directory cannot be used or created at ``path``; None when it can."""
    if path.is_dir():
        return None if _writable_dir(path) else "directory is not writable"
    if os.path.lexists(path):
        return "exists and is not a directory"
    base = _nearest_existing(path.parent if str(path.parent) else Path("."))
    if not base.is_dir():
        return f"cannot create it: {base} is not a directory"
    if not _writable_dir(base):
        return f"cannot create it: {base} is not writable"
    return None


def output_dir(text: str) -> str:
    """argparse ``type=`` for ``--out DIR``: an existing writable directory, or one that can be created.

    Rejects an existing file, a path below a file and read-only locations.
    Nothing is created here.
    """
    if not text:
        raise argparse.ArgumentTypeError("expected a directory path, got ''")
    why = _creatable_dir(Path(text))
    if why is not None:
        raise argparse.ArgumentTypeError(f"{text}: {why}")
    return text


def output_file(text: str) -> str:
    """argparse ``type=`` for an output file (``--rerun FILE.rrd``): not a directory, and its folder
    writable or creatable. An existing file must itself be writable."""
    if not text:
        raise argparse.ArgumentTypeError("expected a file path, got ''")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a directory, expected a file path")
    if os.path.lexists(path):
        if not path.is_file():
            raise argparse.ArgumentTypeError(f"{text}: exists and is not a regular file")
        if not os.access(path, os.W_OK):
            raise argparse.ArgumentTypeError(f"{text}: file is not writable")
    why = _creatable_dir(path.parent if str(path.parent) else Path("."))
    if why is not None:
        raise argparse.ArgumentTypeError(f"{text}: its folder {path.parent}: {why}")
    return text


def command_of(args: argparse.Namespace) -> list[str]:
    """The command line that produced ``args`` (set by ``vgnav.cli.main.main``; else ``sys.argv``)."""
    import sys

    argv = getattr(args, "vgnav_argv", None)
    return list(argv) if argv is not None else list(sys.argv)
