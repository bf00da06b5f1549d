"""Summary of a flight: what ``vgnav info`` prints.

Times are seconds relative to the flight's first IMU stamp (``Flight.t0_ns``).
A *gap* is an interval between consecutive samples longer than
:data:`GAP_FACTOR` times the stream's median (positive) interval.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from vgnav.flight import NS_PER_S, Flight, GeodeticOrigin
from vgnav.sensors import PLUGINS

#: An interval longer than this many median intervals counts as a gap.
GAP_FACTOR = 2.0


@dataclass(frozen=True)
class StreamSummary:
    """Statistics of one sensor stream.

    Attributes:
        sensor: ``imu0``, ``cam0``, a plug-in sensor's folder (``baro0``, ...), ``fix0`` or ``groundtruth``.
        count: number of samples.
        start_s, end_s: first / last stamp relative to the first IMU stamp [s].
        span_s: ``end_s - start_s`` [s].
        mean_rate_hz: ``(count - 1) / span_s`` [Hz]; None with fewer than 2 samples or no span.
        nominal_rate_hz: rate from sensor.yaml [Hz], if known.
        median_interval_s: median positive interval between samples [s].
        gap_count: intervals longer than GAP_FACTOR x the median interval.
        largest_gap_s: the longest such interval [s] (None without gaps).
        largest_gap_start_s: its start relative to the first IMU stamp [s].
        delay_mean_s, delay_max_s: fixes only: arrival - capture [s].
        path_length_m: ground truth only: summed distance between positions [m].
    """

    sensor: str
    count: int
    start_s: float
    end_s: float
    span_s: float
    mean_rate_hz: float | None
    nominal_rate_hz: float | None
    median_interval_s: float | None
    gap_count: int
    largest_gap_s: float | None
    largest_gap_start_s: float | None
    delay_mean_s: float | None = None
    delay_max_s: float | None = None
    path_length_m: float | None = None


@dataclass(frozen=True)
class FlightSummary:
    """Summary of a whole flight.

    Attributes:
        name: flight name.
        path: directory it was read from (None for an in-memory flight).
        origin: geodetic origin of the world frame, or None.
        t0_ns: first IMU stamp [ns] (the zero of every relative time here).
        duration_s: IMU span (last - first IMU stamp) [s].
        streams: one entry per sensor present, IMU first.
        landmark_count: rows of landmarks.csv (None without the file).
        extra_keys: further flight.yaml keys.
        warnings: one line per coverage problem (e.g. the IMU ends long before the other
            sensors: their data after it cannot be used).
    """

    name: str
    path: str | None
    origin: GeodeticOrigin | None
    t0_ns: int
    duration_s: float
    streams: tuple[StreamSummary, ...]
    landmark_count: int | None
    extra_keys: tuple[str, ...]
    warnings: tuple[str, ...] = ()

    def stream(self, sensor: str) -> StreamSummary | None:
        """The summary of ``sensor`` (None when absent)."""
        return next((s for s in self.streams if s.sensor == sensor), None)


def _stream(sensor: str, stamps_ns: np.ndarray, t0_ns: int, nominal: float | None,
            **extra: float | None) -> StreamSummary:
    s = np.asarray(stamps_ns, dtype=np.int64)
    rel = (s - np.int64(t0_ns)).astype(float) / NS_PER_S
    n = int(s.shape[0])
    span = float(rel[-1] - rel[0]) if n else 0.0
    rate = (n - 1) / span if n >= 2 and span > 0 else None
    d = np.diff(s)
    pos = d[d > 0]
    median: float | None = None
    largest: float | None = None
    largest_at: float | None = None
    gap_n = 0
    if pos.size:
        med_ns = float(np.median(pos))
        median = med_ns / NS_PER_S
        is_gap = d > GAP_FACTOR * med_ns
        gap_n = int(is_gap.sum())
        if gap_n:
            i = int(np.argmax(np.where(is_gap, d, -1)))
            largest = float(d[i]) / NS_PER_S
            largest_at = float(rel[i])
    return StreamSummary(sensor=sensor, count=n, start_s=float(rel[0]) if n else 0.0,
                         end_s=float(rel[-1]) if n else 0.0, span_s=span, mean_rate_hz=rate,
                         nominal_rate_hz=nominal, median_interval_s=median, gap_count=gap_n,
                         largest_gap_s=largest, largest_gap_start_s=largest_at, **extra)


def summarize(flight: Flight) -> FlightSummary:
    """Counts, rates, spans, gaps, fix delays and ground-truth path length of ``flight``."""
    t0 = flight.t0_ns
    streams = [_stream("imu0", flight.imu.stamps_ns, t0, float(flight.imu.rate_hz))]
    if flight.cam0 is not None:
        streams.append(_stream("cam0", flight.cam0.stamps_ns, t0, float(flight.cam0.info.rate_hz)))
    for plug in PLUGINS:
        data = flight.sensor(plug.name)
        if data is not None:
            info = plug.summary(data)
            streams.append(_stream(plug.folder, info.stamps_ns, t0, info.rate_hz, **info.extra))
    if flight.fix is not None:
        delay = (np.asarray(flight.fix.arrival_ns, dtype=np.int64)
                 - np.asarray(flight.fix.stamps_ns, dtype=np.int64)).astype(float) / NS_PER_S
        streams.append(_stream("fix0", flight.fix.stamps_ns, t0, None,
                               delay_mean_s=float(delay.mean()) if delay.size else None,
                               delay_max_s=float(delay.max()) if delay.size else None))
    if flight.groundtruth is not None:
        p = np.asarray(flight.groundtruth.p, dtype=float)
        length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0
        streams.append(_stream("groundtruth", flight.groundtruth.stamps_ns, t0, None,
                               path_length_m=length))
    imu = streams[0]
    return FlightSummary(
        name=flight.name, path=str(flight.path) if flight.path is not None else None,
        origin=flight.origin, t0_ns=int(t0), duration_s=imu.span_s, streams=tuple(streams),
        landmark_count=len(flight.landmarks.names) if flight.landmarks is not None else None,
        extra_keys=tuple(str(k) for k in flight.extra), warnings=coverage_warnings(streams))


#: The IMU may start later / end earlier than the other sensors by this much before it is reported [s].
IMU_COVERAGE_TOL_S = 1.0


def coverage_warnings(streams: list[StreamSummary] | tuple[StreamSummary, ...]) -> tuple[str, ...]:
    """Lines for an IMU (``streams[0]``) that ends more than :data:`IMU_COVERAGE_TOL_S` before
    the last stamp of another measurement stream (ground truth excluded): the estimator has
    no state after the IMU's last sample."""
    if not streams or streams[0].count == 0:
        return ()
    imu = streams[0]
    others = [s for s in streams[1:] if s.sensor != "groundtruth" and s.count]
    if not others:
        return ()
    last = max(others, key=lambda s: s.end_s)
    if last.end_s - imu.end_s <= IMU_COVERAGE_TOL_S:
        return ()
    return (f"imu0 ends at {imu.end_s:.3f} s, {last.end_s - imu.end_s:.3g} s before {last.sensor} "
            f"(last at {last.end_s:.3f} s): measurements after the IMU's end cannot be used",)


