"""Health flags (vgnav.estimation.health) against closed-form cases and a simulated outage.

The flags use no ground truth; these tests check them against what is known by
construction: where fixes stop, which innovations are inflated, which covariance is
not positive definite.
"""

from __future__ import annotations

import numpy as np
import pytest

from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.health import (VOCABULARY, HealthConfig, Innovation, aiding_window, covariance_ok,
                                     format_flags, health_track, inconsistent_after, nis_bound,
                                     seconds_unaided)
from vgnav.estimation.stream import StreamOptions, flight_stream
from vgnav.sim import FixParams, Scenario, SimConfig, simulate


def test_vocabulary_is_fixed_and_ordered() -> None:
    assert VOCABULARY == ("init", "aided", "dead_reckoning", "reset", "inconsistent")
    assert format_flags(frozenset({"inconsistent", "aided", "init"})) == "init|aided|inconsistent"
    assert format_flags(frozenset({"aided", "fault_baro"})) == "aided|fault_baro"


def test_seconds_unaided_causal_and_nearest() -> None:
    aids = np.array([1.0, 2.0, 10.0])
    t = np.array([0.5, 1.5, 6.0, 9.0, 12.0])
    np.testing.assert_allclose(seconds_unaided(t, aids, causal=True), [np.inf, 0.5, 4.0, 7.0, 2.0])
    np.testing.assert_allclose(seconds_unaided(t, aids, causal=False), [0.5, 0.5, 4.0, 1.0, 2.0])
    assert np.all(np.isinf(seconds_unaided(t, np.array([]), causal=True)))


def test_aiding_window_scales_with_the_fix_interval() -> None:
    cfg = HealthConfig(dead_reckoning_factor=3.0, min_aided_window=2.0)
    assert aiding_window(np.arange(0, 100, 0.5), cfg) == pytest.approx(2.0)    # 2 Hz: the floor
    assert aiding_window(np.arange(0, 300, 15.0), cfg) == pytest.approx(45.0)  # sparse fixes are aiding
    assert aiding_window(np.array([3.0]), cfg) == pytest.approx(2.0)


def test_nis_window_flags_inflated_innovations_only() -> None:
    rng = np.random.default_rng(1)
    n = 200
    nis = rng.chisquare(3, n)
    nis[120:140] *= 25.0                             # errors 5x what the estimator believes
    innov = [Innovation(t=float(k), arrival=float(k) + 0.5, sensor="position_fix", norm=1.0, nis=float(v), dof=3)
             for k, v in enumerate(nis)]
    t = np.arange(0.0, n, 1.0) + 0.6
    bad = inconsistent_after(innov, t, HealthConfig(nis_window=10, nis_quantile=0.999), causal=True)
    assert bad[125:140].all()
    assert not bad[:115].any() and not bad[155:].any()
    # the bound is the chi-square quantile of the window's sum, divided by the window
    assert nis_bound(10, 3, 0.999) == pytest.approx(59.703 / 10, rel=1e-3)


def test_covariance_checks_and_init_until_yaw_known() -> None:
    assert covariance_ok(np.eye(3)) and covariance_ok(None)
    assert not covariance_ok(np.diag([1.0, -1.0, 1.0])) and not covariance_ok(np.full((3, 3), np.nan))
    t = np.arange(10.0)
    yaw_sigma = np.radians([30, 20, 10, 6, 4, 3, 8, 3, 3, 3])   # known from k = 4 on (no relapse to init)
    cov_ok = np.ones(10, bool)
    cov_ok[7] = False
    h = health_track(t, np.arange(10.0), causal=True, yaw_sigma=yaw_sigma, cov_ok=cov_ok)
    assert [("init" in f) for f in h.flags] == [True] * 4 + [False] * 6
    assert [("inconsistent" in f) for f in h.flags] == [k == 7 for k in range(10)]
    assert h.counts()["aided"] == 10 and h.counts()["dead_reckoning"] == 0


def test_outage_is_dead_reckoning_in_every_mode() -> None:
    """A 60 s survey whose fixes stop at 20 s: flagged from shortly after on, never before."""
    fl = simulate(SimConfig(Scenario.SURVEY, seed=2, duration=45.0, fix=FixParams(rate_hz=1.0, delay_s=0.485)))
    stream = flight_stream(fl, StreamOptions(fix_until=20.0))
    for mode in (EstimatorMode.BATCH, EstimatorMode.FILTER, EstimatorMode.FIXED_LAG):
        r = run_estimator(stream, EstimatorConfig(mode=mode))
        for track in (r.health_final, r.health_online):
            if track is None:
                continue
            dr = np.array(["dead_reckoning" in f for f in track.flags])
            assert not dr[track.t < 19.0].any()
            assert dr[track.t > 24.0].all()
            assert all(("aided" in f) != ("dead_reckoning" in f) for f in track.flags)
        assert len(r.innovations) >= 15 and all(np.isfinite(i.nis) for i in r.innovations)


def test_fault_events_flag_the_states_around_them() -> None:
    from vgnav.estimation.health import FaultEvent
    t = np.arange(0.0, 10.0, 1.0)
    ev = FaultEvent(kind="imu_clip", t_start=3.2, t_end=3.7, count=100)
    h = health_track(t, t, causal=True, faults=(ev,))
    assert [("fault_imu_clip" in f) for f in h.flags] == [k in (3, 4) for k in range(10)]
    assert h.counts()["fault_imu_clip"] == 2 and ev.flag == "fault_imu_clip"
