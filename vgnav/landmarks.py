"""Known ground landmarks: the shipped AFRC helipad table and ``landmarks.csv`` I/O.

``landmarks.csv`` (in a flight directory) holds one landmark a row with the
header ``name,lat,lon,alt``: a unique non-empty name, WGS84 latitude and
longitude [deg] and ellipsoidal height [m]. It is read into and written from
:class:`vgnav.flight.Landmarks`.

The AFRC helipad table (``data/afrc_helipad.csv``, installed as the package
``vgnav._data``) is Table 2 of the VAL COPOSIT-EKF paper: 20 cones and marking
corners of the NASA Armstrong (AFRC) helipad with their latitude/longitude and
the paper's East/North coordinates about the helipad centre. See
``data/README.md``.
"""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from vgnav.errors import FormatError
from vgnav.flight import GeodeticOrigin, Landmarks
from vgnav.geo import LocalFrame

__all__ = [
    "AFRC_HELIPAD_ELLIPSOIDAL_HEIGHT_M",
    "AfrcTable",
    "LANDMARKS_CSV_COLUMNS",
    "afrc_helipad_centre",
    "afrc_landmarks",
    "landmarks_enu",
    "load_afrc_helipad",
    "read_landmarks_csv",
    "write_landmarks_csv",
]

AFRC_HELIPAD_ELLIPSOIDAL_HEIGHT_M = 668.0
"""Assumed WGS84 ellipsoidal height of the AFRC helipad surface [m].

The paper gives no heights. This is an assumption: the helipad sits at the edge
of Rogers Dry Lake at about 2300 ft (701 m) above mean sea level, and the geoid
undulation there is about -33 m, so h = H + N ~ 701 - 33 = 668 m. All landmarks
are taken to lie on flat ground at this height. An error of a few metres here
shifts every landmark together and barely changes the horizontal ENU geometry
(well under 1 mm over the 80 m helipad).
"""

LANDMARKS_CSV_COLUMNS: tuple[str, ...] = ("name", "lat", "lon", "alt")
"""Header of a flight directory's ``landmarks.csv``."""

_AFRC_CSV_NAME = "afrc_helipad.csv"
_AFRC_COLUMNS = ("name", "abbreviation", "lat", "lon", "east_paper", "north_paper")


@dataclass(frozen=True)
class AfrcTable:
    """The AFRC helipad landmark table (paper Table 2), one entry per landmark.

    Attributes:
        names: descriptive names (``"TLOF Cone 1"``).
        abbreviations: identifiers (``"TLOF_1"``, ``"LIC_1"``, ``"FATO_NE"``, ``"SA_NE"``).
        lat: (N,) WGS84 latitude [deg].
        lon: (N,) WGS84 longitude [deg].
        east_paper: (N,) the paper's East coordinate about the helipad centre [m].
        north_paper: (N,) the paper's North coordinate about the helipad centre [m].
    """

    names: tuple[str, ...]
    abbreviations: tuple[str, ...]
    lat: np.ndarray
    lon: np.ndarray
    east_paper: np.ndarray
    north_paper: np.ndarray

    def index(self, abbreviation: str) -> int:
        """Row of the landmark called ``abbreviation`` (``KeyError`` if absent)."""
        try:
            return self.abbreviations.index(abbreviation)
        except ValueError:
            raise KeyError(f"no AFRC landmark {abbreviation!r}; known: "
                           f"{', '.join(self.abbreviations)}") from None


# --------------------------------------------------------------------------- parsing helpers


def _parse_float(text: str, path: Path, line: int, field: str) -> float:
    """A finite float from a CSV field, or a FormatError naming file, line and field."""
    try:
        value = float(text)
    except ValueError:
        raise FormatError(path, f"expected a number, got {text!r}", line=line,
                          field=field) from None
    if not math.isfinite(value):
        raise FormatError(path, f"expected a finite number, got {text!r}", line=line, field=field)
    return value


def _check_lat_lon(lat: float, lon: float, path: Path, line: int) -> None:
    if not -90.0 <= lat <= 90.0:
        raise FormatError(path, f"latitude must be in [-90, 90] deg, got {lat!r}",
                          line=line, field="lat")
    if not -180.0 <= lon <= 180.0:
        raise FormatError(path, f"longitude must be in [-180, 180] deg, got {lon!r}",
                          line=line, field="lon")


