"""TUM trajectory files and position-covariance CSV files.

TUM format (one pose per line, whitespace separated)::

    # comment
    t x y z qx qy qz qw

``t`` is float seconds, ``x y z`` the body position in the world ENU frame [m],
and ``qx qy qz qw`` the attitude world_R_body **scalar last (xyzw) on disk**.
Inside vgnav quaternions are scalar first, so :func:`read_tum` converts
xyzw -> wxyz and :func:`write_tum` converts wxyz -> xyzw at this boundary.
:func:`read_tum` accepts finite values only, positions within ±1e7 m and
quaternions of unit norm (±1e-3); anything else is a FormatError naming the
file, line and field.

Position-covariance CSV (written by the estimators, read by ``vgnav eval --cov``)::

    #t [s],c_xx,c_xy,c_xz,c_yy,c_yz,c_zz
    12.500000000,0.25,0.0,0.0,0.25,0.0,1.0

The six entries are the upper triangle of the 3x3 position covariance in the
world ENU frame [m^2]; ``t`` is float seconds on the same clock as the TUM file.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TextIO

import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.io.atomic import atomic_path
from vgnav.trajectory import Trajectory, wxyz_to_xyzw, xyzw_to_wxyz

TUM_FIELDS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
COV_FIELDS = ("t", "c_xx", "c_xy", "c_xz", "c_yy", "c_yz", "c_zz")
COV_HEADER = "#t [s],c_xx,c_xy,c_xz,c_yy,c_yz,c_zz"

# |‖q‖ - 1| above this is a malformed quaternion (TUM files often carry only
# ~6 significant digits, so exact unit length cannot be demanded).
QUAT_NORM_TOL = 1e-3

# Largest position component accepted [m]: 10,000 km (beyond any local ENU
# frame; 1e300 and the like would overflow the error statistics).
POSITION_LIMIT_M = 1e7
# Largest covariance entry accepted [m^2] (a sigma of 1e7 m).
COV_LIMIT_M2 = POSITION_LIMIT_M ** 2


def _open_text(path: Path) -> TextIO:
    try:
        return open(path, "r", encoding="utf-8-sig")
    except FileNotFoundError:
        raise VgnavError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise VgnavError(f"{path}: is a directory, expected a file") from None
    except OSError as exc:
        raise VgnavError(f"{path}: cannot read ({exc.strerror})") from None


def _data_lines(path: Path, fh: TextIO) -> Iterator[tuple[int, str]]:
    """(1-based line number, content) of non-blank lines, '#' comments removed."""
    try:
        for lineno, raw in enumerate(fh, start=1):
            text = raw.split("#", 1)[0].strip()
            if text:
                yield lineno, text
    except UnicodeDecodeError:
        raise FormatError(path, "not a text file (invalid UTF-8)") from None


def _parse_row(path: Path, lineno: int, parts: list[str],
               fields: tuple[str, ...], fmt_hint: str) -> list[float]:
    if len(parts) != len(fields):
        raise FormatError(path, f"expected {len(fields)} columns ({fmt_hint}), "
                                f"found {len(parts)}", line=lineno)
    values = []
    for name, text in zip(fields, parts):
        try:
            value = float(text)
        except ValueError:
            raise FormatError(path, f"expected a number, found {text!r}",
                              line=lineno, field=name) from None
        if not math.isfinite(value):
            raise FormatError(path, f"expected a finite number, found {text!r}",
                              line=lineno, field=name)
        values.append(value)
    return values


def _check_time(path: Path, lineno: int, t: float, t_prev: float | None) -> None:
    if t_prev is not None and t <= t_prev:
        raise FormatError(path, f"time {t!r} s is not after the previous line's "
                                f"{t_prev!r} s (times must strictly increase)",
                          line=lineno, field="t")


def _check_limit(path: Path, lineno: int, row: list[float], fields: tuple[str, ...],
                 columns: tuple[int, ...], limit: float, unit: str) -> None:
    for i in columns:
        if abs(row[i]) > limit:
            limit_text = f"{limit:.0e}".replace("e+0", "e").replace("e+", "e")
            raise FormatError(path, f"value {row[i]!r} is out of range (|value| <= {limit_text} {unit})",
                              line=lineno, field=fields[i])


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file.

    Lines are ``t x y z qx qy qz qw`` separated by whitespace; blank lines and
    everything after a ``#`` are ignored. The quaternion is stored scalar last
    (xyzw) on disk and returned scalar first (``Trajectory.q_wxyz``), normalised.

    Args:
        path: the TUM file.

    Returns:
        The trajectory: ``t`` [s] as in the file, ``p`` world ENU [m],
        ``q_wxyz`` world_R_body.

    Raises:
        FormatError: wrong column count, non-numeric or non-finite field,
            a position component beyond ±1e7 m (:data:`POSITION_LIMIT_M`),
            non-increasing time, quaternion norm off by more than 1e-3, or no
            poses at all (the message names the file, line and field).
        VgnavError: the file cannot be opened.
    """
    path = Path(path)
    rows: list[list[float]] = []
    t_prev: float | None = None
    with _open_text(path) as fh:
        for lineno, text in _data_lines(path, fh):
            row = _parse_row(path, lineno, text.split(), TUM_FIELDS,
                             "t x y z qx qy qz qw")
            _check_time(path, lineno, row[0], t_prev)
            _check_limit(path, lineno, row, TUM_FIELDS, (1, 2, 3), POSITION_LIMIT_M, "m")
            norm = math.sqrt(sum(c * c for c in row[4:8]))
            if abs(norm - 1.0) > QUAT_NORM_TOL:
                raise FormatError(path, f"quaternion (qx qy qz qw) has norm {norm:.6g}, "
                                        f"expected unit length", line=lineno, field="qw")
            rows.append(row)
            t_prev = row[0]
    if not rows:
        raise FormatError(path, "contains no poses (expected lines 't x y z qx qy qz qw')")
    data = np.asarray(rows, dtype=float)
    return Trajectory(t=data[:, 0], p=data[:, 1:4], q_wxyz=xyzw_to_wxyz(data[:, 4:8]))


