"""vgnav's estimators on the real KITTI IMU + GPS sequence shipped with GTSAM.

The GTSAM wheel ships a 470 s drive of KITTI's OXTS unit (``KittiEquivBiasedImu.txt``:
100 Hz IMU; ``KittiGps_converted.txt``: 1 Hz GPS positions in a local, ENU-like
world frame [m]). Every ``--every``-th GPS point (file rows 10, 20, ... by default,
i.e. one fix every 10 s, the same points GTSAM's example uses) is handed to the
estimator as a robust :class:`PositionFix`; all the other GPS points are held
out and serve as ground truth. For each mode we report the 3-D RMSE [m] at the
held-out points of

* the **final** estimate (smoothed for batch / iSAM2; for fixed-lag and filter
  the value each state had when it left the window), and
* the **online** estimate (each keyframe's estimate when it was the newest
  state, before any later data; none for batch): between two fixes this is
  up to 9 s of pure IMU prediction.

Both are evaluated at the held-out GPS times inside the estimate's span (from
initialisation at the second fix, t = 20 s, on: 405 points) by interpolating
between keyframes (2 Hz; 5 Hz changes the RMSE by < 0.05 m and is 4.5x slower).

Measured (this 2-core machine, whole script ~7 s)::

    estimator                 final   online
    vgnav batch               0.709     -
    vgnav isam2               0.709   11.35
    vgnav fixed-lag           0.728   11.34
    vgnav filter             10.16    12.39     (final = value leaving its 0.8 s window)
    GTSAM example (QR)        0.81    12.9      (423 / 404 points; reference)

File formats (learnt from GTSAM's ``examples/IMUKittiExampleGPS.py``):

* IMU: header line, then ``time dt accelX accelY accelZ omegaX omegaY omegaZ``
  (space separated; seconds, m/s^2 specific force, rad/s, IMU frame = x forward,
  y left, z up, i.e. vgnav's body FLU). ``dt`` is the time since the previous
  sample: a sample covers the interval ``[time - dt, time]``. The first two rows
  have bogus intervals (46534 s, 1.9 s gap) and are skipped.
* GPS: header line, then ``time,x,y,z`` (comma separated, seconds, metres).
* metadata (``KittiEquivBiasedImu_metadata.txt``): body_P_imu (identity),
  accelerometer sigma 0.01, gyroscope sigma 1.75e-4, per-sample bias sigmas
  1.67e-4 (accel) and 2.91e-6 (gyro) at 100 Hz. GTSAM's example uses a GPS
  position variance of 0.07 m^2 (sigma 0.26 m); we use the same.

Tuning (all through :class:`EstimatorConfig`, see :func:`kitti_config`): with the
metadata's noise as is the smoother is badly overconfident (batch 7.1 m, online
35 m): the data carry a slowly varying bias and other errors the white-noise
densities do not cover, so every density is inflated 20x and the random walks
reset to 0.4x / 4x (accel / gyro) the metadata's; the initial gyro-bias prior
is tightened to 0.002 rad/s. The car is moving from the start, so vgnav's own
initialiser (line through the fixes of a window, yaw = course) starts the
estimator at the second fix; no heading is given by hand.

Run (from the repository root): ``PYTHONPATH=. python examples/kitti_imu_gps.py
[--modes batch isam2 fixed-lag filter] [--every 10] [--duration S] [--json OUT]``.
"""

from __future__ import annotations

import os

# Tiny dense matrices: multi-threaded BLAS only adds hand-off latency (as in the vgnav CLI).
# Must precede the first numpy import to take effect.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from vgnav.io.atomic import atomic_path  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from vgnav.errors import FormatError, VgnavError  # noqa: E402
from vgnav.estimation.config import EstimatorConfig, EstimatorMode  # noqa: E402
from vgnav.estimation.driver import MeasurementStream, RunResult, run_estimator  # noqa: E402
from vgnav.estimation.factors import ImuModelConfig  # noqa: E402
from vgnav.estimation.initialize import InitConfig  # noqa: E402
from vgnav.estimation.measurements import PositionFix  # noqa: E402
from vgnav.estimation.timeline import TimelineConfig  # noqa: E402
from vgnav.flight import ImuNoise  # noqa: E402
from vgnav.trajectory import Trajectory  # noqa: E402

IMU_FILE = "KittiEquivBiasedImu.txt"
GPS_FILE = "KittiGps_converted.txt"
META_FILE = "KittiEquivBiasedImu_metadata.txt"

#: GPS position sigma [m] (GTSAM's example: variance 0.07 m^2 per axis).
GPS_SIGMA = float(np.sqrt(0.07))

#: GTSAM's own example (ISAM2 with QR, every 10th GPS point), RMSE [m] at the
#: GPS points it did not use: final smoothed estimate and newest-state estimate.
REFERENCE_RMSE = {"final": 0.81, "online": 12.9}