def _read_rows(path: Path, text: str, columns: tuple[str, ...]
               ) -> list[tuple[int, dict[str, str]]]:
    """Parse CSV text with a required header; return (line number, row) pairs.

    Blank lines are skipped. Extra columns are not allowed (they would most
    likely be a typo of a required one).
    """
    reader = csv.reader(io.StringIO(text, newline=""))
    header: list[str] | None = None
    rows: list[tuple[int, dict[str, str]]] = []
    try:
        for record in reader:
            line = reader.line_num
            if not record or all(not f.strip() for f in record):
                continue
            if header is None:
                header = [h.strip() for h in record]
                missing = [c for c in columns if c not in header]
                if missing:
                    raise FormatError(path, f"missing column(s) {', '.join(missing)}; expected "
                                      f"header '{','.join(columns)}', got '{','.join(header)}'",
                                      line=line, field=missing[0])
                extra = [h for h in header if h not in columns]
                if extra:
                    raise FormatError(path, f"unexpected column(s) {', '.join(extra)}; expected "
                                      f"header '{','.join(columns)}'", line=line, field=extra[0])
                if len(set(header)) != len(header):
                    raise FormatError(path, "duplicate column in header", line=line)
                continue
            if len(record) != len(header):
                raise FormatError(path, f"expected {len(header)} fields "
                                  f"({','.join(header)}), got {len(record)}", line=line)
            rows.append((line, {h: f.strip() for h, f in zip(header, record)}))
    except csv.Error as exc:
        raise FormatError(path, f"malformed CSV: {exc}", line=reader.line_num) from None
    if header is None:
        raise FormatError(path, f"empty file; expected header '{','.join(columns)}'")
    return rows


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FormatError(path, "file not found") from None
    except UnicodeDecodeError as exc:
        raise FormatError(path, f"not UTF-8 text ({exc.reason})") from None


# --------------------------------------------------------------------------- AFRC table


def _afrc_csv_text() -> tuple[Path, str]:
    """Locate and read the shipped table: the installed package first, then the source tree."""
    try:
        resource = resources.files("vgnav._data").joinpath(_AFRC_CSV_NAME)
        if resource.is_file():
            return Path(str(resource)), resource.read_text(encoding="utf-8")
    except (ModuleNotFoundError, FileNotFoundError, NotADirectoryError):
        pass
    path = Path(__file__).resolve().parents[1] / "data" / _AFRC_CSV_NAME
    return path, _read_text(path)


def load_afrc_helipad() -> AfrcTable:
    """The AFRC helipad landmark table (paper Table 2, 20 rows), as shipped in ``data/``.

    Raises:
        FormatError: if the shipped file is missing or malformed.
    """
    path, text = _afrc_csv_text()
    rows = _read_rows(path, text, _AFRC_COLUMNS)
    names, abbrevs, values = [], [], []
    for line, row in rows:
        for key in ("name", "abbreviation"):
            if not row[key]:
                raise FormatError(path, "empty value", line=line, field=key)
        nums = [_parse_float(row[k], path, line, k)
                for k in ("lat", "lon", "east_paper", "north_paper")]
        _check_lat_lon(nums[0], nums[1], path, line)
        if row["abbreviation"] in abbrevs:
            raise FormatError(path, f"duplicate abbreviation {row['abbreviation']!r}",
                              line=line, field="abbreviation")
        names.append(row["name"])
        abbrevs.append(row["abbreviation"])
        values.append(nums)
    arr = np.array(values, dtype=float).reshape(-1, 4)
    return AfrcTable(names=tuple(names), abbreviations=tuple(abbrevs),
                     lat=arr[:, 0].copy(), lon=arr[:, 1].copy(),
                     east_paper=arr[:, 2].copy(), north_paper=arr[:, 3].copy())


def afrc_helipad_centre(table: AfrcTable | None = None) -> GeodeticOrigin:
    """The helipad centre used by the paper: mean lat/lon of TLOF cones 1 and 5.

    Cones 1 and 5 are diametrically opposite on the TLOF circle (paper East/North
    (3.64, 7.81) and (-3.64, -7.81)). The height is
    :data:`AFRC_HELIPAD_ELLIPSOIDAL_HEIGHT_M`, an assumption (see there).

    Args:
        table: the table to use (default: :func:`load_afrc_helipad`).
    """
    t = load_afrc_helipad() if table is None else table
    i1, i5 = t.index("TLOF_1"), t.index("TLOF_5")
    return GeodeticOrigin(lat=float((t.lat[i1] + t.lat[i5]) / 2.0),
                          lon=float((t.lon[i1] + t.lon[i5]) / 2.0),
                          alt=AFRC_HELIPAD_ELLIPSOIDAL_HEIGHT_M)


