"""Estimation faults of the faults issue, rebuilt in pytest from a fresh simulated flight.

B7 (baro step +50 m / +10 m), B2 (one fix repeated 10x), B9d (fixes before the first IMU
sample): every mode runs, stays sane against the clean run (batch RMSE <= 2x clean + 2 m,
online <= 3x clean + 5 m, covariance PD) and the affected states carry the fault's flag.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import replace

import numpy as np
import pytest

from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.health import covariance_ok
from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
from vgnav.sim import Scenario, SimConfig, simulate

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def clean():
    fl = simulate(SimConfig(Scenario.SURVEY, seed=0, duration=40.0))
    return fl, _run_all(fl)


def _rmse(traj, gt):
    e = np.linalg.norm(traj.p - gt.interpolate(traj.t).p, axis=1)
    return float(np.sqrt(np.mean(e ** 2)))


QUICK = (EstimatorMode.BATCH, EstimatorMode.FILTER)


def _run_all(fl, modes=tuple(EstimatorMode)):
    stream = flight_stream(fl)
    gt = groundtruth_trajectory(fl)
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for mode in modes:
            r = run_estimator(stream, EstimatorConfig(mode=mode))
            out[mode] = (r, _rmse(r.final, gt), None if r.online is None else _rmse(r.online, gt))
    return out


def _check_sane_and_flagged(clean_runs, runs, flag: str | None, t_from: float = 0.0) -> None:
    for mode, (r, fin, onl) in runs.items():
        _, fin0, onl0 = clean_runs[mode]
        assert fin <= 2 * fin0 + 2.0, (mode, fin, fin0)
        if onl is not None:
            assert onl <= 3 * onl0 + 5.0, (mode, onl, onl0)
        for traj in (r.final, r.online):
            if traj is not None and traj.cov_p is not None:
                assert all(covariance_ok(c) for c in traj.cov_p)
        if flag is not None:
            for h in (r.health_final, r.health_online):
                if h is None:
                    continue
                flagged = np.array([flag in f for f in h.flags])
                assert flagged.any(), (mode, flag)
                assert not flagged[h.t < t_from - 1.0].any(), (mode, "flagged before the fault")


@pytest.mark.parametrize("step", [50.0, 10.0])
def test_baro_step_is_detected_isolated_and_flagged(clean, step) -> None:
    fl, clean_runs = clean
    b = fl.sensor("baro")
    alt = np.where(b.stamps_ns >= T0 + 25 * 10 ** 9, b.altitude + step, b.altitude)
    faulty = replace(fl, sensors={**fl.sensors, "baro": replace(b, altitude=alt)})
    runs = _run_all(faulty, tuple(EstimatorMode) if step > 20 else QUICK)
    _check_sane_and_flagged(clean_runs, runs, "fault_baro", t_from=25.0)
    for r, *_ in runs.values():
        ev = [e for e in r.faults if e.kind == "baro"]
        assert len(ev) == 1 and abs(ev[0].t_start - 25.0) < 0.3
        size = float(re.search(r"step ([+-][0-9.]+) m", ev[0].detail).group(1))
        assert size == pytest.approx(step, abs=2.0)


def test_repeated_fix_is_dropped_and_counted(clean) -> None:
    fl, clean_runs = clean
    fx = fl.fix
    k = 20
    rep = np.r_[np.arange(k + 1), np.full(9, k), np.arange(k + 1, fx.stamps_ns.size)]
    faulty = replace(fl, fix=replace(fx, stamps_ns=fx.stamps_ns[rep], arrival_ns=fx.arrival_ns[rep],
                                     position=fx.position[rep], sigma=fx.sigma[rep]))
    runs = _run_all(faulty, QUICK)
    _check_sane_and_flagged(clean_runs, runs, "fault_duplicate_fix")
    for mode, (r, fin, _) in runs.items():
        ev = [e for e in r.faults if e.kind == "duplicate_fix"]
        assert len(ev) == 1 and ev[0].count == 9
        assert fin == pytest.approx(clean_runs[mode][1], rel=1e-9)   # exactly the clean run


def test_fixes_before_the_first_imu_sample_are_skipped_and_counted(clean) -> None:
    fl, clean_runs = clean
    fx = fl.fix
    pre = np.array([-2, -1], np.int64) * 10 ** 9 + fx.stamps_ns[0]
    faulty = replace(fl, fix=replace(fx, stamps_ns=np.r_[pre, fx.stamps_ns],
                                     arrival_ns=np.r_[pre + (fx.arrival_ns[0] - fx.stamps_ns[0]), fx.arrival_ns],
                                     position=np.vstack([fx.position[:2], fx.position]),
                                     sigma=np.vstack([fx.sigma[:2], fx.sigma])))
    runs = _run_all(faulty, QUICK)
    _check_sane_and_flagged(clean_runs, runs, None)
    for r, *_ in runs.values():
        ev = [e for e in r.faults if e.kind == "fix_outside_imu"]
        assert len(ev) == 1 and ev[0].count == 2