def summary_to_dict(summary: FlightSummary) -> dict[str, Any]:
    """JSON-ready form of ``summary`` (plain dicts, lists, numbers, strings, None)."""
    d = dataclasses.asdict(summary)
    d["streams"] = [dataclasses.asdict(s) for s in summary.streams]
    d["extra_keys"] = list(summary.extra_keys)
    d["warnings"] = list(summary.warnings)
    return d


def _num(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def format_summary(summary: FlightSummary) -> str:
    """Human-readable multi-line text of ``summary``."""
    out = [f"flight    {summary.name}"]
    if summary.path is not None:
        out.append(f"path      {summary.path}")
    o = summary.origin
    out.append("origin    none (local world frame)" if o is None else
               f"origin    lat {o.lat:.9f} deg, lon {o.lon:.9f} deg, alt {o.alt:.3f} m "
               "(WGS84, ellipsoidal)")
    out.append(f"t0        {summary.t0_ns} ns (first IMU stamp; times below are relative to it)")
    out.append(f"duration  {summary.duration_s:.3f} s (IMU span)")
    if summary.extra_keys:
        out.append(f"extra     {', '.join(summary.extra_keys)} (flight.yaml)")
    out.append("")
    rows = [("sensor", "count", "rate [Hz]", "nominal", "start [s]", "end [s]", "gaps",
             "largest gap")]
    for s in summary.streams:
        gap = "-"
        if s.gap_count:
            gap = f"{s.largest_gap_s:.3f} s at {s.largest_gap_start_s:.3f} s"
        rows.append((s.sensor, str(s.count), _num(s.mean_rate_hz, ".3f"),
                     _num(s.nominal_rate_hz, "g"), f"{s.start_s:.3f}", f"{s.end_s:.3f}",
                     str(s.gap_count), gap))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        cells = [r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:-1], widths[1:-1])]
        out.append("  ".join(cells + [r[-1]]).rstrip())
    for s in summary.streams:
        if s.delay_mean_s is not None:
            out.append(f"{s.sensor} delay (arrival - capture): mean {s.delay_mean_s:.3f} s, "
                       f"max {s.delay_max_s:.3f} s")
        if s.path_length_m is not None:
            out.append(f"{s.sensor} path length: {s.path_length_m:.3f} m")
    if summary.landmark_count is not None:
        out.append(f"landmarks: {summary.landmark_count}")
    out += [f"warning: {w}" for w in summary.warnings]
    return "\n".join(out)
