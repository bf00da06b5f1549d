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
import statistics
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

    @staticmethod
    def block_start_value(block: StateBlock, samples: list, prior, t0: float) -> tuple[float, ...] | None:
        """Start value of the barometer bias: the median of ``altitude - start height``
        over the samples of the last second before the start (``prior``'s position up
        axis, from the fixes). A barometer referenced elsewhere (QNH, a 60 m offset) then
        starts consistent instead of fighting a 3 m prior; None without samples."""
        z0 = float(np.asarray(prior.world_T_body, float)[2, 3])
        win = sorted((m for m in samples if isinstance(m, BaroAltitude) and t0 - 1.0 <= m.t <= t0),
                     key=lambda m: m.t)
        if block is not BARO_BIAS or not win:
            return None
        alts = np.array([m.altitude for m in win])
        # the level at t0: after the last jump of the raw series inside the window (the
        # monitor's raw-jump test takes the level at t0 as its reference too)
        jumps = np.flatnonzero(np.abs(np.diff(alts)) > BaroStepMonitor.JUMP_MIN_M)
        if jumps.size:
            alts = alts[jumps[-1] + 1:]
        return (float(np.median(alts)) - z0,)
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
    ``max(5 sigma, 3 m)`` for 1 s (sigma: the measured innovation spread once known, see
    :meth:`_reference_sigma`). Samples that exceed are *withheld* from the estimator
    meanwhile (so it cannot follow the step); the step is a ``fault_baro`` event. A jump
    of the raw series between two samples (:meth:`_raw_jump`) is removed from every
    later sample; a step seen only in the innovations is flagged, not subtracted (the
    bias state's random walk absorbs it), and so is a step below ~3 m or 5 sigma.
    See docs/faults.md.
    """

    #: smallest step the innovation detector declares [m]
    DETECTOR_MIN_STEP_M = 5.0
    #: accepted innovations kept for the spread (about 5 s at 20 Hz), and the least needed
    SPREAD_WINDOW = 100
    SPREAD_MIN = 20
    #: the spread is used only while the vertical position sigma is below this [m] (aided)
    SPREAD_MAX_COV_SIGMA = 5.0
    #: ... and only while a fix or landmark pose was used in the last this many seconds
    SPREAD_MAX_UNAIDED_S = 3.0
    #: samples withheld without a declared step for longer than this [s] are accepted
    #: again (and the spread forgotten): the prediction, not the barometer, has moved
    MAX_WITHHOLD_S = 3.0
    #: consecutive samples at most this far apart are checked for a raw jump [s] (the
    #: first after the start may follow the last before it by one fix delay)
    JUMP_MAX_DT_S = 1.0
    #: smallest raw jump [m] (with ``5 sqrt(2) sigma``; the detector's ``min_step_m``)
    JUMP_MIN_M = 3.0

    def __init__(self) -> None:
        from collections import deque

        from vgnav.estimation.faults import BaroStepConfig, BaroStepDetector  # numpy-only; at run time

        # 5 m, not the detector's 3 m: on clean aggressive turns (2-3 g) the prediction's
        # altitude drifts 4-5 m from the barometer for seconds, which a 3 m floor declared
        # a step (7-12 % of the states flagged fault_baro on clean flights). A raw jump of
        # the series is still found from 3 m (JUMP_MIN_M).
        self.detector = BaroStepDetector(BaroStepConfig(min_step_m=self.DETECTOR_MIN_STEP_M))
        self.withheld = 0
        self._accepted: deque = deque(maxlen=self.SPREAD_WINDOW)
        self._withheld_since: float | None = None
        self._spread: float | None = None   # cached robust spread of the accepted innovations [m]
        self._since_spread = 0
        self._prev: tuple[float, float] | None = None  # (t, raw altitude) of the previous sample
        self._jump_m = 0.0                              # sum of the raw jumps found so far [m]
        self._rates: deque = deque(maxlen=5)            # climb rates of the last normal intervals [m/s]
        self._last_jump_t = -math.inf                   # capture time of the newest raw jump [s]

    def _reference_sigma(self, ctx) -> float:
        """Sigma [m] of the predicted altitude as the baro sees it.

        The position's vertical sigma alone overstates it: the barometer pins altitude
        *plus bias* far tighter (2 m of position sigma let a 10 m step through a 5-sigma
        test and tilt the filter). Once enough samples were accepted, the robust spread of
        their innovations (1.4826 MAD, the measured innovation sigma) is used instead
        (no smaller than 0.5 m, and never larger than the covariance's value) -- only while
        fixes aid the estimate (``ctx.seconds_unaided``): only they can tell a baro step from
        a drifting prediction.
        """
        cov_sigma = float(max(ctx.sigma_p[2], 0.5))
        if (len(self._accepted) < self.SPREAD_MIN or cov_sigma > self.SPREAD_MAX_COV_SIGMA
                or not ctx.seconds_unaided <= self.SPREAD_MAX_UNAIDED_S):
            # not enough history, or no recent fix: the barometer is then the only vertical
            # reference and a jump of the *prediction* (a relinearisation in dead reckoning)
            # must not lock it out; the covariance decides
            return cov_sigma
        if self._spread is None or self._since_spread >= 10:  # refreshed every 10 accepted samples
            e = np.asarray(self._accepted, float)
            self._spread = 1.4826 * float(np.median(np.abs(e - np.median(e))))
            self._since_spread = 0
        return float(min(cov_sigma, max(self._spread, 0.5)))

    def prime(self, samples: list, t0: float) -> list:
        """The samples that arrived before the estimator started, its first state at ``t0``
        [s]: they run through the raw-jump test in capture order, so a step between ``t0``
        and the start (one fix delay, or a whole initialisation window for the
        smoothers) is removed from the later samples; jumps before ``t0`` are not (the
        level at ``t0`` is the reference). Returns the fault events of those jumps."""
        events = []
        for m in sorted((m for m in samples if isinstance(m, BaroAltitude)), key=lambda m: m.t):
            ev = self._raw_jump(m)
            if m.t <= t0:
                self._jump_m = 0.0
            elif ev is not None:
                events.append(ev)
        return events

    def _raw_jump(self, m: "BaroAltitude"):
        """A discontinuity of the raw series itself: a FaultEvent, or None.

        Consecutive samples (<= ``JUMP_MAX_DT_S`` apart) may differ by the series' own
        recent climb rate times their interval plus noise; a change beyond
        ``max(min_step_m, 5 sqrt(2) sigma)`` is a step of the sensor. Needs no baseline, so
        it also isolates a step in the first second after start-up, before the
        innovation detector has one; the jump is removed from every later sample.
        """
        from vgnav.estimation.health import FaultEvent

        prev, self._prev = self._prev, (float(m.t), float(m.altitude))
        if prev is None or not (0.0 < m.t - prev[0] <= self.JUMP_MAX_DT_S):
            self._rates.clear()
            return None
        dt = float(m.t) - prev[0]
        # the series' own recent climb rate (median of the last intervals): independent of
        # the estimate, so a diverging prediction cannot make every sample look like a jump
        rate = float(statistics.median(self._rates)) if self._rates else 0.0  # 5 values: no numpy call
        jump = float(m.altitude) - prev[1] - rate * dt
        cfg = self.detector.cfg
        if abs(jump) <= max(self.JUMP_MIN_M, 5.0 * math.sqrt(2.0) * max(float(m.sigma), cfg.baro_sigma)):
            self._rates.append((float(m.altitude) - prev[1]) / dt)
            return None
        self._jump_m += jump
        return FaultEvent("baro", prev[0], float(m.t), 1,
                          f"barometer step {jump:+.1f} m between two samples {dt:.3g} s apart (raw jump); "
                          f"later samples corrected by {-self._jump_m:+.1f} m")

    accepts_no_context = True  # the raw-jump test needs no prediction

    def check(self, m: "BaroAltitude", ctx) -> tuple["BaroAltitude | None", object]:
        d = self.detector
        jump_event = self._raw_jump(m)
        raw = m.altitude - self._jump_m
        if ctx is None:  # no state in the back-end yet: only the raw-jump correction
            out = m if raw == m.altitude else BaroAltitude(t=m.t, altitude=raw, sigma=m.sigma, arrival=m.arrival)
            return out, jump_event
        sigma_ref = self._reference_sigma(ctx)
        step = d.update(m.t, raw, float(ctx.p_world[2]), sigma_ref)
        if jump_event is not None:
            self._last_jump_t = float(m.t)
        if step is None and jump_event is not None:
            step_fault = jump_event
        elif step is not None and not (step.t_step_estimate - 2.0 <= self._last_jump_t <= m.t):
            # the innovations moved but the series did not jump: the *estimate's* altitude
            # drifted (measured: 4.9 m for 9 s in clean 2-3 g turns while the barometer stayed
            # within 0.5 m of the truth) -- not a barometer fault, so not flagged
            step_fault = None
        else:
            step_fault = step.fault if step is not None else None
        # Only raw jumps are corrected (``raw``): a step the innovation detector declares is
        # not subtracted -- subtracting it let the detector chase a drifting prediction in
        # ~3 m "steps" and turned the barometer into an echo of the estimate (a -10 m offset
        # before start-up: filter 338 m). The bias state absorbs it.
        if d.baseline is not None and step is None:
            cfg = d.cfg
            e = raw - float(ctx.p_world[2]) - d.baseline   # innovation against the tracked bias
            thr = max(cfg.n_sigma * math.hypot(cfg.baro_sigma, sigma_ref), cfg.min_step_m)
            if abs(e) > thr:
                if self._withheld_since is None:
                    self._withheld_since = float(m.t)
                if m.t - self._withheld_since <= self.MAX_WITHHOLD_S:
                    self.withheld += 1
                    return None, step_fault
                self._accepted.clear()  # give up withholding: the covariance decides again
                self._spread = None
            else:
                self._withheld_since = None
                self._accepted.append(e)
                self._since_spread += 1
        if step is not None:
            self._withheld_since = None
        if raw != m.altitude and impossible_mask(np.array([raw]))[0]:
            self.withheld += 1  # a jump "correction" beyond physics: the series was misread
            return None, step_fault
        out = m if raw == m.altitude else BaroAltitude(t=m.t, altitude=raw, sigma=m.sigma, arrival=m.arrival)
        return out, step_fault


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


def faults(baro: BaroData, ctx: StreamContext) -> list:
    """One ``baro_impossible`` event per run of impossible samples (dropped by
    :func:`measurements`), so the states there are flagged (faults case A10d)."""
    from vgnav.estimation.health import FaultEvent
    from vgnav.estimation.imu_quality import index_runs  # numpy-only

    tb = ns_to_s(baro.stamps_ns, ctx.t0_ns)
    return [FaultEvent("baro_impossible", float(tb[max(lo - 1, 0)]), float(tb[min(hi + 1, tb.size - 1)]),
                       int(hi - lo + 1), f"baro0: altitude {float(baro.altitude[lo])!r} m outside "
                       f"[{ALTITUDE_RANGE[0]:g}, {ALTITUDE_RANGE[1]:g}] m or not finite; dropped")
            for lo, hi in index_runs(impossible_mask(baro.altitude))]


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
                      sim_sensor_id=SIM_SENSOR_ID, blocks=(BARO_BIAS,), faults=faults)
