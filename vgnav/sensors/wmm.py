"""The Earth's magnetic field from the World Magnetic Model (NOAA/BGS WMM), via ``pygeomag``.

A thin wrapper: the model itself is the ``pygeomag`` package (a port of NOAA's
reference code with the official coefficient files WMM-2010 ... WMM-2025), imported
lazily inside :func:`earth_field` so that importing :mod:`vgnav.sensors` stays cheap.

Units and frames: the model works in nT and NED (north, east, down); this module
returns microtesla [uT] and also the world ENU vector (east, north, up) that vgnav
uses everywhere. Dates are decimal years; :func:`decimal_year` turns a UNIX stamp
[ns] (what vgnav flights hold) into one.
"""

from __future__ import annotations

import datetime as _dt
import math
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

#: Years the shipped coefficient files cover: WMM-2010 (2010.0) to WMM-2025 (until 2030.0).
WMM_FIRST_YEAR = 2010.0
WMM_LAST_YEAR = 2030.0
#: Altitude range the model accepts [m] (-1 km to 850 km, WGS84 ellipsoidal).
WMM_ALT_RANGE_M = (-1000.0, 850_000.0)

__all__ = ["EarthField", "WMM_FIRST_YEAR", "WMM_LAST_YEAR", "decimal_year", "earth_field", "ned_to_enu"]


@dataclass(frozen=True)
class EarthField:
    """The main geomagnetic field at one place and date.

    Attributes:
        north, east, down: field components [uT] (NED, as the model gives them).
        declination_deg: angle of the horizontal field east of true north [deg].
        inclination_deg: dip below the horizontal [deg] (positive: field points down).
        strength_ut: total intensity |B| [uT].
        model: the coefficient set used (e.g. ``"WMM-2020"``).
        year: the decimal year evaluated (after any clamping to the model's span).
        blackout: horizontal intensity under 2 uT (near a magnetic pole: no usable heading).
    """

    north: float
    east: float
    down: float
    declination_deg: float
    inclination_deg: float
    strength_ut: float
    model: str
    year: float
    blackout: bool = False

    @property
    def enu(self) -> np.ndarray:
        """(3,) the field in world ENU [uT]: (east, north, up = -down)."""
        return ned_to_enu(np.array([self.north, self.east, self.down]))

    @property
    def horizontal_ut(self) -> float:
        """Horizontal intensity [uT] (what gives a heading)."""
        return math.hypot(self.north, self.east)


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """(..., 3) NED vectors as ENU: (east, north, -down)."""
    v = np.asarray(v_ned, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def decimal_year(stamp_ns: int) -> float:
    """UNIX time [ns since 1970-01-01 UTC] as a decimal year (2023.87...)."""
    t = _dt.datetime.fromtimestamp(int(stamp_ns) / 1e9, tz=_dt.timezone.utc)
    start = _dt.datetime(t.year, 1, 1, tzinfo=_dt.timezone.utc)
    end = _dt.datetime(t.year + 1, 1, 1, tzinfo=_dt.timezone.utc)
    return t.year + (t - start).total_seconds() / (end - start).total_seconds()


def earth_field(lat: float, lon: float, alt_m: float, year: float) -> EarthField:
    """The WMM field at WGS84 ``lat``/``lon`` [deg], ellipsoidal height ``alt_m`` [m], ``year``.

    A year outside the shipped coefficients (2010.0-2030.0) is clamped to the nearest
    covered date with a warning (a flight whose stamps are not UNIX time, e.g. time
    since boot, lands in 1970: its field is then the 2010 one, a few degrees off).
    """
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0 and math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"latitude/longitude out of range: {lat}, {lon}")
    if not (math.isfinite(alt_m) and WMM_ALT_RANGE_M[0] <= alt_m <= WMM_ALT_RANGE_M[1]):
        raise ValueError(f"altitude {alt_m} m outside the model's range {WMM_ALT_RANGE_M} m")
    y = float(year)
    if not (math.isfinite(y) and WMM_FIRST_YEAR <= y < WMM_LAST_YEAR):
        clamped = min(max(y if math.isfinite(y) else WMM_FIRST_YEAR, WMM_FIRST_YEAR), WMM_LAST_YEAR - 1e-6)
        warnings.warn(f"date {y:.2f} is outside the World Magnetic Model's span "
                      f"{WMM_FIRST_YEAR:.0f}-{WMM_LAST_YEAR:.0f} (stamps not UNIX time?); "
                      f"using the field of {clamped:.2f}")
        y = clamped
    return _earth_field(float(lat), float(lon), float(alt_m), y)


@lru_cache(maxsize=64)
def _earth_field(lat: float, lon: float, alt_m: float, year: float) -> EarthField:
    from pygeomag import GeoMag  # the model: imported only when a field is needed

    gm = GeoMag(base_year=int(math.floor(year)))
    r = gm.calculate(glat=lat, glon=lon, alt=alt_m / 1000.0, time=year)  # alt in km; results in nT
    return EarthField(north=r.x / 1000.0, east=r.y / 1000.0, down=r.z / 1000.0,
                      declination_deg=float(r.d), inclination_deg=float(r.i), strength_ut=r.f / 1000.0,
                      model=str(gm.model), year=year, blackout=bool(r.h < 2000.0))