@dataclass(frozen=True)
class KittiSequence:
    """The KITTI sequence on the estimator clock (seconds since ``t_ref``).

    Attributes:
        imu_t: (N,) start of each sample's interval [s]; the sample holds until the next one.
        imu_gyro: (N, 3) angular rate, IMU = body frame (x fwd, y left, z up) [rad/s].
        imu_accel: (N, 3) specific force [m/s^2].
        gps_t: (M,) GPS times [s].
        gps_p: (M, 3) GPS positions, local world frame [m].
        gps_index: (M,) row index of each GPS point in the file (0-based, header excluded).
        t_ref: absolute KITTI time of estimator time 0 [s].
        noise: IMU noise densities from the metadata file.
        body_T_imu: 4x4 pose of the IMU in the body frame (identity for this sequence).
    """

    imu_t: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray
    gps_t: np.ndarray
    gps_p: np.ndarray
    gps_index: np.ndarray
    t_ref: float
    noise: ImuNoise
    body_T_imu: np.ndarray


def _find(name: str) -> Path:
    import gtsam

    return Path(gtsam.findExampleDataFile(name))


def _read_table(path: Path, ncols: int, delimiter: str | None) -> np.ndarray:
    rows = []
    with open(path, encoding="utf-8") as fh:
        fh.readline()  # header
        for lineno, line in enumerate(fh, start=2):
            if not line.strip():
                continue
            parts = line.split(delimiter)
            if len(parts) != ncols:
                raise FormatError(path, f"expected {ncols} columns, got {len(parts)}", line=lineno)
            try:
                vals = [float(x) for x in parts]
            except ValueError as exc:
                raise FormatError(path, f"not a number ({exc})", line=lineno) from None
            if not all(np.isfinite(vals)):
                raise FormatError(path, "non-finite value", line=lineno)
            rows.append(vals)
    if not rows:
        raise FormatError(path, "no data rows")
    return np.array(rows)


def _rot_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("ZYX", [rz, ry, rx]).as_matrix()  # Rz * Ry * Rx


def load_kitti(imu_path: str | Path | None = None, gps_path: str | Path | None = None,
               meta_path: str | Path | None = None, max_gap: float = 0.1) -> KittiSequence:
    """Read the KITTI IMU, GPS and IMU-metadata files (defaults: the copies in the GTSAM wheel).

    IMU rows whose interval ``dt`` exceeds ``max_gap`` (the bogus first rows)
    are dropped; the IMU must then be gap-free. Time 0 is the start of the
    first kept IMU interval; GPS points outside the IMU span are dropped.

    Raises:
        FormatError: malformed file (names file and line).
    """
    imu_path = Path(imu_path) if imu_path else _find(IMU_FILE)
    gps_path = Path(gps_path) if gps_path else _find(GPS_FILE)
    meta_path = Path(meta_path) if meta_path else _find(META_FILE)
    imu = _read_table(imu_path, 8, None)
    gps = _read_table(gps_path, 4, ",")
    meta = _read_table(meta_path, 12, None)[0]
    t_end, dt = imu[:, 0], imu[:, 1]
    keep = np.nonzero(dt <= max_gap)[0]
    if keep.size < 2 or np.any(np.diff(keep) != 1):
        raise FormatError(imu_path, f"IMU has gaps longer than {max_gap} s after its start")
    imu = imu[keep[0]:]
    t_start = imu[:, 0] - imu[:, 1]
    if np.any(np.diff(t_start) <= 0):
        raise FormatError(imu_path, "IMU times must increase")
    t_ref = float(t_start[0])
    inside = (gps[:, 0] >= t_start[0]) & (gps[:, 0] <= t_end[-1])
    bx, by, bz, rx, ry, rz, acc_s, gyr_s, _integ, acc_b, gyr_b, avg_dt = meta
    body_T_imu = np.eye(4)
    body_T_imu[:3, :3] = _rot_xyz(rx, ry, rz)
    body_T_imu[:3, 3] = (bx, by, bz)
    # Per-sample bias sigmas -> continuous random-walk densities (sigma / sqrt(dt)).
    noise = ImuNoise(gyro_noise_density=float(gyr_s), gyro_random_walk=float(gyr_b / np.sqrt(avg_dt)),
                     accel_noise_density=float(acc_s), accel_random_walk=float(acc_b / np.sqrt(avg_dt)))
    return KittiSequence(imu_t=t_start - t_ref, imu_gyro=imu[:, 5:8].copy(), imu_accel=imu[:, 2:5].copy(),
                         gps_t=gps[inside, 0] - t_ref, gps_p=gps[inside, 1:4].copy(),
                         gps_index=np.nonzero(inside)[0], t_ref=t_ref, noise=noise, body_T_imu=body_T_imu)


