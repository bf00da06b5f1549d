"""IMU faults (faults issue A7, B6, B5, A10, A26): RMSE of every mode, clean against faulted.

Each case is rebuilt from a fresh simulated survey (``vgnav.sim``, seed 0, no camera),
as ``../shared/repro/faults-2026-12-20.sh`` builds it from ``vgnav simulate survey``:

* ``A7-10s`` / ``A7-2s`` / ``A7-0.3s``: an IMU gap (simulator dropout) starting at 10 s;
* ``B6``: a 0.5 s saturation plateau (100 samples at 200 Hz from sample 4000: gyro x 34.9 rad/s,
  accel x 156.9 m/s^2) on the 60 s flight;
* ``B5``: six accelerometer-x spikes of 500 m/s^2 (samples 3000, 3001, 6000, 9000-9002);
* ``A10``: one accelerometer value 1e300 (sample 2000);
* ``A26``: the IMU ends at 10 s of a 30 s flight (RMSE over the estimated span).

Per case and mode it prints the final (and online) RMSE [m] of the clean and the faulted
flight, the ratio limits of the issue ("sane": batch <= 2x clean + 2 m, online <= 3x + 5 m)
and the share of states carrying the case's ``fault_*`` flag. Asserts nothing, writes nothing::

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_imu_faults.py [--cases A7-10s B6 ...]
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from dataclasses import replace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from vgnav.estimation.config import EstimatorConfig, EstimatorMode  # noqa: E402
from vgnav.estimation.driver import run_estimator  # noqa: E402
from vgnav.estimation.stream import flight_stream, groundtruth_trajectory  # noqa: E402
from vgnav.sim import Scenario, SimConfig, simulate  # noqa: E402
from vgnav.sim.imu import ImuRealities  # noqa: E402


def _imu_edit(fl, fn):
    g, a = fl.imu.gyro.copy(), fl.imu.accel.copy()
    fn(g, a)
    return replace(fl, imu=replace(fl.imu, gyro=g, accel=a))


def _clip(g, a):
    g[4000:4100, 0] = 34.9
    a[4000:4100, 0] = 156.9


def _spikes(g, a):
    a[[3000, 3001, 6000, 9000, 9001, 9002], 0] = 500.0


def _huge(g, a):
    a[2000, 0] = 1e300


def _cut(fl, t_end):
    keep = fl.imu.stamps_ns < fl.imu.stamps_ns[0] + int(t_end * 1e9)
    return replace(fl, imu=replace(fl.imu, stamps_ns=fl.imu.stamps_ns[keep], gyro=fl.imu.gyro[keep],
                                   accel=fl.imu.accel[keep]))


def cases(seed: int = 0) -> dict[str, tuple[SimConfig, object, str]]:
    """name -> (simulator config of the clean flight, faulted flight builder, fault flag)."""
    s30 = SimConfig(Scenario.SURVEY, seed=seed, duration=30.0)
    s60 = SimConfig(Scenario.SURVEY, seed=seed, duration=60.0)

    def gap(length):
        cfg = replace(s30, imu_realities=ImuRealities(dropouts=((10.0, length),)))
        return lambda _fl: simulate(cfg)

    return {
        "A7-10s": (s30, gap(10.0), "fault_imu_gap"),
        "A7-2s": (s30, gap(2.0), "fault_imu_gap"),
        "A7-0.3s": (s30, gap(0.3), "fault_imu_gap"),
        "B6": (s60, lambda fl: _imu_edit(fl, _clip), "fault_imu_clip"),
        "B5": (s60, lambda fl: _imu_edit(fl, _spikes), "fault_imu_spike"),
        "A10": (s30, lambda fl: _imu_edit(fl, _huge), "fault_imu_impossible"),
        "A26": (s30, lambda fl: _cut(fl, 10.0), "fault_imu_end"),
    }


def _rmse(traj, gt) -> float:
    e = np.linalg.norm(traj.p - gt.interpolate(traj.t).p, axis=1)
    return float(np.sqrt(np.mean(e ** 2)))


def run_modes(fl, modes=tuple(EstimatorMode)) -> dict:
    """mode -> (RunResult, final RMSE, online RMSE or None)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stream = flight_stream(fl)
        gt = groundtruth_trajectory(fl)
        out = {}
        for mode in modes:
            r = run_estimator(stream, EstimatorConfig(mode=mode))
            out[mode] = (r, _rmse(r.final, gt), None if r.online is None else _rmse(r.online, gt))
    return out


def _share(r, flag: str) -> float:
    h = r.health_online or r.health_final
    return float(np.mean([flag in f for f in h.flags])) if h is not None and h.flags else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    all_cases = cases(args.seed)
    names = args.cases or list(all_cases)
    clean_cache: dict = {}
    print(f"{'case':<8} {'mode':<9} {'fin clean':>9} {'fin fault':>9} {'limit':>6} "
          f"{'onl clean':>9} {'onl fault':>9} {'limit':>6} {'flagged':>7}  sane  wall")
    for name in names:
        cfg, build, flag = all_cases[name]
        if cfg not in clean_cache:
            clean_cache[cfg] = (simulate(cfg), None)
            clean_cache[cfg] = (clean_cache[cfg][0], run_modes(clean_cache[cfg][0]))
        fl, clean = clean_cache[cfg]
        t0 = time.perf_counter()
        faulted = run_modes(build(fl))
        wall = time.perf_counter() - t0
        for mode, (r, fin, onl) in faulted.items():
            _, fin0, onl0 = clean[mode]
            lim_f, lim_o = 2 * fin0 + 2.0, (None if onl0 is None else 3 * onl0 + 5.0)
            sane = fin <= lim_f and (onl is None or onl <= lim_o)
            o = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
            print(f"{name:<8} {mode.value:<9} {fin0:9.2f} {fin:9.2f} {lim_f:6.1f} {o(onl0):>9} {o(onl):>9} "
                  f"{o(lim_o):>6} {_share(r, flag):7.1%}  {'yes' if sane else 'NO':<4}  {wall:.0f}s")


if __name__ == "__main__":
    main()
