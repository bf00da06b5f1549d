"""Load a trajectory for evaluation from a TUM file or flight ground truth.

Accepted inputs:

* a TUM file (``t x y z qx qy qz qw``, whitespace separated, xyzw on disk);
* a EuRoC ground-truth CSV (``mav0/state_groundtruth_estimate0/data.csv``:
  ``#timestamp [ns], p_RS_R_x [m], ..., q_RS_w, q_RS_x, q_RS_y, q_RS_z, ...``,
  wxyz on disk), read by :func:`vgnav.io.flight_reader.read_groundtruth_csv`;
* a flight directory holding that CSV.

A file is taken as EuRoC CSV when its first line starts with ``#timestamp`` or
its first data line contains a comma; otherwise as TUM.
"""

from __future__ import annotations

from pathlib import Path

from vgnav.errors import FormatError, VgnavError
from vgnav.flight import ns_to_s
from vgnav.io.tum import read_tum
from vgnav.trajectory import Trajectory

GROUNDTRUTH_CSV = Path("mav0") / "state_groundtruth_estimate0" / "data.csv"


def groundtruth_csv_in(flight_dir: Path) -> Path:
    """The ground-truth CSV inside a flight directory (or inside its ``mav0``).

    Raises:
        VgnavError: the directory holds no ground truth.
    """
    for candidate in (flight_dir / GROUNDTRUTH_CSV,
                      flight_dir / GROUNDTRUTH_CSV.relative_to("mav0")):
        if candidate.is_file():
            return candidate
    raise VgnavError(f"{flight_dir}: flight directory has no ground truth "
                     f"(expected {GROUNDTRUTH_CSV})")


def _looks_like_euroc_csv(path: Path) -> bool:
    try:
        with open(path, "r", encoding="utf-8", errors="replace") as fh:
            for i, raw in enumerate(fh):
                line = raw.strip()
                if i == 0 and line.lower().startswith("#timestamp"):
                    return True
                if not line or line.startswith("#"):
                    continue
                return "," in line
    except FileNotFoundError:
        raise VgnavError(f"{path}: no such file or directory") from None
    except OSError as exc:
        raise VgnavError(f"{path}: cannot read ({exc.strerror})") from None
    return False


def _from_groundtruth_csv(path: Path) -> Trajectory:
    from vgnav.io.flight_reader import read_groundtruth_csv  # the flight reader's parser

    gt = read_groundtruth_csv(path)
    try:
        # Absolute seconds: the clock of TUM files written by vgnav.
        return Trajectory(t=ns_to_s(gt.stamps_ns), p=gt.p, q_wxyz=gt.q_wxyz, v=gt.v)
    except ValueError as exc:
        raise FormatError(path, f"invalid ground truth: {exc}") from None


def load_trajectory(path: str | Path) -> Trajectory:
    """Read a trajectory from a TUM file, a EuRoC ground-truth CSV or a flight directory.

    Args:
        path: the file or flight directory.

    Returns:
        The trajectory (times in float seconds; for EuRoC ground truth the
        absolute ``stamps_ns`` converted to seconds; quaternions wxyz).

    Raises:
        VgnavError: missing path, a directory without ground truth.
        FormatError: a malformed file.
    """
    path = Path(path)
    if path.is_dir():
        return _from_groundtruth_csv(groundtruth_csv_in(path))
    if not path.exists():
        raise VgnavError(f"{path}: no such file or directory")
    if _looks_like_euroc_csv(path):
        return _from_groundtruth_csv(path)
    return read_tum(path)
