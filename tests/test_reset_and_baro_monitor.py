"""Unit checks of two robustness pieces against closed-form truth.

* ``MarginalizingFilter.inflate``: a reset widens the position and velocity variance of
  every state in the window by the factor (capped at ``MAX_INFLATION``), keeps every
  other variance, and keeps the covariance positive definite.
* ``BaroStepMonitor``: a step of the raw barometer series is found between two samples
  (no baseline needed, so also right after start-up), removed from every later sample
  and reported as a ``baro`` fault; a smooth climb is not. The barometer bias starts at
  the level the samples before the start show, and the monitor primed with those
  samples takes the same level as its reference.
"""

from __future__ import annotations

from types import SimpleNamespace

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X

from vgnav.estimation.filter import MAX_INFLATION, FilterConfig, MarginalizingFilter
from vgnav.estimation.timeline import GraphUpdate
from vgnav.sensors.base import MonitorContext
from vgnav.sensors.baro import BARO_BIAS, BaroAltitude, BaroStepMonitor


def _filter_with_one_state() -> MarginalizingFilter:
    flt = MarginalizingFilter(FilterConfig(lag=10.0))
    u = GraphUpdate()
    u.values.insert(X(0), gtsam.Pose3())
    u.values.insert(V(0), np.zeros(3))
    u.values.insert(B(0), gtsam.imuBias.ConstantBias())
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    cov6 = A @ A.T + 6 * np.eye(6)  # correlated rotation / translation
    u.factors.append((0, gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Gaussian.Covariance(cov6))))
    u.factors.append((1, gtsam.PriorFactorVector(V(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.5))))
    u.factors.append((2, gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(),
                                                       gtsam.noiseModel.Isotropic.Sigma(6, 0.01))))
    u.timestamps[X(0)] = u.timestamps[V(0)] = u.timestamps[B(0)] = 0.0
    flt.update(u)
    return flt


@pytest.mark.parametrize("factor", [4.0, 1e7])
def test_reset_inflates_only_position_and_velocity(factor) -> None:
    flt = _filter_with_one_state()
    keys = [X(0), V(0), B(0)]
    before = flt.covariance(keys)
    flt.inflate(factor)
    after = flt.covariance(keys)
    f = min(factor, MAX_INFLATION)
    d0, d1 = np.diag(before), np.diag(after)
    nav = np.r_[3:6, 6:9]                    # Pose3 translation, then velocity
    other = np.r_[0:3, 9:15]                 # rotation, biases
    np.testing.assert_allclose(d1[nav], f * d0[nav], rtol=1e-6)
    np.testing.assert_allclose(d1[other], d0[other], rtol=1e-6)
    assert np.linalg.eigvalsh(0.5 * (after + after.T)).min() > 0


def _ctx(t: float, z: float, vz: float = 0.0) -> MonitorContext:
    return MonitorContext(t=t, p_world=np.array([0.0, 0.0, z]), v_world=np.array([0.0, 0.0, vz]),
                          sigma_p=np.full(3, 2.0), seconds_unaided=0.5)


def test_raw_baro_jump_is_removed_from_later_samples_even_before_a_baseline() -> None:
    mon = BaroStepMonitor()
    rng = np.random.default_rng(1)
    out, events = [], []
    for k in range(60):                      # 3 s at 20 Hz, a +50 m step at 0.4 s
        t = 0.05 * k
        alt = 100.0 + rng.normal(0.0, 0.3) + (50.0 if t >= 0.4 else 0.0)
        m, ev = mon.check(BaroAltitude(t=t, altitude=alt, sigma=0.3), _ctx(t, 100.0))
        out.append(m)
        if ev is not None:
            events.append(ev)
    assert len(events) == 1 and events[0].kind == "baro"
    assert events[0].t_start == pytest.approx(0.35) and events[0].t_end == pytest.approx(0.4)
    used = np.array([m.altitude for m in out if m is not None])
    assert np.all(np.abs(used - 100.0) < 2.0)  # every later sample back on the true level


def test_a_climb_at_the_predicted_rate_is_not_a_jump() -> None:
    mon = BaroStepMonitor()
    for k in range(100):                     # climbing at 8 m/s: 0.4 m per sample
        t = 0.05 * k
        m, ev = mon.check(BaroAltitude(t=t, altitude=100.0 + 8.0 * t, sigma=0.3), _ctx(t, 100.0 + 8.0 * t, 8.0))
        assert ev is None and m is not None and m.altitude == pytest.approx(100.0 + 8.0 * t)


@pytest.mark.parametrize("t_step", [2.5, 3.0, 3.2])
def test_bias_start_value_and_primed_monitor_agree_on_the_level_at_t0(t_step) -> None:
    t0, offset, step = 3.0, 60.0, 50.0     # the barometer reads 60 m high, then +50 m at t_step
    ts = np.arange(0.0, 3.5, 0.05)
    true_z = 200.0
    alt = true_z + offset + np.where(ts >= t_step - 1e-9, step, 0.0)
    samples = [BaroAltitude(t=float(t), altitude=float(a), sigma=0.3) for t, a in zip(ts, alt)]
    T = np.eye(4)
    T[2, 3] = true_z
    bias0 = BaroAltitude.block_start_value(BARO_BIAS, samples, SimpleNamespace(world_T_body=T), t0)[0]
    mon = BaroStepMonitor()
    events = mon.prime(samples, t0)
    assert (len(events) == 1) == (t_step > t0)  # a jump after t0 is found and reported
    m, _ = mon.check(BaroAltitude(t=3.5, altitude=float(alt[-1]), sigma=0.3), None)
    # what the estimator is given after the start is consistent with the bias it starts with
    assert m.altitude - bias0 == pytest.approx(true_z, abs=1e-6)
