"""IMU data quality: impossible samples, clipping, spikes and gaps, found before estimation.

:func:`clean_imu` is a pure function over the IMU arrays of a flight. It returns the
cleaned arrays, the spans the estimator must bridge and one
:class:`~vgnav.estimation.health.FaultEvent` per finding (``fault_<kind>`` health
flags of the states around it). The rules, in the order they are applied (each
threshold is an :class:`ImuQualityConfig` field; docs/estimation.md, "IMU data
quality"):

1. **impossible** (``imu_impossible``): a row with a non-finite value, |gyro| > 1e3 rad/s
   or |accel| > 1e4 m/s^2 (:func:`vgnav.io.flight_reader.impossible_imu_rows`, the
   reader keeps such rows as written) is dropped.
2. **spike** (``imu_spike``): a Hampel filter per axis. A value deviating from the
   median of its +-``spike_half_window`` neighbours (itself included) by more than
   ``max(floor, spike_mad_factor x 1.4826 x MAD)`` of that window is an isolated
   outlier and is replaced by that median (the sample and its other axes are kept).
   Hypothesis: a physical rate or specific force cannot leave its neighbourhood by
   more than the floor (5 rad/s, 50 m/s^2) for one to a few samples and come back;
   vibration (several m/s^2 of noise on an MPU6000-class IMU at 50-200 Hz) stays far
   below the floor and scales the MAD term, ramps and steps leave the median where
   the sample is. A run of up to ``spike_half_window`` outliers is still a spike.
3. **clip** (``imu_clip``): a run of at least ``clip_min_run`` consecutive samples whose
   value on one axis is *identical* (a saturated converter repeats one code) and at
   that axis' extreme magnitude over the flight (within ``clip_extreme_tol``,
   relative, and at least ``clip_level_gyro`` / ``clip_level_accel``: the smallest
   full-scale ranges sold, so a noise-free or quantised signal repeating a small
   value is no clip), or beyond ``gyro_plausible_max`` / ``accel_plausible_max``.
   The rows of the run are dropped: their true value is unknown beyond the range.
4. **gap** (``imu_gap``): consecutive recorded stamps further apart than
   :func:`gap_threshold` (``gap_factor`` x the median sample interval, at least
   ``gap_min``). Nothing is changed: the timeline bridges it (below).

``ImuCleaning.gaps`` lists every span of the *cleaned* stamps longer than the same
threshold, recorded gaps and holes left by dropped rows alike. The timeline
(:mod:`vgnav.estimation.timeline`) finds the same spans from the sample times it is
given, by :func:`find_gaps` and the same defaults, and bridges each one: no state
inside, the zero-order hold of the last sample integrated over it with loosened
noise. Holes shorter than the threshold (a single dropped row) are covered by the
ordinary zero-order hold of the previous sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgnav.estimation.health import FaultEvent
from vgnav.io.flight_reader import impossible_imu_rows

#: A sample interval longer than this many median intervals is a gap.
GAP_FACTOR = 5.0
#: ... and at least this long [s] (0.05 s: 10 samples at 200 Hz).
GAP_MIN_S = 0.05

_AXES = ("gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")
_UNITS = ("rad/s",) * 3 + ("m/s^2",) * 3
#: Rows processed at once by the sliding-window median (bounds memory on long flights).
_CHUNK = 50_000


@dataclass(frozen=True)
class ImuQualityConfig:
    """Thresholds of :func:`clean_imu` (rules in the module docstring).

    Attributes:
        spike_half_window: neighbours on each side in the spike test [samples].
        spike_mad_factor: spike threshold in robust sigmas (1.4826 x MAD) of the window.
        spike_floor_gyro: smallest spike deviation [rad/s].
        spike_floor_accel: smallest spike deviation [m/s^2].
        clip_min_run: shortest run of identical values that is a clip [samples].
        clip_extreme_tol: relative tolerance of "at the axis' extreme magnitude".
        clip_level_gyro: smallest |value| of a gyro clip [rad/s] (a +-125 deg/s range is 2.18 rad/s).
        clip_level_accel: smallest |value| of an accelerometer clip [m/s^2] (+-2 g is 19.6 m/s^2).
        gyro_plausible_max: a run of identical values beyond it is a clip anywhere [rad/s].
        accel_plausible_max: the same for the accelerometer [m/s^2].
        gap_factor: a gap is longer than this many median sample intervals ...
        gap_min: ... and than this [s].
    """

    spike_half_window: int = 5
    spike_mad_factor: float = 8.0
    spike_floor_gyro: float = 5.0
    spike_floor_accel: float = 50.0
    clip_min_run: int = 3
    clip_extreme_tol: float = 1e-3
    clip_level_gyro: float = 2.0
    clip_level_accel: float = 19.0
    gyro_plausible_max: float = 30.0
    accel_plausible_max: float = 150.0
    gap_factor: float = GAP_FACTOR
    gap_min: float = GAP_MIN_S

    def __post_init__(self) -> None:
        if self.spike_half_window < 1 or self.clip_min_run < 2:
            raise ValueError("spike_half_window must be >= 1 and clip_min_run >= 2")
        for name in ("spike_mad_factor", "spike_floor_gyro", "spike_floor_accel", "clip_level_gyro",
                     "clip_level_accel", "gyro_plausible_max", "accel_plausible_max", "gap_factor", "gap_min"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if not (0.0 <= self.clip_extreme_tol < 1.0):
            raise ValueError(f"clip_extreme_tol must be in [0, 1), got {self.clip_extreme_tol!r}")


@dataclass(frozen=True)
class ImuCleaning:
    """Result of :func:`clean_imu`.

    Attributes:
        t: (M,) cleaned sample times [s] (impossible and clipped rows dropped).
        gyro, accel: (M, 3) cleaned samples (spikes replaced by their neighbours' median).
        gaps: ((t0, t1), ...) spans of the cleaned stamps the estimator must bridge: t0 and
            t1 are consecutive cleaned samples further apart than ``gap_threshold``.
        faults: the findings (kinds ``imu_gap``, ``imu_clip``, ``imu_spike``, ``imu_impossible``).
        dropped: (N,) bool over the input rows, True for a dropped row.
        spikes: number of input rows with at least one replaced value.
        gap_threshold: the gap threshold used [s].
    """

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    gaps: tuple[tuple[float, float], ...]
    faults: tuple[FaultEvent, ...]
    dropped: np.ndarray
    spikes: int
    gap_threshold: float

    def summary(self) -> dict[str, str]:
        """One line per fault kind found (count and what was done), for warnings."""
        out: dict[str, str] = {}
        for kind, what in (("imu_impossible", "impossible sample(s) (non-finite or beyond 1e3 rad/s, "
                                              "1e4 m/s^2) dropped"),
                           ("imu_clip", "clipped sample(s) (saturation plateau) dropped, the span bridged"),
                           ("imu_spike", "spike sample(s) replaced by their neighbours' median"),
                           ("imu_gap", "gap(s) in the IMU stamps bridged with loosened IMU noise")):
            evs = [e for e in self.faults if e.kind == kind]
            if not evs:
                continue
            n = sum(e.count for e in evs)
            if kind == "imu_gap":
                longest = max(e.t_end - e.t_start for e in evs)
                line = f"IMU: {len(evs)} {what} (longest {longest:.3g} s, about {n} samples missing)"
            else:
                line = f"IMU: {n} {what} in {len(evs)} event(s)"
            first = evs[0]
            out[kind] = f"{line}; first at {first.t_start:.3f} s: {first.detail}"
        return out


def median_interval(t: np.ndarray) -> float:
    """Median interval of sample times ``t`` [s] (inf with fewer than two samples)."""
    t = np.asarray(t, float).reshape(-1)
    return float(np.median(np.diff(t))) if t.size >= 2 else float("inf")


def gap_threshold(dt_nominal: float, factor: float = GAP_FACTOR, minimum: float = GAP_MIN_S) -> float:
    """Sample intervals longer than this are gaps [s]: ``max(factor x dt_nominal, minimum)``."""
    return max(factor * float(dt_nominal), float(minimum))


def find_gaps(t: np.ndarray, threshold: float) -> tuple[tuple[float, float], ...]:
    """((t_k, t_k+1), ...) of consecutive sample times further apart than ``threshold``."""
    t = np.asarray(t, float).reshape(-1)
    if t.size < 2:
        return ()
    k = np.flatnonzero(np.diff(t) > threshold)
    return tuple((float(t[i]), float(t[i + 1])) for i in k)


def index_runs(mask: np.ndarray, join: int = 1) -> list[tuple[int, int]]:
    """[(first, last), ...] index runs of True in ``mask``; runs closer than ``join`` merge."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > join)
    starts = np.r_[idx[0], idx[breaks + 1]]
    ends = np.r_[idx[breaks], idx[-1]]
    return list(zip(starts.tolist(), ends.tolist()))


def _hampel(x: np.ndarray, half: int, factor: float, floor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(outlier mask (N, A), window medians (N, A)) of a Hampel filter over the rows of ``x``."""
    n = x.shape[0]
    if n < 2 * half + 1:
        return np.zeros(x.shape, bool), x.copy()
    pad = np.pad(x, ((half, half), (0, 0)), mode="reflect")
    out = np.zeros(x.shape, bool)
    med = np.empty_like(x)
    for lo in range(0, n, _CHUNK):
        hi = min(n, lo + _CHUNK)
        win = np.lib.stride_tricks.sliding_window_view(pad[lo:hi + 2 * half], 2 * half + 1, axis=0)  # (m, A, W)
        m = np.median(win, axis=2)
        mad = np.median(np.abs(win - m[:, :, None]), axis=2)
        dev = np.abs(x[lo:hi] - m)
        out[lo:hi] = dev > np.maximum(floor[None, :], factor * 1.4826 * mad)
        med[lo:hi] = m
    return out, med


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def clean_imu(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, rate_hz: float | None = None,
              cfg: ImuQualityConfig = ImuQualityConfig()) -> ImuCleaning:
    """Drop impossible and clipped IMU samples, replace spikes, find gaps (module docstring).

    Args:
        t: (N,) sample times [s], strictly increasing (the reader refuses anything else).
        gyro: (N, 3) angular rate [rad/s]. accel: (N, 3) specific force [m/s^2].
        rate_hz: nominal rate (sensor.yaml); used only when fewer than two samples give
            no median interval.
        cfg: thresholds.

    Returns:
        :class:`ImuCleaning` (the inputs are not modified).
    """
    t = np.asarray(t, float).reshape(-1)
    g = np.asarray(gyro, float).reshape(-1, 3)
    a = np.asarray(accel, float).reshape(-1, 3)
    if not (t.size == g.shape[0] == a.shape[0]):
        raise ValueError(f"IMU arrays differ in length: t {t.shape}, gyro {g.shape}, accel {a.shape}")
    if t.size >= 2 and not np.all(np.diff(t) > 0):
        raise ValueError("IMU times must be strictly increasing")
    dt = median_interval(t)
    if not np.isfinite(dt) and rate_hz:
        dt = 1.0 / float(rate_hz)
    thr = gap_threshold(dt if np.isfinite(dt) else 0.0, cfg.gap_factor, cfg.gap_min)
    faults: list[FaultEvent] = []

    # 1. gaps of the recorded stamps (reported; bridged by the timeline)
    for t0, t1 in find_gaps(t, thr):
        missing = max(int(round((t1 - t0) / dt)) - 1, 1) if np.isfinite(dt) and dt > 0 else 1
        faults.append(FaultEvent("imu_gap", t0, t1, missing,
                                 f"no IMU sample for {t1 - t0:.3g} s (median interval {dt:.3g} s); the zero-order "
                                 "hold of the last sample bridges it with loosened noise"))

    # 2. impossible rows
    bad = impossible_imu_rows(g, a)
    for i0, i1 in index_runs(bad):
        row = np.r_[g[i0], a[i0]]
        with np.errstate(invalid="ignore"):
            c = int(np.nanargmax(np.where(np.isfinite(row), np.abs(row), np.inf)))
        faults.append(FaultEvent("imu_impossible", float(t[i0]), float(t[i1]), i1 - i0 + 1,
                                 f"{_AXES[c]} = {float(row[c])!r} {_UNITS[c]} (non-finite or beyond 1e3 rad/s, "
                                 "1e4 m/s^2); dropped"))
    keep = ~bad
    x = np.hstack([g, a])[keep]
    tk = t[keep]
    idx = np.flatnonzero(keep)  # input row of each kept row

    # 3. spikes (Hampel filter), replaced by the window median
    floor = np.array([cfg.spike_floor_gyro] * 3 + [cfg.spike_floor_accel] * 3)
    spike, med = _hampel(x, cfg.spike_half_window, cfg.spike_mad_factor, floor)
    spike_rows = spike.any(axis=1)
    for r0, r1 in index_runs(spike_rows, join=cfg.spike_half_window):
        sub = spike[r0:r1 + 1]
        rows = int(sub.any(axis=1).sum())
        axes = ", ".join(f"{_AXES[j]}: {int(sub[:, j].sum())} sample(s)" for j in range(6) if sub[:, j].any())
        r, j = np.argwhere(sub)[0]
        faults.append(FaultEvent("imu_spike", float(tk[r0]), float(tk[r1]), rows,
                                 f"{axes}; e.g. {_AXES[j]} {_fmt(x[r0 + r, j])} {_UNITS[j]} against a "
                                 f"neighbourhood median of {_fmt(med[r0 + r, j])}; replaced by the median"))
    x = np.where(spike, med, x)

    # 4. clipping: runs of identical values at the axis' extreme (or beyond a plausible max)
    clipped = np.zeros(x.shape[0], bool)
    clip_desc: list[tuple[int, int, int, float]] = []  # (first, last, axis, value)
    level = [cfg.clip_level_gyro] * 3 + [cfg.clip_level_accel] * 3
    plausible = [cfg.gyro_plausible_max] * 3 + [cfg.accel_plausible_max] * 3
    if x.shape[0] >= cfg.clip_min_run:
        extreme = np.max(np.abs(x), axis=0)
        for j in range(6):
            same = np.r_[False, x[1:, j] == x[:-1, j]]  # same[k]: x[k] == x[k-1]
            for r0, r1 in index_runs(same):
                first = r0 - 1  # the run starts one sample before the first repeat
                v = float(x[first, j])
                if r1 - first + 1 < cfg.clip_min_run:
                    continue
                at_extreme = abs(v) >= (1.0 - cfg.clip_extreme_tol) * extreme[j] and abs(v) >= level[j]
                if at_extreme or abs(v) > plausible[j]:
                    clipped[first:r1 + 1] = True
                    clip_desc.append((first, r1, j, v))
    for r0, r1 in index_runs(clipped):
        parts = sorted({(j, v) for f, l, j, v in clip_desc if f <= r1 and l >= r0})
        what = ", ".join(f"{_AXES[j]} held at {_fmt(v)} {_UNITS[j]}" for j, v in parts)
        # the event spans the bridged hole: the last kept sample before it to the first after
        b0, b1 = tk[max(r0 - 1, 0)], tk[min(r1 + 1, tk.size - 1)]
        faults.append(FaultEvent("imu_clip", float(b0), float(b1), r1 - r0 + 1,
                                 f"{what} for {r1 - r0 + 1} samples ({tk[r1] - tk[r0]:.3g} s): the sensor's range "
                                 "was exceeded; dropped, the span bridged as a gap"))
    keep2 = ~clipped
    dropped = bad.copy()
    dropped[idx[clipped]] = True
    t_out, x_out = tk[keep2], x[keep2]
    faults.sort(key=lambda e: (e.t_start, e.kind))
    return ImuCleaning(t=t_out, gyro=x_out[:, :3].copy(), accel=x_out[:, 3:].copy(), gaps=find_gaps(t_out, thr),
                       faults=tuple(faults), dropped=dropped, spikes=int(spike_rows.sum()), gap_threshold=thr)


def imu_end_fault(imu_t: np.ndarray, measurement_times: np.ndarray, threshold: float) -> FaultEvent | None:
    """``imu_end`` when the IMU stops more than ``threshold`` before the last other measurement.

    Measurements captured after the last IMU sample cannot be attached (the estimator has
    no state there); the event covers [last IMU sample, last measurement].
    """
    t = np.asarray(imu_t, float).reshape(-1)
    m = np.asarray(measurement_times, float).reshape(-1)
    if t.size == 0 or m.size == 0:
        return None
    end, last = float(t[-1]), float(np.max(m))
    if last - end <= threshold:
        return None
    n = int(np.sum(m > end))
    return FaultEvent("imu_end", end, last, n,
                      f"the IMU ends at {end:.3f} s, {last - end:.3g} s before the last measurement; "
                      f"{n} measurement(s) after it are not used")
