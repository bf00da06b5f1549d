"""Turn a :class:`vgnav.flight.Flight` into a :class:`MeasurementStream`.

Times become float seconds since the flight's first IMU stamp
(``Flight.t0_ns``); ground truth goes the same way for evaluation. The IMU is
cleaned first (:func:`vgnav.estimation.imu_quality.clean_imu`: impossible and
clipped samples dropped, spikes replaced, gaps and an early end of the IMU
reported); each finding becomes a ``FaultEvent`` of the stream and one warning
per kind.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgnav.estimation.driver import MeasurementStream
from vgnav.estimation.health import FaultEvent
from vgnav.estimation.imu_quality import ImuQualityConfig, clean_imu, imu_end_fault
from vgnav.estimation.measurements import PositionFix
from vgnav.flight import Flight, ns_to_s
from vgnav.sensors import PLUGINS
from vgnav.sensors.base import StreamContext
from vgnav.trajectory import Trajectory


@dataclass(frozen=True)
class StreamOptions:
    """Which flight sensors feed the estimator.

    Attributes:
        use_fix: absolute position fixes (fix0).
        fix_until: use only fixes captured before this time [s since the first IMU
            sample] (GNSS denial from then on); None: all.
        robust_fixes: Huber kernel on fixes.
        sensors: per plug-in sensor (by name) its options dataclass
            (e.g. ``{"baro": BaroOptions(use=False)}``); a sensor not named uses its defaults.
        clean_imu: check the IMU before estimation (docs/estimation.md, "IMU data quality"):
            drop impossible and clipped samples, replace spikes, report gaps and an IMU that
            ends more than :data:`IMU_END_MIN_S` before the other measurements, as stream
            faults and warnings. False: the IMU as read.
        imu_quality: the thresholds of that check.
    """

    use_fix: bool = True
    fix_until: float | None = None
    #: ``--deny A:B`` windows [s since the first IMU sample]: fixes captured in [A, B) are
    #: withheld (vgnav.estimation.denial.deny_fixes, applied by vgnav.runner.run_flight).
    deny: tuple[tuple[float, float], ...] = ()
    robust_fixes: bool = True
    sensors: Mapping[str, Any] = field(default_factory=dict)
    clean_imu: bool = True
    imu_quality: ImuQualityConfig = field(default_factory=ImuQualityConfig)


#: An IMU that stops more than this (or the gap threshold, when longer) before the last
#: other measurement is reported (``imu_end``) [s].
IMU_END_MIN_S = 1.0


def flight_stream(flight: Flight, opts: StreamOptions = StreamOptions()) -> MeasurementStream:
    """Measurements of ``flight`` on the estimator clock (s since the first IMU stamp)."""
    t0 = flight.t0_ns
    imu = flight.imu
    imu_t, gyro, accel = ns_to_s(imu.stamps_ns, t0), imu.gyro, imu.accel
    faults: list[FaultEvent] = []
    threshold = IMU_END_MIN_S
    if opts.clean_imu:
        c = clean_imu(imu_t, gyro, accel, imu.rate_hz, opts.imu_quality)
        imu_t, gyro, accel = c.t, c.gyro, c.accel
        faults += c.faults
        threshold = max(threshold, c.gap_threshold)
        for line in c.summary().values():
            warnings.warn(line, stacklevel=2)
    meas: list = []
    if opts.use_fix and flight.fix is not None:
        fx = flight.fix
        tc = ns_to_s(fx.stamps_ns, t0)
        ta = ns_to_s(fx.arrival_ns, t0)
        for k in range(tc.size):
            if opts.fix_until is not None and tc[k] >= opts.fix_until:
                continue
            meas.append(PositionFix(t=float(tc[k]), p_world=fx.position[k], cov=np.asarray(fx.sigma[k]) ** 2,
                                    arrival=float(ta[k]), robust=opts.robust_fixes))
    utc_boot = (flight.extra.get("log") or {}).get("utc_at_boot_ns")  # a log's GNSS UTC of boot, if any
    utc_t0 = None if utc_boot is None else int(t0) + int(utc_boot)
    for plug in PLUGINS:
        data = flight.sensor(plug.name)
        if data is not None:
            sctx = StreamContext(t0_ns=t0, options=opts.sensors.get(plug.name), utc_t0_ns=utc_t0)
            meas += plug.measurements(data, sctx)
            if plug.faults is not None:
                faults += plug.faults(data, sctx)
    if opts.clean_imu:
        end = imu_end_fault(imu_t, np.array([m.t for m in meas if hasattr(m, "t")], float), threshold)
        if end is not None:
            faults.append(end)
            warnings.warn(f"IMU: {end.detail}", stacklevel=2)
    return MeasurementStream(imu_t=imu_t, imu_gyro=gyro, imu_accel=accel, measurements=tuple(meas),
                             faults=tuple(faults))


def groundtruth_trajectory(flight: Flight) -> Trajectory | None:
    """Ground truth on the estimator clock, or None when the flight has none."""
    gt = flight.groundtruth
    if gt is None:
        return None
    return Trajectory(t=ns_to_s(gt.stamps_ns, flight.t0_ns), p=gt.p, q_wxyz=gt.q_wxyz, v=gt.v)