def afrc_landmarks(table: AfrcTable | None = None) -> Landmarks:
    """The AFRC helipad landmarks as :class:`~vgnav.flight.Landmarks`.

    Names are the abbreviations (``TLOF_1`` ... ``SA_SE``); every landmark is on
    flat ground at the centre's assumed ellipsoidal height.

    Args:
        table: the table to use (default: :func:`load_afrc_helipad`).
    """
    t = load_afrc_helipad() if table is None else table
    alt = afrc_helipad_centre(t).alt
    lla = np.column_stack([t.lat, t.lon, np.full(t.lat.shape, alt)])
    return Landmarks(names=t.abbreviations, lla=lla)


# --------------------------------------------------------------------------- landmarks.csv


def read_landmarks_csv(path: str | Path) -> Landmarks:
    """Read a flight directory's ``landmarks.csv`` (header ``name,lat,lon,alt``).

    Args:
        path: the file.

    Returns:
        Landmarks with ``lla`` (N, 3): lat, lon [deg], ellipsoidal alt [m].

    Raises:
        FormatError: naming the file, line and field, for a missing or extra column,
            a wrong field count, an empty or duplicate name, a non-numeric or
            non-finite value, or latitude/longitude out of range.
    """
    p = Path(path)
    rows = _read_rows(p, _read_text(p), LANDMARKS_CSV_COLUMNS)
    names: list[str] = []
    seen: dict[str, int] = {}
    lla: list[list[float]] = []
    for line, row in rows:
        name = row["name"]
        if not name:
            raise FormatError(p, "empty landmark name", line=line, field="name")
        if name in seen:
            raise FormatError(p, f"duplicate landmark name {name!r} (first on line {seen[name]})",
                              line=line, field="name")
        seen[name] = line
        lat = _parse_float(row["lat"], p, line, "lat")
        lon = _parse_float(row["lon"], p, line, "lon")
        alt = _parse_float(row["alt"], p, line, "alt")
        _check_lat_lon(lat, lon, p, line)
        names.append(name)
        lla.append([lat, lon, alt])
    return Landmarks(names=tuple(names), lla=np.array(lla, dtype=float).reshape(-1, 3))


def _check_landmarks(landmarks: Landmarks) -> np.ndarray:
    lla = np.asarray(landmarks.lla, dtype=float)
    if lla.ndim != 2 or lla.shape[1] != 3:
        raise ValueError(f"Landmarks.lla must have shape (N, 3), got {lla.shape}")
    if len(landmarks.names) != lla.shape[0]:
        raise ValueError(f"{len(landmarks.names)} names for {lla.shape[0]} landmarks")
    if not np.all(np.isfinite(lla)):
        raise ValueError("Landmarks.lla must be finite")
    if np.any(np.abs(lla[:, 0]) > 90.0) or np.any(np.abs(lla[:, 1]) > 180.0):
        raise ValueError("Landmarks.lla latitude must be in [-90, 90], longitude in [-180, 180]")
    for name in landmarks.names:
        if not isinstance(name, str) or not name.strip() or name != name.strip() or \
                any(c in name for c in "\r\n"):
            raise ValueError(f"bad landmark name {name!r} (non-empty, no surrounding "
                             "whitespace, no line breaks)")
    if len(set(landmarks.names)) != len(landmarks.names):
        raise ValueError("landmark names must be unique")
    return lla


def write_landmarks_csv(path: str | Path, landmarks: Landmarks) -> None:
    """Write ``landmarks.csv`` atomically (a temp file in the same folder, then a rename).

    Values are written with full float precision (``repr``), so
    :func:`read_landmarks_csv` returns exactly the same numbers.

    Args:
        path: destination file.
        landmarks: names and (N, 3) lat, lon [deg], ellipsoidal alt [m].

    Raises:
        ValueError: if ``landmarks`` is inconsistent (shape, names, non-finite, range).
    """
    p = Path(path)
    lla = _check_landmarks(landmarks)
    buf = io.StringIO(newline="")
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(LANDMARKS_CSV_COLUMNS)
    for name, (lat, lon, alt) in zip(landmarks.names, lla):
        writer.writerow([name, repr(float(lat)), repr(float(lon)), repr(float(alt))])
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(buf.getvalue())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def landmarks_enu(landmarks: Landmarks, frame: LocalFrame) -> np.ndarray:
    """Landmark positions in the ENU world frame of ``frame``.

    Returns:
        (N, 3) array of east, north, up [m].
    """
    lla = np.asarray(landmarks.lla, dtype=float).reshape(-1, 3)
    e, n, u = frame.to_enu(lla[:, 0], lla[:, 1], lla[:, 2])
    return np.column_stack([e, n, u])
