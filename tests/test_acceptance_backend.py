"""Back-end acceptance on simulated survey flights (slow: run by the second CI step).

Figures printed here are the ones quoted in the issue's closing note
(``pytest -m slow -s tests/test_acceptance_backend.py``).
"""

from __future__ import annotations

import numpy as np
import pytest

from vgnav.estimation.config import DelayPolicy, EstimatorConfig, EstimatorMode
from vgnav.estimation.stream import groundtruth_trajectory
from vgnav.runner import RunOptions, run_flight
from vgnav.sim import FixParams, Scenario, SimConfig, simulate

pytestmark = pytest.mark.slow
SEEDS = (1, 2)


def _survey(seed: int, delay: float, outages=()):
    fix = FixParams(rate_hz=2.0, sigma_h=3.0, sigma_v=3.0, delay_s=delay, outages=outages)
    return simulate(SimConfig(scenario=Scenario.SURVEY, seed=seed, fix=fix))


def _run(flight, modes, policy=DelayPolicy.CAPTURE):
    return run_flight(flight, RunOptions(modes=modes, base=EstimatorConfig(delay_policy=policy)))


@pytest.fixture(scope="module")
def delay_results():
    rows = {}
    for seed in SEEDS:
        zero = _run(_survey(seed, 0.0), (EstimatorMode.FILTER,))
        delayed_flight = _survey(seed, 0.485)
        cap = _run(delayed_flight, (EstimatorMode.FILTER, EstimatorMode.BATCH))
        arr = _run(delayed_flight, (EstimatorMode.FILTER,), DelayPolicy.AT_ARRIVAL)
        fwd = _run(delayed_flight, (EstimatorMode.FILTER,), DelayPolicy.SHIFT_FORWARD)
        rows[seed] = {
            "batch": cap[EstimatorMode.BATCH].final_report.raw.rmse,
            "zero_delay": zero[EstimatorMode.FILTER].online_report.raw.rmse,
            "capture": cap[EstimatorMode.FILTER].online_report.raw.rmse,
            "shift_forward": fwd[EstimatorMode.FILTER].online_report.raw.rmse,
            "at_arrival": arr[EstimatorMode.FILTER].online_report.raw.rmse,
        }
    print("\nsurvey, 2 Hz fixes sigma 3 m, 0.485 s delay: RMSE [m]")
    print(f"{'seed':>4} {'batch':>6} {'filter online: zero delay':>26} {'capture':>8} {'shift-fwd':>9} {'at-arrival':>10}")
    for seed, r in rows.items():
        print(f"{seed:>4} {r['batch']:6.2f} {r['zero_delay']:26.2f} {r['capture']:8.2f} {r['shift_forward']:9.2f} "
              f"{r['at_arrival']:10.2f}")
    return rows


def test_batch_rmse_near_sensor_limit(delay_results):
    for r in delay_results.values():
        assert r["batch"] < 1.5


def test_filter_online_rmse_within_3m(delay_results):
    for r in delay_results.values():
        assert r["capture"] < 3.0


def test_delay_handled_close_to_zero_delay_and_naive_clearly_worse(delay_results):
    for r in delay_results.values():
        # Measured: +10..12 % (the newest fix is inherently ~0.5 s older); naive: >2x.
        assert r["capture"] < 1.15 * r["zero_delay"]
        assert r["shift_forward"] < 1.25 * r["zero_delay"]
        assert r["at_arrival"] > 1.8 * r["capture"]


def test_fix_outage_bounded_and_smoother_sigma_contains_truth():
    outage = (150.0, 60.0)
    flight = _survey(1, 0.485, outages=(outage,))
    gt = groundtruth_trajectory(flight)
    res = _run(flight, (EstimatorMode.BATCH, EstimatorMode.ISAM2, EstimatorMode.FILTER))
    print("\n60 s fix outage (150-210 s):")
    for mode, oc in res.items():
        for kind in ("final", "online"):
            tr = getattr(oc.result, kind)
            if tr is None:
                continue
            e = tr.p - gt.interpolate(tr.t).p
            sd = np.sqrt(np.diagonal(tr.cov_p, axis1=1, axis2=2))
            w = (tr.t >= outage[0]) & (tr.t < outage[0] + outage[1])
            after = (tr.t >= outage[0] + outage[1] + 20.0)
            inside = np.all(np.abs(e) <= 3 * sd, axis=1)
            emax = np.linalg.norm(e[w], axis=1).max()
            print(f"  {mode.value:<9} {kind:<6} max error in outage {emax:6.1f} m, "
                  f"after +20 s {np.linalg.norm(e[after], axis=1).max():5.1f} m, inside 3 sigma {inside[w].mean():.3f}")
            # Recovered once fixes return.
            assert np.linalg.norm(e[after], axis=1).max() < 10.0
            if mode is not EstimatorMode.FILTER and kind == "final":
                # Smoothed through the outage: small error, truth inside the 3 sigma bounds.
                assert emax < 15.0
                assert inside[w].all(), f"{mode.value}: truth outside the smoother's 3 sigma bounds"
            else:
                # Causal estimates dead-reckon for 60 s: bounded, and (nearly) consistent.
                assert emax < 400.0
                assert inside[w].mean() > 0.9