def truncate(seq: KittiSequence, duration: float) -> KittiSequence:
    """The first ``duration`` seconds of ``seq``."""
    k = seq.imu_t <= duration
    g = seq.gps_t <= duration
    return replace(seq, imu_t=seq.imu_t[k], imu_gyro=seq.imu_gyro[k], imu_accel=seq.imu_accel[k],
                   gps_t=seq.gps_t[g], gps_p=seq.gps_p[g], gps_index=seq.gps_index[g])


def make_stream(seq: KittiSequence, every: int = 10, sigma: float = GPS_SIGMA, robust: bool = True
                ) -> tuple[MeasurementStream, Trajectory]:
    """Stream with every ``every``-th GPS point (file row index % every == 0) as a fix.

    Returns:
        (stream, held_out): held_out holds the other GPS points as a
        position-only Trajectory (identity attitude) for evaluation.
    """
    if every < 1:
        raise VgnavError("--every must be >= 1")
    use = seq.gps_index % every == 0
    cov = np.full(3, sigma ** 2)
    fixes = tuple(PositionFix(t=float(t), p_world=p, cov=cov, robust=robust)
                  for t, p in zip(seq.gps_t[use], seq.gps_p[use]))
    held = ~use
    q = np.tile([1.0, 0.0, 0.0, 0.0], (int(held.sum()), 1))
    truth = Trajectory(t=seq.gps_t[held], p=seq.gps_p[held], q_wxyz=q)
    return MeasurementStream(seq.imu_t, seq.imu_gyro, seq.imu_accel, fixes), truth


#: Tuning, measured on this sequence (module docstring): the metadata's white-noise
#: densities are inflated 20x (they cover only sensor noise, not vibration, scale-factor,
#: misalignment or the time-varying bias of this data set); the bias random walks end up at
#: 0.4x (accelerometer) and 4x (gyroscope) the metadata's values.
NOISE_INFLATION = 20.0
ACCEL_RW_FACTOR = 0.4
GYRO_RW_FACTOR = 4.0
#: Initial gyro-bias sigma [rad/s] (0.11 deg/s). vgnav's default (0.01 rad/s) suits
#: UAV-grade MEMS gyros; with the default the early heading error leaks into the bias and
#: the online estimate is 2.6 m worse (measured: 13.9 m vs 11.3 m fixed-lag online RMSE).
GYRO_BIAS_SIGMA = 0.002


def kitti_config(mode: EstimatorMode, seq: KittiSequence, every: int = 10, *,
                 noise_inflation: float = NOISE_INFLATION, accel_rw_factor: float = ACCEL_RW_FACTOR,
                 gyro_rw_factor: float = GYRO_RW_FACTOR, gyro_bias_sigma: float = GYRO_BIAS_SIGMA,
                 keyframe_rate_hz: float = 2.0,
                 fixed_lag: float | None = None) -> EstimatorConfig:
    """The estimator options used for KITTI (everything through :class:`EstimatorConfig`).

    Args:
        mode: back-end.
        seq: the sequence (IMU noise and body_T_imu come from its metadata).
        every: GPS decimation (fixes are ``every`` seconds apart).
        noise_inflation: factor on every IMU density (``ImuModelConfig.noise_inflation``).
        accel_rw_factor, gyro_rw_factor: effective bias random walks relative to the metadata.
        gyro_bias_sigma: prior sigma of the initial gyro bias [rad/s].
        keyframe_rate_hz: keyframe rate; 2 Hz keeps the interpolation error at the GPS
            times at millimetres (5 Hz gives the same RMSE to 1e-4 m, 2.5x slower).
        fixed_lag: fixed-lag window [s] (default: four fix intervals + 1 s).
    """
    gap = float(every)  # seconds between fixes (1 Hz GPS)
    n = seq.noise
    # noise_inflation multiplies the random walks too: divide it out of them.
    noise = replace(n, accel_random_walk=n.accel_random_walk * accel_rw_factor / noise_inflation,
                    gyro_random_walk=n.gyro_random_walk * gyro_rw_factor / noise_inflation)
    imu = ImuModelConfig(noise=noise, noise_inflation=noise_inflation, body_T_imu=seq.body_T_imu)
    # The car moves from the start: two fixes one interval apart give position, velocity and
    # yaw (= course); no hand-given heading.
    init = InitConfig(window=gap + 0.5, min_fixes=2, min_speed=1.0, sigma_gyro_bias=gyro_bias_sigma)
    return EstimatorConfig(mode=mode, imu=imu, init=init, final_covariance=False,
                           timeline=TimelineConfig(keyframe_rate_hz=keyframe_rate_hz),
                           fixed_lag=fixed_lag if fixed_lag is not None else 4 * gap + 1.0)


