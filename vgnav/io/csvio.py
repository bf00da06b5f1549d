"""Shared CSV parsing and writing for the flight directory (EuRoC/ASL style).

Every sensor file is a header line followed by rows of comma-separated
values. Readers here are strict about content and lenient about EuRoC's
cosmetics:

* the header line may start with ``#`` and carry units in brackets; header
  names are compared ignoring ``#``, whitespace, case and ``[...]`` units
  (``#timestamp [ns]`` matches ``timestamp``, ``q_RS_w []`` matches ``q_RS_w``);
* values may have spaces around them, lines may end in CRLF, blank lines are
  skipped;
* in files with text columns a field may be double-quoted (RFC 4180: ``"a, b"``,
  ``""`` for a quote inside), so text can hold commas and quotes;
* a table may accept its columns in any order (``any_order``, for ``landmarks.csv``);
* every data row must have exactly the header's number of columns, stamps are
  integer nanoseconds fitting int64, values are finite floats (unless the caller
  asks for ``allow_nonfinite`` and applies its own policy);
* files are read line by line (:func:`read_lines`): a NUL byte or a line over
  :data:`MAX_LINE_BYTES` fails at that line, so memory stays bounded by the file's
  real content; an unreadable path (directory, link loop, permission, FIFO) is an
  error naming it.

Problems raise :class:`~vgnav.errors.FormatError` naming the file, the 1-based
line and the column.
"""

from __future__ import annotations

import csv
import enum
import errno
import math
import os
import re
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from vgnav.errors import FormatError

#: Longest accepted line [bytes]; a longer one is an error naming its line (a sensor CSV
#: row is ~200 bytes; this bounds memory on a sparse, binary or line-break-free file).
MAX_LINE_BYTES = 64 * 1024

_INT64_MIN = -(2**63)
_INT64_MAX = 2**63 - 1
_UNITS = re.compile(r"\[[^\]]*\]")
_INT_RE = re.compile(r"^[+-]?\d+$")
_FLOAT_RE = re.compile(
    r"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$|^[+-]?(?:nan|inf|infinity)$", re.IGNORECASE)


class Kind(enum.Enum):
    """What a column holds."""

    STAMP = "stamp"  # integer nanoseconds (int64)
    FLOAT = "float"  # finite float64
    TEXT = "text"    # a non-empty string (file name, landmark name)


class StampOrder(enum.Enum):
    """Ordering rule for a table's first stamp column."""

    STRICT = "strictly increasing"
    NON_DECREASING = "non-decreasing"
    ANY = "any order"


@dataclass(frozen=True)
class Column:
    """One expected column: its canonical name (with unit, as written) and kind."""

    name: str
    kind: Kind = Kind.FLOAT


@dataclass(frozen=True)
class Table:
    """A parsed CSV file.

    Attributes:
        path: the file read.
        columns: the expected columns, in file order.
        stamps: (N, number of STAMP columns) int64 [ns], in column order.
        values: (N, number of FLOAT columns) float64, in column order.
        text: one tuple of N strings per TEXT column, in column order.
        lines: (N,) 1-based line number of each data row in the file.
    """

    path: Path
    columns: tuple[Column, ...]
    stamps: np.ndarray
    values: np.ndarray
    text: tuple[tuple[str, ...], ...]
    lines: np.ndarray

    def __len__(self) -> int:
        return int(self.lines.shape[0])

    def stamp(self, name: str) -> np.ndarray:
        """The stamp column ``name`` (canonical name) as (N,) int64."""
        return self.stamps[:, self._index(name, Kind.STAMP)]

    def value(self, name: str) -> np.ndarray:
        """The float column ``name`` (canonical name) as (N,) float64."""
        return self.values[:, self._index(name, Kind.FLOAT)]

    def strings(self, name: str) -> tuple[str, ...]:
        """The text column ``name`` (canonical name), N strings."""
        return self.text[self._index(name, Kind.TEXT)]

    def _index(self, name: str, kind: Kind) -> int:
        same = [c for c in self.columns if c.kind is kind]
        for i, c in enumerate(same):
            if c.name == name:
                return i
        raise KeyError(name)


def normalize_name(name: str) -> str:
    """Header name without ``#``, ``[...]`` units, whitespace and case."""
    return "".join(_UNITS.sub("", name.lstrip("\ufeff").lstrip("#")).split()).lower()


