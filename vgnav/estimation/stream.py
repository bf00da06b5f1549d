"""Turn a :class:`vgnav.flight.Flight` into a :class:`MeasurementStream`.

Times become float seconds since the flight's first IMU stamp
(``Flight.t0_ns``); ground truth goes the same way for evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgnav.estimation.driver import MeasurementStream
from vgnav.estimation.measurements import BaroAltitude, PositionFix
from vgnav.flight import Flight, ns_to_s
from vgnav.trajectory import Trajectory


@dataclass(frozen=True)
class StreamOptions:
    """Which flight sensors feed the estimator.

    Attributes:
        use_fix: absolute position fixes (fix0).
        fix_until: use only fixes captured before this time [s since the first IMU
            sample] (GNSS denial from then on); None: all.
        use_baro: barometer (baro0).
        baro_sigma: barometer sigma when sensor.yaml gives none [m].
        robust_fixes: Huber kernel on fixes.
    """

    use_fix: bool = True
    fix_until: float | None = None
    use_baro: bool = True
    baro_sigma: float = 0.5
    robust_fixes: bool = True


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
    if opts.use_baro and flight.baro is not None:
        b = flight.baro
        sigma = b.sigma if b.sigma is not None else opts.baro_sigma
        tb = ns_to_s(b.stamps_ns, t0)
        meas += [BaroAltitude(t=float(tb[k]), altitude=float(b.altitude[k]), sigma=float(sigma))
                 for k in range(tb.size)]
    return MeasurementStream(imu_t=ns_to_s(imu.stamps_ns, t0), imu_gyro=imu.gyro, imu_accel=imu.accel,
                             measurements=tuple(meas))


def groundtruth_trajectory(flight: Flight) -> Trajectory | None:
    """Ground truth on the estimator clock, or None when the flight has none."""
    gt = flight.groundtruth
    if gt is None:
        return None
    return Trajectory(t=ns_to_s(gt.stamps_ns, flight.t0_ns), p=gt.p, q_wxyz=gt.q_wxyz, v=gt.v)