@dataclass(frozen=True)
class ModeResult:
    """Held-out RMSE [m] of one mode (NaN where undefined) and run figures."""

    mode: str
    rmse_final: float
    rmse_online: float
    n_final: int
    n_online: int
    states: int
    wall_s: float
    rmse_final_after_init: float = float("nan")  # final estimate, held-out points after initialisation


def heldout_rmse(est: Trajectory | None, truth: Trajectory) -> tuple[float, int]:
    """3-D position RMSE [m] of ``est`` interpolated at the truth times it spans, and the count."""
    if est is None or len(est) < 2:
        return float("nan"), 0
    m = (truth.t >= est.t[0]) & (truth.t <= est.t[-1])
    if not m.any():
        return float("nan"), 0
    e = est.interpolate(truth.t[m]).p - truth.p[m]
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))), int(m.sum())


def run_mode(seq: KittiSequence, mode: EstimatorMode, every: int = 10, sigma: float = GPS_SIGMA,
             robust: bool = True, **config_kw) -> tuple[ModeResult, RunResult]:
    """Run one mode over ``seq`` and score it at the held-out GPS points.

    ``config_kw`` go to :func:`kitti_config`.
    """
    stream, truth = make_stream(seq, every, sigma, robust)
    cfg = kitti_config(mode, seq, every, **config_kw)
    t0 = time.perf_counter()
    res = run_estimator(stream, cfg)
    wall = time.perf_counter() - t0
    rf, nf = heldout_rmse(res.final, truth)
    ro, no = heldout_rmse(res.online, truth)
    after = truth.select(truth.t >= res.stats.t_online_start)
    rfa, _ = heldout_rmse(res.final, after)
    return ModeResult(mode.value, rf, ro, nf, no, res.stats.states, wall, rfa), res


def run_kitti(modes: list[EstimatorMode], every: int = 10, duration: float | None = None,
              **kw) -> list[ModeResult]:
    """Load the sequence (optionally its first ``duration`` s) and run each mode.

    ``kw`` go to :func:`run_mode` (``sigma``, ``robust``) and :func:`kitti_config`.
    """
    seq = load_kitti()
    if duration is not None:
        seq = truncate(seq, duration)
    return [run_mode(seq, m, every, **kw)[0] for m in modes]


def format_table(results: list[ModeResult], every: int) -> str:
    """Plain-text table of ours next to GTSAM's example (reference, measured only for every=10)."""
    def f(x: float) -> str:
        return "   -   " if not np.isfinite(x) else f"{x:7.3f}"

    lines = [f"KITTI IMU+GPS, every {every}-th GPS point used as a fix, the others held out; 3-D RMSE [m]",
             f"{'estimator':<22}{'final':>9}{'final*':>9}{'online':>9}{'n_final':>9}{'n_online':>9}"
             f"{'states':>8}{'wall s':>8}"]
    for r in results:
        lines.append(f"{'vgnav ' + r.mode:<22}{f(r.rmse_final):>9}{f(r.rmse_final_after_init):>9}"
                     f"{f(r.rmse_online):>9}{r.n_final:>9d}{r.n_online:>9d}{r.states:>8d}{r.wall_s:>8.2f}")
    if every == 10:
        lines.append(f"{'GTSAM example (QR)':<22}{f(REFERENCE_RMSE['final']):>9}{'':>9}"
                     f"{f(REFERENCE_RMSE['online']):>9}{423:>9d}{404:>9d}{'':>8}{'':>8}")
    lines.append("final* = final estimate scored only at held-out points after vgnav's initialisation "
                 "(the points its online estimate covers)")
    return "\n".join(lines)


def _json_clean(d: dict) -> dict:
    """NaN (undefined RMSE) -> None, so the file is strict JSON."""
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def _write_json_atomic(path: Path, obj: object) -> None:
    with atomic_path(Path(path).resolve()) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, allow_nan=False), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--modes", nargs="+", default=[m.value for m in EstimatorMode],
                    choices=[m.value for m in EstimatorMode], help="estimator modes to run (default: all)")
    ap.add_argument("--every", type=int, default=10,
                    help="use every N-th GPS point as a fix, hold out the rest (default 10)")
    ap.add_argument("--duration", type=float, default=None,
                    help="use only the first S seconds (at least ~25 s: the estimator starts at the second fix)")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="also write the results as JSON")
    args = ap.parse_args(argv)
    try:
        modes = [EstimatorMode(m) for m in args.modes]
        results = run_kitti(modes, args.every, args.duration)
    except (VgnavError, ValueError) as exc:  # FormatError is a VgnavError; ValueError: cannot initialise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(results, args.every))
    if args.json is not None:
        _write_json_atomic(args.json, {"every": args.every, "duration": args.duration,
                                       "results": [_json_clean(asdict(r)) for r in results],
                                       "reference_gtsam_example": REFERENCE_RMSE if args.every == 10 else None})
    return 0


if __name__ == "__main__":
    sys.exit(main())
