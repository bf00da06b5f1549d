"""The barometer as a sensor plug-in: data, file format, measurement, factor, bias state, simulator.

Convention: barometric *altitude* = height of the body above the geodetic origin's
ellipsoidal height [m] (what a flight's ``mav0/baro0/data.csv`` holds). The sensor's
slow drift is a nuisance state, :data:`BARO_BIAS` (key letter ``z``, 1-D, metres),
carried by every estimator state while barometer measurements are in the stream:

    altitude_measured = p_up(X_i) + z_i + white noise,   z_{j} - z_{i} ~ N(0, rw^2 dt)

Files (docs/flight-format.md): ``mav0/baro0/data.csv`` with header
``#timestamp [ns],altitude [m]`` and an optional ``sensor.yaml``
(``sensor_type: barometer``, ``rate_hz``, ``noise_std`` [m]).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.flight import GeodeticOrigin, ns_to_s
from vgnav.io.csvio import Column, Kind, read_table, write_table
from vgnav.io.sensor_yaml import baro_yaml_text, read_baro_yaml
from vgnav.sensors.base import (Attach, SensorPlugin, StateBlock, StateKeys, StreamContext,
                                SensorSummary, ValueType)
from vgnav.validate import check_shape, check_time, same_length

NAME = "baro"
FOLDER = "baro0"

#: Columns of ``baro0/data.csv`` (canonical names with units; headers are matched loosely).
COLUMNS = (Column("timestamp [ns]", Kind.STAMP), Column("altitude [m]"))
HEADER = "#" + ",".join(c.name for c in COLUMNS)

#: The barometer bias [m]: prior N(0, 3^2), random walk 0.05 m/sqrt(s).
BARO_BIAS = StateBlock(letter="z", dim=1, value_type=ValueType.DOUBLE, prior_mean=(0.0,),
                       prior_sigma=3.0, random_walk=0.05, relinearize_threshold=0.1,
                       description="barometer bias [m] (measured altitude minus true height)")


@dataclass(frozen=True)
class BaroData:
    """Barometric altitude: height above the origin's ellipsoidal height [m].

    Attributes:
        stamps_ns: (N,) int64 [ns].
        altitude: (N,) [m].
        sigma: white-noise standard deviation [m] (from sensor.yaml, if given).
        rate_hz: nominal rate [Hz] (from sensor.yaml, if given).
    """

    stamps_ns: np.ndarray
    altitude: np.ndarray
    sigma: float | None = None
    rate_hz: float | None = None


@dataclass(frozen=True)
class BaroAltitude:
    """One barometric altitude measurement (body height above the origin's ellipsoidal height).

    Attributes:
        t: capture time [s].
        altitude: measured height [m] (includes the sensor's slow drift, estimated as a bias).
        sigma: white-noise standard deviation [m].
        arrival: availability time [s] (None: at capture).
    """

    t: float
    altitude: float
    sigma: float
    arrival: float | None = None

    blocks: ClassVar[tuple[StateBlock, ...]] = (BARO_BIAS,)
    attach: ClassVar[Attach] = Attach.NEAREST_KEYFRAME
    monitor: ClassVar[type] = None  # set below: BaroStepMonitor

    def __post_init__(self) -> None:
        check_time(self.t, self.arrival)
        if not (np.isfinite(self.altitude) and np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError("baro altitude and sigma must be finite, sigma > 0")

    def factor(self, keys: StateKeys) -> Any:
        """:func:`baro_factor` on the state with ``keys``."""
        return baro_factor(keys, self)


class BaroStepMonitor:
    """Barometer steps are a bias jump or a fault, not a reason to tilt the trajectory.

    Per run: each altitude is compared with the estimator's predicted altitude (causal);
    a :class:`~vgnav.estimation.faults.BaroStepDetector` tracks the baro-minus-prediction
    offset (the bias) and declares a step when the innovation exceeds
    ``max(5 sigma, 3 m)`` for 1 s. Samples that exceed are *withheld* from the estimator
    meanwhile (so it cannot follow the step), and once a step is declared every later
    sample is corrected by the accumulated step size; the step is a ``fault_baro`` event.
    A step the detector cannot separate from noise (below ~3 m or 5 sigma) is left to the
    bias state's random walk. See docs/faults.md.
    """

    def __init__(self) -> None:
        from vgnav.estimation.faults import BaroStepDetector  # numpy-only; imported at run time

        self.detector = BaroStepDetector()
        self.withheld = 0

    def check(self, m: "BaroAltitude", ctx) -> tuple["BaroAltitude | None", object]:
        d = self.detector
        sigma_ref = float(max(ctx.sigma_p[2], 0.5))
        step = d.update(m.t, m.altitude, float(ctx.p_world[2]), sigma_ref)
        corrected = m.altitude - d.correction_m
        if d.baseline is not None and step is None:
            cfg = d.cfg
            e = m.altitude - float(ctx.p_world[2]) - d.baseline   # innovation against the tracked bias
            thr = max(cfg.n_sigma * math.hypot(cfg.baro_sigma, sigma_ref), cfg.min_step_m)
            if abs(e) > thr:
                self.withheld += 1
                return None, None
        out = m if d.correction_m == 0.0 else BaroAltitude(t=m.t, altitude=corrected, sigma=m.sigma,
                                                             arrival=m.arrival)
        return out, (step.fault if step is not None else None)


BaroAltitude.monitor = BaroStepMonitor


# GTSAM's BarometricFactor takes a pressure [kPa] and converts it to a height
# with a standard-atmosphere formula; we hand it the pressure that maps exactly
# to our altitude, so its C++ implementation (with bias key) can be used.
def altitude_to_kpa(h: float) -> float:
    """Inverse of ``gtsam.BarometricFactor.heightOut``: pressure [kPa] for height h [m]."""
    return 101.29 * ((288.14 - 0.00649 * h) / 288.08) ** 5.256


def baro_factor(keys: StateKeys, m: BaroAltitude) -> Any:
    """Altitude of the pose plus the barometer bias equals the measured altitude (GTSAM C++)."""
    import gtsam
    return gtsam.BarometricFactor(keys.pose, keys.block(BARO_BIAS), altitude_to_kpa(m.altitude),
                                  gtsam.noiseModel.Isotropic.Sigma(1, m.sigma))


# ------------------------------------------------------------------ files

#: Physically possible barometric altitudes above the origin [m]; a sample outside is impossible.
ALTITUDE_RANGE = (-2_000.0, 20_000.0)
#: Largest share of impossible samples a file may hold; beyond it the file is refused.
IMPOSSIBLE_MAX_FRACTION = 0.10


def impossible_mask(altitude: np.ndarray) -> np.ndarray:
    """(N,) bool: altitude samples that are not finite or outside :data:`ALTITUDE_RANGE`."""
    a = np.asarray(altitude, float)
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(a) | (a < ALTITUDE_RANGE[0]) | (a > ALTITUDE_RANGE[1])


def read_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``baro0/data.csv``: ``(stamps_ns (N,) int64, altitude (N,) [m] above the origin's
    ellipsoidal height)``; stamps strictly increasing.

    A few impossible samples (:func:`impossible_mask`) are kept here and dropped, counted
    and warned about by :func:`measurements`; a file where more than
    :data:`IMPOSSIBLE_MAX_FRACTION` of them are impossible is an error at the first.
    """
    t = read_table(path, COLUMNS, allow_nonfinite=True)
    alt = t.values[:, 0].copy()
    bad = impossible_mask(alt)
    if bad.size and bad.mean() > IMPOSSIBLE_MAX_FRACTION:
        i = int(np.flatnonzero(bad)[0])
        raise FormatError(t.path, f"{int(bad.sum())} of {bad.size} altitudes are impossible (first: "
                                  f"{alt[i]!r}; expected finite and within [{ALTITUDE_RANGE[0]:g}, "
                                  f"{ALTITUDE_RANGE[1]:g}] m of the origin)", line=int(t.lines[i]),
                          field="altitude [m]")
    return t.stamps[:, 0].copy(), alt


def read(sensor_dir: str | Path) -> BaroData:
    """``mav0/baro0``: data.csv and the optional sensor.yaml (rate_hz, noise_std)."""
    d = Path(sensor_dir)
    stamps, alt = read_csv(d / "data.csv")
    rate = sigma = None
    if (d / "sensor.yaml").exists():
        rate, sigma = read_baro_yaml(d / "sensor.yaml")
    return BaroData(stamps_ns=stamps, altitude=alt, sigma=sigma, rate_hz=rate)


def write(sensor_dir: Path, baro: BaroData) -> None:
    """Write ``baro`` into the (new) folder ``sensor_dir``."""
    s = check_shape("baro.stamps_ns", baro.stamps_ns, (None,))
    alt = check_shape("baro.altitude", baro.altitude, (None,))
    same_length("baro", s, alt)
    d = Path(sensor_dir)
    d.mkdir(parents=True)
    write_table(d / "data.csv", HEADER, [(Kind.STAMP, s), (Kind.FLOAT, alt)])
    if baro.sigma is not None or baro.rate_hz is not None:
        (d / "sensor.yaml").write_text(baro_yaml_text(baro.rate_hz, baro.sigma), encoding="utf-8")


def summary(baro: BaroData) -> SensorSummary:
    """What ``vgnav info`` shows."""
    return SensorSummary(stamps_ns=baro.stamps_ns, rate_hz=baro.rate_hz)


# ------------------------------------------------------------------ measurements

@dataclass(frozen=True)
class BaroOptions:
    """How barometer data become measurements.

    Attributes:
        use: feed the barometer to the estimator.
        default_sigma: white-noise sigma when sensor.yaml gives none [m].
    """

    use: bool = True
    default_sigma: float = 0.5


def measurements(baro: BaroData, ctx: StreamContext) -> list[BaroAltitude]:
    """Every sample as a :class:`BaroAltitude` on the estimator clock."""
    opts = ctx.options if ctx.options is not None else BaroOptions()
    if not opts.use:
        return []
    sigma = baro.sigma if baro.sigma is not None else opts.default_sigma
    tb = ns_to_s(baro.stamps_ns, ctx.t0_ns)
    bad = impossible_mask(baro.altitude)
    if bad.any():
        warnings.warn(f"baro0: {int(bad.sum())} impossible altitude sample(s) dropped (outside "
                      f"[{ALTITUDE_RANGE[0]:g}, {ALTITUDE_RANGE[1]:g}] m or not finite)")
    return [BaroAltitude(t=float(tb[k]), altitude=float(baro.altitude[k]), sigma=float(sigma))
            for k in range(tb.size) if not bad[k]]


# ------------------------------------------------------------------ simulator model

#: Sigma [m] written for the exact baro of a ``--noise-free`` flight.
NOMINAL_SIGMA_NOISE_FREE = 0.01
#: The simulator's random stream of the barometer (never reuse an id).
SIM_SENSOR_ID = 2


@dataclass(frozen=True)
class BaroParams:
    """Simulated barometer: white noise plus a first-order Gauss-Markov drift.

    Attributes:
        rate_hz: sample rate [Hz].
        sigma: white noise std [m].
        drift_sigma: stationary std of the Gauss-Markov drift [m].
        drift_tau: drift correlation time [s].
    """

    rate_hz: float = 20.0
    sigma: float = 0.3
    drift_sigma: float = 0.7
    drift_tau: float = 300.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise VgnavError(f"baro rate must be a positive number of Hz, got {self.rate_hz}")
        if not (math.isfinite(self.sigma) and self.sigma > 0.0):
            raise VgnavError(f"baro sigma must be positive [m], got {self.sigma}")
        if not (math.isfinite(self.drift_sigma) and self.drift_sigma >= 0.0):
            raise VgnavError(f"baro drift sigma must be >= 0 [m], got {self.drift_sigma}")
        if not (math.isfinite(self.drift_tau) and self.drift_tau > 0.0):
            raise VgnavError(f"baro drift tau must be positive [s], got {self.drift_tau}")


def baro_altitude(p_W: np.ndarray, origin: GeodeticOrigin) -> np.ndarray:
    """True height above the origin's ellipsoidal height [m] of ENU positions (N, 3)."""
    from vgnav.geo import LocalFrame

    frame = LocalFrame.from_origin(origin)
    p = np.asarray(p_W, dtype=float).reshape(-1, 3)
    _, _, alt = frame.to_geodetic(p[:, 0], p[:, 1], p[:, 2])
    return np.asarray(alt, dtype=float).reshape(-1) - origin.alt


def simulate_baro_noise(n: int, params: BaroParams, rng: np.random.Generator) -> np.ndarray:
    """(n,) baro error [m]: Gauss-Markov drift (drawn first) plus white noise.

    Drift, discretised exactly: d_{k+1} = phi d_k + drift_sigma sqrt(1 - phi^2) n_k,
    phi = exp(-dt / tau), d_0 ~ N(0, drift_sigma^2).
    """
    dt = 1.0 / params.rate_hz
    phi = math.exp(-dt / params.drift_tau)
    drift = np.zeros(n)
    if params.drift_sigma > 0.0 and n:
        e = rng.standard_normal(n)
        drift[0] = params.drift_sigma * e[0]
        q = params.drift_sigma * math.sqrt(1.0 - phi * phi)
        # d_k = phi^k d_0 + sum_j phi^(k-j) q e_j, evaluated with a stable recursion.
        from scipy.signal import lfilter

        drift[1:] = lfilter([q], [1.0, -phi], e[1:], zi=[phi * drift[0]])[0]
    white = rng.standard_normal(n) * params.sigma
    return drift + white


def simulate(ctx: Any, rng: np.random.Generator) -> BaroData:
    """The simulated barometer of a flight (``ctx``: the simulator's ``SimContext``)."""
    params = ctx.config.baro
    offsets = ctx.uniform_offsets_ns(params.rate_hz)
    alt = baro_altitude(ctx.truth.sample(offsets / 1e9).p_W, ctx.origin)
    if ctx.config.noise_free:
        sigma = NOMINAL_SIGMA_NOISE_FREE
    else:
        alt = alt + simulate_baro_noise(alt.shape[0], params, rng)
        sigma = params.sigma
    return BaroData(stamps_ns=offsets + np.int64(ctx.t0_ns), altitude=alt,
                    sigma=float(sigma), rate_hz=float(params.rate_hz))


PLUGIN = SensorPlugin(name=NAME, folder=FOLDER, read=read, write=write, summary=summary,
                      measurements=measurements, options_type=BaroOptions, simulate=simulate,
                      sim_sensor_id=SIM_SENSOR_ID, blocks=(BARO_BIAS,))
