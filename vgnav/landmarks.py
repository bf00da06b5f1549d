"""Known ground landmarks: the shipped AFRC helipad table and ``landmarks.csv`` I/O.

``landmarks.csv`` (in a flight directory) holds one landmark a row with the
header ``name,lat,lon,alt``: a unique non-empty name, WGS84 latitude and
longitude [deg] and ellipsoidal height [m]. It is read into and written from
:class:`vgnav.flight.Landmarks` by :func:`read_landmarks_csv` and
:func:`write_landmarks_csv`, which are the flight directory's own reader and
writer (:mod:`vgnav.io.flight_reader`, :mod:`vgnav.io.flight_writer`),
re-exported here.

The AFRC helipad table (``data/afrc_helipad.csv``, installed as the package
``vgnav._data``) is Table 2 of the VAL COPOSIT-EKF paper: 20 cones and marking
corners of the NASA Armstrong (AFRC) helipad with their latitude/longitude and
the paper's East/North coordinates about the helipad centre. See
``data/README.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from vgnav.flight import GeodeticOrigin, Landmarks
from vgnav.geo import LocalFrame
from vgnav.io.csvio import Column, Kind, Table, check_range, check_unique, read_table
from vgnav.io.flight_reader import LANDMARK_COLUMNS, read_landmarks_csv
from vgnav.io.flight_writer import write_landmarks_csv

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

LANDMARKS_CSV_COLUMNS: tuple[str, ...] = tuple(c.name for c in LANDMARK_COLUMNS)
"""Header of a flight directory's ``landmarks.csv`` (``name,lat,lon,alt``)."""

_AFRC_CSV_NAME = "afrc_helipad.csv"
_AFRC_COLUMNS = (Column("name", Kind.TEXT), Column("abbreviation", Kind.TEXT), Column("lat"),
                 Column("lon"), Column("east_paper"), Column("north_paper"))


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


# --------------------------------------------------------------------------- AFRC table


def _read_afrc_csv() -> Table:
    """Read the shipped table: the installed package first, then the source tree."""
    try:
        resource = resources.files("vgnav._data").joinpath(_AFRC_CSV_NAME)
        if resource.is_file():
            with resources.as_file(resource) as path:
                return read_table(path, _AFRC_COLUMNS, any_order=True)
    except (ModuleNotFoundError, FileNotFoundError, NotADirectoryError):
        pass
    return read_table(Path(__file__).resolve().parents[1] / "data" / _AFRC_CSV_NAME,
                      _AFRC_COLUMNS, any_order=True)


def load_afrc_helipad() -> AfrcTable:
    """The AFRC helipad landmark table (paper Table 2, 20 rows), as shipped in ``data/``.

    Raises:
        FormatError: if the shipped file is missing or malformed.
    """
    t = _read_afrc_csv()
    check_range(t, "lat", -90.0, 90.0)
    check_range(t, "lon", -180.0, 180.0)
    check_unique(t, "abbreviation", "abbreviation")
    return AfrcTable(names=t.strings("name"), abbreviations=t.strings("abbreviation"),
                     lat=t.value("lat").copy(), lon=t.value("lon").copy(),
                     east_paper=t.value("east_paper").copy(),
                     north_paper=t.value("north_paper").copy())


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


# --------------------------------------------------------------------------- ENU


def landmarks_enu(landmarks: Landmarks, frame: LocalFrame) -> np.ndarray:
    """Landmark positions in the ENU world frame of ``frame``.

    Returns:
        (N, 3) array of east, north, up [m].
    """
    lla = np.asarray(landmarks.lla, dtype=float).reshape(-1, 3)
    e, n, u = frame.to_enu(lla[:, 0], lla[:, 1], lla[:, 2])
    return np.column_stack([e, n, u])
