"""Turn a :class:`vgnav.flight.Flight` into a :class:`MeasurementStream`.

Times become float seconds since the flight's first IMU stamp
(``Flight.t0_ns``); ground truth goes the same way for evaluation.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgnav.estimation.driver import MeasurementStream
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
    """

    use_fix: bool = True
    fix_until: float | None = None
    #: ``--deny A:B`` windows [s since the first IMU sample]: fixes captured in [A, B) are
    #: withheld (vgnav.estimation.denial.deny_fixes, applied by vgnav.runner.run_flight).
    deny: tuple[tuple[float, float], ...] = ()
    robust_fixes: bool = True
    sensors: Mapping[str, Any] = field(default_factory=dict)


def flight_stream(flight: Flight, opts: StreamOptions = StreamOptions()) -> MeasurementStream:
    """Measurements of ``flight`` on the estimator clock (s since the first IMU stamp)."""
    t0 = flight.t0_ns
    imu = flight.imu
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
    for plug in PLUGINS:
        data = flight.sensor(plug.name)
        if data is not None:
            meas += plug.measurements(data, StreamContext(t0_ns=t0, options=opts.sensors.get(plug.name)))
    return MeasurementStream(imu_t=ns_to_s(imu.stamps_ns, t0), imu_gyro=imu.gyro, imu_accel=imu.accel,
                             measurements=tuple(meas))


def groundtruth_trajectory(flight: Flight) -> Trajectory | None:
    """Ground truth on the estimator clock, or None when the flight has none."""
    gt = flight.groundtruth
    if gt is None:
        return None
    return Trajectory(t=ns_to_s(gt.stamps_ns, flight.t0_ns), p=gt.p, q_wxyz=gt.q_wxyz, v=gt.v)