def _atomic_write(path: Path, write: Callable[[TextIO], None]) -> None:
    """Write through a temporary file in the target folder (created if needed), then rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write ``traj`` as a TUM file, atomically (temporary file + rename).

    Time is written with ``%.9f`` (ns), positions with ``%.9f`` [m] and the
    quaternion scalar last (xyzw, converted from ``traj.q_wxyz``) with 12
    decimals. Velocity and covariance are not part of the format and are not
    written.

    Args:
        path: destination file (parent folders are created).
        traj: the trajectory to write.
    """
    path = Path(path)
    q_xyzw = wxyz_to_xyzw(traj.q_wxyz)

    def write(fh: TextIO) -> None:
        fh.write("# t[s] x[m] y[m] z[m] qx qy qz qw (world ENU, world_R_body, xyzw)\n")
        for t, p, q in zip(traj.t, traj.p, q_xyzw):
            fh.write(f"{t:.9f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} "
                     f"{q[0]:.12f} {q[1]:.12f} {q[2]:.12f} {q[3]:.12f}\n")

    _atomic_write(path, write)


def read_cov_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a position-covariance CSV (``#t [s],c_xx,c_xy,c_xz,c_yy,c_yz,c_zz``).

    Args:
        path: the CSV file; ``#`` lines (the header) and blank lines are skipped.

    Returns:
        ``(t, cov)``: times (N,) [s] and symmetric covariances (N, 3, 3) in the
        world ENU frame [m^2].

    Raises:
        FormatError: wrong column count, non-numeric/non-finite value, an
            entry beyond ±1e14 m^2 (:data:`COV_LIMIT_M2`), non-increasing time,
            a covariance that is not positive definite, or no rows.
        VgnavError: the file cannot be opened.
    """
    path = Path(path)
    times: list[float] = []
    covs: list[np.ndarray] = []
    t_prev: float | None = None
    with _open_text(path) as fh:
        for lineno, text in _data_lines(path, fh):
            row = _parse_row(path, lineno, [s.strip() for s in text.split(",")],
                             COV_FIELDS, COV_HEADER.lstrip("#"))
            _check_time(path, lineno, row[0], t_prev)
            _check_limit(path, lineno, row, COV_FIELDS, (1, 2, 3, 4, 5, 6), COV_LIMIT_M2, "m^2")
            xx, xy, xz, yy, yz, zz = row[1:]
            c = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
            if np.linalg.eigvalsh(c).min() <= 0.0:
                raise FormatError(path, "covariance is not positive definite", line=lineno)
            times.append(row[0])
            covs.append(c)
            t_prev = row[0]
    if not times:
        raise FormatError(path, f"contains no rows (expected '{COV_HEADER}' columns)")
    return np.asarray(times), np.stack(covs)


def write_cov_csv(path: str | Path, t: np.ndarray, cov: np.ndarray) -> None:
    """Write position covariances as CSV, atomically (temporary file + rename).

    Args:
        path: destination file (parent folders are created).
        t: (N,) strictly increasing times [s], written with ``%.9f``.
        cov: (N, 3, 3) position covariances in the world ENU frame [m^2]; the
            upper triangle is written (``%.12g``).

    Raises:
        ValueError: mismatched shapes or non-increasing times.
    """
    path = Path(path)
    t = np.asarray(t, dtype=float).reshape(-1)
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (t.shape[0], 3, 3):
        raise ValueError(f"cov must have shape ({t.shape[0]}, 3, 3), got {cov.shape}")
    if t.shape[0] > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("covariance times must be strictly increasing")
    iu = ((0, 0, 0, 1, 1, 2), (0, 1, 2, 1, 2, 2))

    def write(fh: TextIO) -> None:
        fh.write(COV_HEADER + "\n")
        for ti, ci in zip(t, cov):
            fh.write(f"{ti:.9f}," + ",".join(f"{v:.12g}" for v in ci[iu]) + "\n")

    _atomic_write(path, write)