def _short(text: str, n: int = 60) -> str:
    text = text.replace("\r", " ").replace("\n", " ")
    return text if len(text) <= n else text[: n - 3] + "..."


def _open_error(path: Path, exc: OSError) -> FormatError:
    """A FormatError naming ``path`` for an OSError raised while opening or reading it."""
    if isinstance(exc, FileNotFoundError):
        return FormatError(path, "file not found")
    if isinstance(exc, IsADirectoryError):
        return FormatError(path, "is a directory, expected a file")
    if isinstance(exc, PermissionError):
        return FormatError(path, "cannot read file: permission denied")
    if exc.errno == errno.ELOOP:
        return FormatError(path, "cannot read file: symbolic link loop")
    return FormatError(path, f"cannot read file: {exc.strerror or exc}")


def open_regular_file(path: Path) -> BinaryIO:
    """``path`` opened for binary reading; it must be a regular file (or a link to one).

    Raises:
        FormatError: naming the path, when it is missing, a directory, a symbolic-link
            loop, unreadable (permission), or not a regular file (a FIFO, a device).
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise _open_error(path, exc) from None
    if stat.S_ISDIR(st.st_mode):
        raise FormatError(path, "is a directory, expected a file")
    if not stat.S_ISREG(st.st_mode):
        raise FormatError(path, "not a regular file (a FIFO, socket or device?), expected a "
                                "text file")
    try:
        return open(path, "rb")  # noqa: SIM115 (the caller closes it)
    except OSError as exc:
        raise _open_error(path, exc) from None


def read_lines(path: str | Path) -> list[tuple[int, str]]:
    """Non-blank lines of a text file with their 1-based numbers (CRLF-safe, BOM stripped).

    The file is read one line at a time, each at most :data:`MAX_LINE_BYTES` long, so
    memory stays bounded by the file's real content: a huge sparse or binary file
    fails at its first NUL byte or over-long line instead of being read whole.

    Raises:
        FormatError: the file is missing, a directory, unreadable or not a regular file;
            a line holds a NUL byte, is longer than :data:`MAX_LINE_BYTES`, or is not
            UTF-8 text (naming the line).
    """
    path = Path(path)
    out: list[tuple[int, str]] = []
    lineno = 0
    with open_regular_file(path) as fh:
        first = True
        while True:
            try:
                raw = fh.readline(MAX_LINE_BYTES + 1)
            except OSError as exc:
                raise _open_error(path, exc) from None
            if not raw:
                break
            if first:
                if raw.startswith(b"\xef\xbb\xbf"):
                    raw = raw[3:]
                first = False
            if b"\0" in raw:
                raise FormatError(path, "NUL byte in the line: not a text file (truncated, "
                                        "sparse or binary?)", line=lineno + 1)
            if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
                raise FormatError(path, f"line longer than {MAX_LINE_BYTES} bytes "
                                        f"({MAX_LINE_BYTES // 1024} KiB): not a CSV row",
                                  line=lineno + 1)
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                raise FormatError(path, "not UTF-8 text", line=lineno + 1) from None
            # splitlines also splits at lone CR etc., as reading the whole text would.
            for piece in text.splitlines() or [""]:
                lineno += 1
                if piece.strip():
                    out.append((lineno, piece))
    return out


def _split(line: str) -> list[str]:
    return [f.strip() for f in line.split(",")]


def _looks_numeric(field: str) -> bool:
    return bool(_FLOAT_RE.match(field.strip()))


def _check_header(path: Path, line: tuple[int, str], columns: Sequence[Column],
                  any_order: bool) -> tuple[int, ...]:
    """Validate the header line; returns, for each of ``columns``, its index in a data row."""
    expected = ",".join(c.name for c in columns)
    lineno, text = line
    fields = _split(text)
    names = [normalize_name(f) for f in fields]
    want = [normalize_name(c.name) for c in columns]
    if not text.lstrip("\ufeff").startswith("#") and names != want:
        if _looks_numeric(fields[0]):
            raise FormatError(path, f"missing header line: expected '{expected}' "
                                    f"before the data, got '{_short(text)}'", line=lineno)
    if any_order:
        missing = [c.name for c, w in zip(columns, want) if w not in names]
        if missing:
            raise FormatError(path, f"missing column(s) {', '.join(missing)}; expected header "
                                    f"'{expected}' (any order), got '{_short(text)}'",
                              line=lineno, field=missing[0])
        extra = [f for f, n in zip(fields, names) if n not in want]
        if extra:
            raise FormatError(path, f"unexpected column(s) {', '.join(extra)}; expected header "
                                    f"'{expected}' (any order)", line=lineno, field=extra[0])
        twice = [f for i, (f, n) in enumerate(zip(fields, names)) if n in names[:i]]
        if twice:
            raise FormatError(path, f"column '{_short(twice[0], 40)}' appears twice in the "
                                    f"header '{_short(text)}'", line=lineno, field=twice[0])
        return tuple(names.index(w) for w in want)
    if len(fields) != len(columns):
        raise FormatError(path, f"header has {len(fields)} columns, expected {len(columns)}: "
                                f"'{expected}'", line=lineno)
    for got, norm, exp, col in zip(fields, names, want, columns):
        if norm != exp:
            raise FormatError(path, f"header column '{_short(got, 40)}' should be '{col.name}' "
                                    f"(full header: '{expected}')", line=lineno, field=col.name)
    return tuple(range(len(columns)))


def _split_quoted(path: Path, line: int, text: str) -> list[str]:
    """Split a data line holding double quotes (RFC 4180 quoting, on one line)."""
    try:
        fields = next(csv.reader([text], skipinitialspace=True, strict=True))
    except csv.Error as exc:
        raise FormatError(path, f"malformed quoted field ({exc}): quote a whole field as "
                                '"...", writing "" for a quote inside it', line=line) from None
    return [f.strip() for f in fields]


def _check_count(path: Path, line: int, got: int, file_columns: Sequence[Column]) -> None:
    """Raise FormatError if a data row has ``got`` fields instead of one per column."""
    ncol = len(file_columns)
    if got == ncol:
        return
    names = ",".join(c.name for c in file_columns)
    if got < ncol:
        raise FormatError(path, f"expected {ncol} columns ({names}), got {got}: "
                                f"'{file_columns[got].name}' and later are missing",
                          line=line, field=file_columns[got].name)
    raise FormatError(path, f"expected {ncol} columns ({names}), got {got}", line=line)


def _parse_stamp(path: Path, s: str, line: int, col: Column) -> int:
    s = s.strip()
    if not _INT_RE.match(s):
        if _looks_numeric(s):
            msg = f"timestamp '{_short(s, 30)}' is not an integer number of nanoseconds"
        else:
            msg = f"'{_short(s, 30)}' is not a number (expected integer nanoseconds)"
        raise FormatError(path, msg, line=line, field=col.name)
    v = int(s)
    if not _INT64_MIN <= v <= _INT64_MAX:
        raise FormatError(path, f"timestamp {s} does not fit in int64 nanoseconds",
                          line=line, field=col.name)
    return v


def _parse_float(path: Path, s: str, line: int, col: Column, allow_nonfinite: bool = False
                 ) -> float:
    s = s.strip()
    if not _FLOAT_RE.match(s):
        raise FormatError(path, f"'{_short(s, 30)}' is not a number (expected a number such as "
                                "12.5 or -3e-4)", line=line, field=col.name)
    v = float(s)
    if not allow_nonfinite and not math.isfinite(v):
        raise FormatError(path, f"value '{s}' is not finite", line=line, field=col.name)
    return v


def _parse_slow(path: Path, rows: list[tuple[int, list[str]]], columns: Sequence[Column],
                allow_nonfinite: bool = False
                ) -> tuple[list[list[int]], list[list[float]], list[list[str]]]:
    """Cell-by-cell parse that names the first bad cell (authoritative)."""
    stamps: list[list[int]] = []
    values: list[list[float]] = []
    text: list[list[str]] = [[] for c in columns if c.kind is Kind.TEXT]
    for lineno, fields in rows:
        srow: list[int] = []
        vrow: list[float] = []
        t = 0
        for f, col in zip(fields, columns):
            if col.kind is Kind.STAMP:
                srow.append(_parse_stamp(path, f, lineno, col))
            elif col.kind is Kind.FLOAT:
                vrow.append(_parse_float(path, f, lineno, col, allow_nonfinite))
            else:
                if not f:
                    raise FormatError(path, "empty value", line=lineno, field=col.name)
                text[t].append(f)
                t += 1
        stamps.append(srow)
        values.append(vrow)
    return stamps, values, text


def read_table(path: str | Path, columns: Sequence[Column], *,
               order: StampOrder = StampOrder.STRICT, allow_empty: bool = False,
               any_order: bool = False, allow_nonfinite: bool = False) -> Table:
    """Read a CSV file with a header line and the given columns.

    Args:
        path: the CSV file.
        columns: expected columns in file order (with ``any_order``: in the order wanted).
        order: rule for the first STAMP column (if any).
        allow_empty: accept a header with no data rows (otherwise an error).
        any_order: accept the header's columns in any order (each exactly once); the
            returned table holds them in ``columns`` order.
        allow_nonfinite: keep ``nan``/``inf`` values (and numbers that overflow a double,
            read as inf) instead of refusing them, for a caller that applies its own
            policy to impossible samples (the IMU reader).

    Returns:
        The parsed :class:`Table`.

    Raises:
        FormatError: missing/wrong header, empty file, wrong column count,
            non-numeric or non-finite value, non-integer stamp, stamps out of order,
            malformed quoted field; an unreadable path (directory, link loop,
            permission), a NUL byte or a line over :data:`MAX_LINE_BYTES` (see
            :func:`read_lines`).
    """
    path = Path(path)
    columns = tuple(columns)
    lines = read_lines(path)
    if not lines:
        rows_wanted = "" if allow_empty else " followed by at least one data row"
        raise FormatError(path, "empty file: expected a header line "
                                f"'{','.join(c.name for c in columns)}'{rows_wanted}")
    where = _check_header(path, lines[0], columns, any_order)
    file_columns = [columns[where.index(i)] for i in range(len(columns))]
    body = [(n, s) for n, s in lines[1:] if not s.lstrip().startswith("#")]
    if not body and not allow_empty:
        raise FormatError(path, "no data rows after the header (expected at least one)")
    kinds = [c.kind for c in columns]
    s_idx = [i for i, k in enumerate(kinds) if k is Kind.STAMP]
    v_idx = [i for i, k in enumerate(kinds) if k is Kind.FLOAT]
    t_idx = [i for i, k in enumerate(kinds) if k is Kind.TEXT]
    lines_arr = np.array([n for n, _ in body], dtype=np.int64)
    stamps = values = None
    text: tuple[tuple[str, ...], ...] = ()
    rows: list[tuple[int, list[str]]] | None = None
    if t_idx:  # text may be quoted: split every row
        rows = [(n, _split_quoted(path, n, s) if '"' in s else _split(s)) for n, s in body]
        for n, fields in rows:
            _check_count(path, n, len(fields), file_columns)
    else:
        for n, s in body:
            if s.count(",") != len(columns) - 1:
                _check_count(path, n, s.count(",") + 1, file_columns)
        if body:
            stamps, values = _parse_fast([s for _, s in body], [where[i] for i in s_idx],
                                         [where[i] for i in v_idx])
    if stamps is None or values is None:
        if rows is None:
            rows = [(n, _split(s)) for n, s in body]
        rows = [(n, [fields[i] for i in where]) for n, fields in rows]
        sl, vl, tl = _parse_slow(path, rows, columns, allow_nonfinite)
        stamps = np.array(sl, dtype=np.int64).reshape(len(body), len(s_idx))
        values = np.array(vl, dtype=np.float64).reshape(len(body), len(v_idx))
        text = tuple(tuple(c) for c in tl)
    elif not allow_nonfinite:
        bad = ~np.isfinite(values)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            col = columns[v_idx[c]]
            raise FormatError(path, f"value '{values[r, c]}' is not finite",
                              line=int(lines_arr[r]), field=col.name)
    table = Table(path, columns, stamps, values, text, lines_arr)
    if s_idx and order is not StampOrder.ANY:
        check_order(table, columns[s_idx[0]].name, order)
    return table


def _parse_fast(lines: list[str], s_idx: list[int], v_idx: list[int]
                ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """numpy's C parser; (None, None) on any problem so the slow path can name it."""
    try:
        stamps = (np.loadtxt(lines, delimiter=",", usecols=s_idx, dtype=np.int64,
                             comments=None, ndmin=2)
                  if s_idx else np.empty((len(lines), 0), dtype=np.int64))
        values = (np.loadtxt(lines, delimiter=",", usecols=v_idx, dtype=np.float64,
                             comments=None, ndmin=2)
                  if v_idx else np.empty((len(lines), 0), dtype=np.float64))
    except (ValueError, OverflowError):
        return None, None
    if stamps.shape[0] != len(lines) or values.shape[0] != len(lines):
        return None, None
    return stamps, values


