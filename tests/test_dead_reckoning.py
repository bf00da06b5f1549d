"""Long dead reckoning stays sane (faults case B3: fixes for the first 5 s of a 60 s survey).

Before: full iSAM2 reached 1e12 m with non-PD covariances. Now a diverging incremental
solution is detected (a state beyond 340 m/s) and reset from a damped LM solve of its own
factors, the reset is flagged, and every mode's covariance stays positive definite.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.health import covariance_ok
from vgnav.estimation.stream import StreamOptions, flight_stream, groundtruth_trajectory
from vgnav.sim import Scenario, SimConfig, simulate


@pytest.fixture(scope="module")
def runs():
    fl = simulate(SimConfig(Scenario.SURVEY, seed=0, duration=60.0))  # what `vgnav simulate survey` writes
    stream = flight_stream(fl, StreamOptions(fix_until=5.0))
    gt = groundtruth_trajectory(fl)
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for mode in EstimatorMode:
            out[mode] = run_estimator(stream, EstimatorConfig(mode=mode))
    return out, gt


def _err(traj, gt):
    return np.linalg.norm(traj.p - gt.interpolate(traj.t).p, axis=1)


def test_every_mode_stays_finite_pd_and_flagged(runs) -> None:
    out, gt = runs
    batch_max = _err(out[EstimatorMode.BATCH].final, gt).max()
    assert batch_max < 500.0                       # 55 s of tactical-grade dead reckoning
    for mode, r in out.items():
        for traj, health in ((r.final, r.health_final), (r.online, r.health_online)):
            if traj is None:
                continue
            assert np.all(np.isfinite(traj.p)) and np.all(np.isfinite(traj.v))
            assert all(covariance_ok(c) for c in traj.cov_p), mode
            # was 1.4e14 m for iSAM2 online; online dead reckoning is still far worse than the
            # smoothed estimate (documented in docs/estimation.md), but bounded
            assert _err(traj, gt).max() < (1e4 if traj is r.final else 5e4), mode
            late = traj.t > 12.0
            assert all("dead_reckoning" in f for f, x in zip(health.flags, late) if x)


def test_full_isam2_final_is_within_a_few_times_batch(runs) -> None:
    out, gt = runs
    e_b = np.sqrt(np.mean(_err(out[EstimatorMode.BATCH].final, gt) ** 2))
    e_i = np.sqrt(np.mean(_err(out[EstimatorMode.ISAM2].final, gt) ** 2))
    assert e_i < 3.0 * e_b + 20.0
    r = out[EstimatorMode.ISAM2]
    if r.stats.resets:                             # a reset, when it happens, is in the health flags
        assert r.health_online.any_flag("reset") or r.health_final.any_flag("reset")
