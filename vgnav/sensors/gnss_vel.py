"""GNSS velocity as a sensor plug-in: data, file format and conversion to measurements.

A GNSS receiver reports the antenna's velocity (Doppler), independent of its position
fix and often better than a differentiated one. This plug-in carries it from a flight
log (``vgnav.loaders``) into the flight directory and, when asked, into the estimator
as :class:`vgnav.estimation.measurements.WorldVelocity` measurements on all three
world axes, attached at their capture time.

Units and frames: world ENU [m/s]; per-axis standard deviations [m/s]. Stamps are the
capture time and the arrival time (capture + the receiver's latency) [ns], as in
``fix0``.

Optional by default: :class:`GnssVelOptions` ``use=False``, so a flight that holds
``gnssvel0`` runs exactly as before unless the stream options ask for it
(``StreamOptions(sensors={"gnss_vel": GnssVelOptions(use=True)})``). No nuisance state,
no simulator model (``simulate=None``; the simulator never writes it).

Files: ``mav0/gnssvel0/data.csv`` with header
``#timestamp [ns],arrival_timestamp [ns],v_e [m/s],v_n [m/s],v_u [m/s],sigma_e [m/s],sigma_n [m/s],sigma_u [m/s]``;
capture stamps non-decreasing, arrival >= capture, sigmas in
[:data:`SIGMA_MIN`, :data:`SIGMA_MAX`], |v| components at most :data:`SPEED_MAX`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vgnav.flight import ns_to_s
from vgnav.io.csvio import (Column, Kind, StampOrder, check_not_before, check_positive, check_range,
                            read_table, write_table)
from vgnav.sensors.base import SensorPlugin, SensorSummary, StreamContext
from vgnav.validate import check_shape, same_length

NAME = "gnss_vel"
FOLDER = "gnssvel0"

#: Columns of ``gnssvel0/data.csv`` (world ENU, m/s).
COLUMNS = (Column("timestamp [ns]", Kind.STAMP), Column("arrival_timestamp [ns]", Kind.STAMP),
           Column("v_e [m/s]"), Column("v_n [m/s]"), Column("v_u [m/s]"),
           Column("sigma_e [m/s]"), Column("sigma_n [m/s]"), Column("sigma_u [m/s]"))
HEADER = "#" + ",".join(c.name for c in COLUMNS)

#: Accepted velocity standard deviations [m/s]: a receiver claims no better than 1 mm/s,
#: and beyond 1 km/s the measurement says nothing.
SIGMA_MIN, SIGMA_MAX = 1e-3, 1e3
#: Largest |velocity component| [m/s] (Mach 3: no UAV, a unit error or a broken receiver).
SPEED_MAX = 1000.0


@dataclass(frozen=True)
class GnssVelData:
    """GNSS velocity samples.

    Attributes:
        stamps_ns: (N,) int64 capture times [ns], non-decreasing.
        arrival_ns: (N,) int64 times the estimator may first use each sample [ns], >= capture.
        v_enu: (N, 3) velocity in world ENU [m/s].
        sigma: (N, 3) per-axis standard deviations [m/s], > 0.
    """

    stamps_ns: np.ndarray
    arrival_ns: np.ndarray
    v_enu: np.ndarray
    sigma: np.ndarray


# ------------------------------------------------------------------ files

def read(sensor_dir: str | Path) -> GnssVelData:
    """``mav0/gnssvel0/data.csv`` (FormatError naming file, line and field on any problem)."""
    t = read_table(Path(sensor_dir) / "data.csv", COLUMNS, order=StampOrder.NON_DECREASING)
    check_not_before(t, "arrival_timestamp [ns]", "timestamp [ns]")
    sig = ("sigma_e [m/s]", "sigma_n [m/s]", "sigma_u [m/s]")
    check_positive(t, sig)
    for c in sig:
        check_range(t, c, SIGMA_MIN, SIGMA_MAX)
    for c in ("v_e [m/s]", "v_n [m/s]", "v_u [m/s]"):
        check_range(t, c, -SPEED_MAX, SPEED_MAX)
    return GnssVelData(stamps_ns=t.stamps[:, 0].copy(), arrival_ns=t.stamps[:, 1].copy(),
                       v_enu=t.values[:, 0:3].copy(), sigma=t.values[:, 3:6].copy())


def write(sensor_dir: Path, data: GnssVelData) -> None:
    """Write ``data`` into the (new) folder ``sensor_dir``."""
    s = check_shape("gnss_vel.stamps_ns", data.stamps_ns, (None,))
    a = check_shape("gnss_vel.arrival_ns", data.arrival_ns, (None,))
    v = check_shape("gnss_vel.v_enu", data.v_enu, (None, 3))
    sig = check_shape("gnss_vel.sigma", data.sigma, (None, 3))
    same_length("gnss_vel", s, a, v, sig)
    d = Path(sensor_dir)
    d.mkdir(parents=True)
    write_table(d / "data.csv", HEADER, [(Kind.STAMP, s), (Kind.STAMP, a)]
                + [(Kind.FLOAT, v[:, k]) for k in range(3)] + [(Kind.FLOAT, sig[:, k]) for k in range(3)])


def summary(data: GnssVelData) -> SensorSummary:
    """What ``vgnav info`` shows (with the latency, like fix0)."""
    delay = (np.asarray(data.arrival_ns, np.int64) - np.asarray(data.stamps_ns, np.int64)).astype(float) / 1e9
    extra = {"delay_mean_s": float(delay.mean()), "delay_max_s": float(delay.max())} if delay.size else {}
    return SensorSummary(stamps_ns=data.stamps_ns, rate_hz=None, extra=extra)


# ------------------------------------------------------------------ measurements

@dataclass(frozen=True)
class GnssVelOptions:
    """How GNSS velocity becomes measurements.

    Attributes:
        use: feed it to the estimator (default False: optional, off unless asked for).
        sigma_scale: every sigma is multiplied by this (> 0).
    """

    use: bool = False
    sigma_scale: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.sigma_scale) and self.sigma_scale > 0):
            raise ValueError(f"GnssVelOptions.sigma_scale must be finite and > 0, got {self.sigma_scale!r}")


def measurements(data: GnssVelData, ctx: StreamContext) -> list:
    """Each sample as a ``WorldVelocity`` on all three axes (capture ``t``, ``arrival``),
    covariance ``diag((sigma * sigma_scale)^2)``; none unless ``GnssVelOptions.use``."""
    opts = ctx.options if ctx.options is not None else GnssVelOptions()
    if not opts.use or len(data.stamps_ns) == 0:
        return []
    from vgnav.estimation.measurements import WorldVelocity  # the estimator's vocabulary (lazy)

    tc = ns_to_s(data.stamps_ns, ctx.t0_ns)
    ta = ns_to_s(data.arrival_ns, ctx.t0_ns)
    v = np.asarray(data.v_enu, float).reshape(-1, 3)
    var = (np.asarray(data.sigma, float).reshape(-1, 3) * float(opts.sigma_scale)) ** 2
    return [WorldVelocity(t=float(tc[k]), v_world=v[k], cov=np.diag(var[k]), axes=(0, 1, 2),
                          arrival=float(ta[k])) for k in range(tc.size)]


PLUGIN = SensorPlugin(name=NAME, folder=FOLDER, read=read, write=write, summary=summary,
                      measurements=measurements, options_type=GnssVelOptions, simulate=None,
                      sim_sensor_id=None, simulate_by_default=False, blocks=())