def check_order(table: Table, stamp_name: str, order: StampOrder) -> None:
    """Raise FormatError at the first row whose stamp breaks ``order``."""
    s = table.stamp(stamp_name)
    if s.shape[0] < 2 or order is StampOrder.ANY:
        return
    d = np.diff(s)
    bad = np.flatnonzero(d <= 0 if order is StampOrder.STRICT else d < 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise FormatError(
            table.path,
            f"timestamp {int(s[i])} is not after the previous one ({int(s[i - 1])} on line "
            f"{int(table.lines[i - 1])}); stamps must be {order.value}",
            line=int(table.lines[i]), field=stamp_name)


def check_not_before(table: Table, later: str, earlier: str) -> None:
    """Raise FormatError at the first row where stamp ``later`` < stamp ``earlier``."""
    a, b = table.stamp(later), table.stamp(earlier)
    bad = np.flatnonzero(a < b)
    if bad.size:
        i = int(bad[0])
        short_l, short_e = later.split(" [")[0], earlier.split(" [")[0]
        raise FormatError(table.path, f"{short_l} {int(a[i])} is before {short_e} {int(b[i])}; "
                                      f"expected {short_l} >= {short_e}",
                          line=int(table.lines[i]), field=later)


def check_positive(table: Table, names: Iterable[str]) -> None:
    """Raise FormatError at the first row where one of the float columns is <= 0."""
    for name in names:
        v = table.value(name)
        bad = np.flatnonzero(v <= 0)
        if bad.size:
            i = int(bad[0])
            raise FormatError(table.path, f"value {float(v[i])!r} must be > 0",
                              line=int(table.lines[i]), field=name)


def check_range(table: Table, name: str, lo: float, hi: float) -> None:
    """Raise FormatError at the first row where float column ``name`` is outside [lo, hi]."""
    v = table.value(name)
    bad = np.flatnonzero((v < lo) | (v > hi))
    if bad.size:
        i = int(bad[0])
        raise FormatError(table.path, f"value {float(v[i])!r} is outside [{lo:g}, {hi:g}]",
                          line=int(table.lines[i]), field=name)


def check_unique(table: Table, name: str, what: str) -> None:
    """Raise FormatError at the first row whose text in column ``name`` repeats an earlier one.

    Args:
        table: the parsed table.
        name: a TEXT column.
        what: what the column holds, for the message (``"landmark name"``).
    """
    seen: dict[str, int] = {}
    for value, line in zip(table.strings(name), table.lines.tolist()):
        if value in seen:
            raise FormatError(table.path, f"duplicate {what} '{value}' (first on line "
                                          f"{seen[value]}); {what}s must be unique",
                              line=line, field=name)
        seen[value] = line


def format_float(x: float) -> str:
    """Shortest text that reads back to exactly ``x`` (Python repr)."""
    return repr(float(x))


def quote_text(text: str) -> str:
    """``text`` as a CSV field that :func:`read_table` reads back unchanged.

    Text holding a comma or a double quote, or starting with ``#`` (which would
    make a first field look like a comment line), is double-quoted with inner
    quotes doubled (RFC 4180); other text is returned as it is. Line breaks and
    surrounding spaces cannot be written (the reader strips spaces); the caller
    rejects them.
    """
    if "," in text or '"' in text or text.startswith("#"):
        return '"' + text.replace('"', '""') + '"'
    return text


def write_table(path: str | Path, header: str,
                columns: Sequence[tuple[Kind, Sequence]]) -> None:
    """Write a CSV: the ``header`` line, then one row per sample.

    Args:
        path: output file (overwritten).
        header: the full header line without newline (e.g. ``#timestamp [ns],altitude [m]``).
        columns: ``(kind, data)`` in file order; STAMP data is written as integers, FLOAT
            data with :func:`format_float` (exact round trip), TEXT through
            :func:`quote_text` (the caller makes sure it holds no line break and no
            surrounding spaces).
    """
    fmt = ",".join({Kind.STAMP: "%d", Kind.FLOAT: "%r", Kind.TEXT: "%s"}[k] for k, _ in columns)
    data = []
    for kind, col in columns:
        if kind is Kind.STAMP:
            data.append(np.asarray(col, dtype=np.int64).tolist())
        elif kind is Kind.FLOAT:
            data.append(np.asarray(col, dtype=np.float64).tolist())
        else:
            data.append([quote_text(str(x)) for x in col])
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(header + "\n")
        rows = [fmt % r for r in zip(*data)]
        if rows:
            fh.write("\n".join(rows))
            fh.write("\n")
