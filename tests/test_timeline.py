"""Tests of vgnav.estimation.timeline.StateTimeline and GraphUpdate."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X, Z

from vgnav.estimation import factors as F
from vgnav.estimation.backends import IncrementalBackend, SmootherConfig
from vgnav.estimation.timeline import GraphUpdate, StateEstimate, StateTimeline, TimelineConfig
from vgnav.sensors.baro import BARO_BIAS

IMU_DT = 0.005
G = F.GRAVITY


def _prior(v=(0.0, 0.0, 0.0)) -> F.StatePrior:
    return F.StatePrior(world_T_body=np.eye(4), v_world=np.array(v, float))


def _fixed_estimate(v=(0.0, 0.0, 0.0)):
    est = StateEstimate(gtsam.NavState(gtsam.Pose3(), np.array(v, float)), gtsam.imuBias.ConstantBias())
    return lambda i: est


def _stationary(t0: float, t1: float):
    t = np.arange(t0, t1 + 1e-9, IMU_DT)
    return t, np.zeros((t.size, 3)), np.tile([0.0, 0.0, G], (t.size, 1))


def _timeline(split=True, rate=5.0, horizon=5.0, baro=None, imu_until=2.0):
    tl = StateTimeline(TimelineConfig(keyframe_rate_hz=rate, split=split, horizon=horizon,
                                      blocks=() if baro is None else (replace(BARO_BIAS, random_walk=baro),)),
                       F.ImuModelConfig())
    tl.add_imu(*_stationary(0.0, imu_until))
    return tl


def _imu_handles(upd: GraphUpdate) -> dict[tuple[int, int], list[int]]:
    """(a, b) -> handles of the factors between states a and b, from the update's factors."""
    out: dict[tuple[int, int], list[int]] = {}
    for h, f in upd.factors:
        syms = [gtsam.Symbol(k) for k in f.keys()]
        idx = sorted({s.index() for s in syms})
        if len(idx) == 2:
            out.setdefault((idx[0], idx[1]), []).append(h)
    return out


# -- keyframes ---------------------------------------------------------------------------

def test_keyframes_appear_at_the_configured_rate_as_imu_arrives():
    tl = StateTimeline(TimelineConfig(keyframe_rate_hz=5.0), F.ImuModelConfig())
    t, g, a = _stationary(0.0, 3.0)
    tl.add_imu(t[:1], g[:1], a[:1])
    upd = tl.start(0.0, _prior())
    assert upd.new_states == [0] and tl.times == [0.0]
    est = _fixed_estimate()
    counts = []
    for lo in range(1, t.size, 100):  # 0.5 s blocks
        tl.add_imu(t[lo:lo + 100], g[lo:lo + 100], a[lo:lo + 100])
        u = tl.advance(est)
        counts.append(len(u.new_states))
        for i in u.new_states:  # each new state: pose, velocity, bias keys with timestamps
            for k in (X(i), V(i), B(i)):
                assert u.values.exists(k) and u.timestamps[k] == pytest.approx(tl.state_time[i])
            assert not u.values.exists(Z(i))
    np.testing.assert_allclose(tl.times, np.arange(0.0, 3.0 + 1e-9, 0.2), atol=1e-9)
    assert sum(counts) == 15
    assert all(c in (2, 3) for c in counts)  # 2.5 keyframes per 0.5 s
    assert tl.chain == sorted(tl.chain) and tl.state_time[tl.chain[-1]] == pytest.approx(3.0)


def test_keyframe_values_are_imu_predictions_of_the_estimate():
    tl = _timeline(imu_until=1.0)
    tl.start(0.0, _prior())
    u = tl.advance(_fixed_estimate(v=(2.0, 0.0, 0.0)))
    # each state is predicted from the previous *predicted* state: x = 2 m/s * t
    for i in u.new_states:
        t = tl.state_time[i]
        np.testing.assert_allclose(u.values.atPose3(X(i)).translation(), [2.0 * t, 0, 0], atol=1e-9)
        np.testing.assert_allclose(u.values.atVector(V(i)), [2.0, 0, 0], atol=1e-9)


def test_baro_states_and_links():
    tl = _timeline(baro=0.05, imu_until=0.5)
    up0 = tl.start(0.0, _prior())
    assert up0.values.exists(Z(0)) and len(up0.factors) == 4  # pose, velocity, bias, baro-bias priors
    u = tl.advance(_fixed_estimate())
    assert u.new_states == [1, 2]
    links = _imu_handles(u)
    assert set(links) == {(0, 1), (1, 2)}
    assert all(len(h) == 2 for h in links.values())  # IMU + baro-bias random walk
    assert all(u.values.exists(Z(i)) for i in u.new_states)


def test_start_twice_is_refused():
    tl = _timeline()
    tl.start(0.0, _prior())
    with pytest.raises(RuntimeError):
        tl.start(0.5, _prior())


def test_imu_must_increase():
    tl = _timeline(imu_until=1.0)
    with pytest.raises(ValueError):
        tl.add_imu(np.array([0.5]), np.zeros((1, 3)), np.zeros((1, 3)))


# -- state insertion ---------------------------------------------------------------------

def _started(split=True, baro=None, horizon=5.0):
    tl = _timeline(split=split, baro=baro, horizon=horizon)
    u0 = tl.start(0.0, _prior())
    u = tl.advance(_fixed_estimate())
    return tl, u0, u


@pytest.mark.parametrize("baro", [None, 0.05])
def test_split_replaces_the_spanning_imu_factor(baro):
    tl, _, u = _started(split=True, baro=baro)
    links = _imu_handles(u)
    a, b = 1, 2  # states at 0.2 and 0.4
    assert tl.state_time[a] == pytest.approx(0.2) and tl.state_time[b] == pytest.approx(0.4)
    i, upd = tl.state_at(0.3, _fixed_estimate())
    assert i is not None and i not in (a, b)
    assert sorted(upd.removed) == sorted(links[(a, b)])  # exactly the old IMU (+ baro) handle(s)
    new_links = _imu_handles(upd)
    assert set(new_links) == {(a, i), (b, i)} or set(new_links) == {(a, i), (i, b)}
    per_link = 1 if baro is None else 2
    assert all(len(h) == per_link for h in new_links.values()) and len(upd.factors) == 2 * per_link
    assert not set(h for h, _ in upd.factors) & {h for hs in links.values() for h in hs}  # fresh handles
    # the new factors really are a -> i -> b (key order of CombinedImuFactor: X_i, V_i, X_j, ...)
    imu = [f for _, f in upd.factors if isinstance(f, gtsam.CombinedImuFactor)]
    assert sorted((gtsam.Symbol(f.keys()[0]).index(), gtsam.Symbol(f.keys()[2]).index()) for f in imu) \
        == sorted([(a, i), (i, b)])
    assert tl.chain.index(i) == tl.chain.index(a) + 1 and tl.times == sorted(tl.times)
    assert upd.new_states == [i] and upd.timestamps[X(i)] == pytest.approx(0.3)
    # the split link a -> i integrates exactly 0.1 s
    ti = {gtsam.Symbol(f.keys()[0]).index(): f for f in imu}
    assert ti[a].preintegratedMeasurements().deltaTij() == pytest.approx(0.1, abs=1e-12)
    assert ti[i].preintegratedMeasurements().deltaTij() == pytest.approx(0.1, abs=1e-12)
    # splitting again inside the new interval removes the a -> i link only
    links2 = _imu_handles(upd)
    j, upd2 = tl.state_at(0.25, _fixed_estimate())
    assert sorted(upd2.removed) == sorted(links2[(a, i)])


def test_ghost_adds_one_link_and_removes_nothing():
    tl, _, _ = _started(split=False)
    times_before, chain_before = list(tl.times), list(tl.chain)
    i, upd = tl.state_at(0.3, _fixed_estimate())
    assert upd.removed == []
    assert len(upd.factors) == 1
    f = upd.factors[0][1]
    assert isinstance(f, gtsam.CombinedImuFactor)
    assert gtsam.Symbol(f.keys()[0]).index() == 1 and gtsam.Symbol(f.keys()[2]).index() == i
    assert f.preintegratedMeasurements().deltaTij() == pytest.approx(0.1, abs=1e-12)
    assert tl.times == times_before and tl.chain == chain_before
    assert tl.ghosts == {i: 0.3}
    # a second measurement at (almost) the same time attaches to the ghost
    g, u2 = tl.state_at(0.3 + 1e-3, _fixed_estimate())
    assert g == i and u2.empty()


def test_attach_tolerance():
    tl, _, _ = _started()
    n = len(tl.state_time)
    tol = tl.cfg.attach_tolerance
    for dt in (0.0, 0.5 * tol, -0.9 * tol):
        i, upd = tl.state_at(0.4 + dt, _fixed_estimate())
        assert i == 2 and upd.empty()
    assert len(tl.state_time) == n
    i, upd = tl.state_at(0.4 + 1.5 * tol, _fixed_estimate())
    assert i not in (2, 3) and not upd.empty() and len(tl.state_time) == n + 1


def test_rejections_and_waiting():
    tl, _, _ = _started(horizon=1.0)
    est = _fixed_estimate()
    assert tl.rejected_old == 0
    i, upd = tl.state_at(0.5, est)  # newest state at 2.0, horizon 1 s
    assert i is None and upd.empty() and tl.rejected_old == 1
    i, _ = tl.state_at(-0.3, est)   # before the first state
    assert i is None and tl.rejected_old == 2
    i, upd = tl.state_at(2.5, est)  # after the buffered IMU: wait, not a rejection
    assert i is None and upd.empty() and tl.rejected_old == 2
    i, upd = tl.state_at(1.3, est)  # inside the horizon
    assert i is not None and tl.rejected_old == 2


def test_state_after_the_newest_is_appended():
    tl = _timeline(imu_until=2.1)
    tl.start(0.0, _prior())
    tl.advance(_fixed_estimate())
    last = tl.chain[-1]
    i, upd = tl.state_at(2.05, _fixed_estimate())
    assert tl.chain[-1] == i and upd.removed == []
    assert set(_imu_handles(upd)) == {(last, i)}


# -- preintegration ------------------------------------------------------------------------

@pytest.mark.parametrize("ta,tb", [(0.0, 1.0), (0.2, 0.4), (0.0012, 0.7773), (0.3337, 0.3391),
                                   (0.5, 0.5021), (0.1, 2.0)])
def test_preintegration_covers_exactly_the_interval_with_zero_order_hold(ta, tb):
    tl = StateTimeline(TimelineConfig(), F.ImuModelConfig())
    t = np.arange(0.0, 2.0 + 1e-9, IMU_DT)
    ax = 0.5 * np.sin(7.0 * t) + 0.1 * np.arange(t.size) % 3  # sample-varying level acceleration
    accel = np.column_stack([ax, np.zeros_like(t), np.full_like(t, G)])
    tl.add_imu(t, np.zeros((t.size, 3)), accel)
    pim = tl.preintegrate(ta, tb, gtsam.imuBias.ConstantBias())
    assert pim.deltaTij() == pytest.approx(tb - ta, abs=1e-12)
    # zero-order hold: delta v = sum over samples of a_k * |[t_k, t_k+1) & [ta, tb)|
    lo = np.maximum(t, ta)
    hi = np.minimum(np.r_[t[1:], np.inf], tb)
    w = np.clip(hi - lo, 0.0, None)
    np.testing.assert_allclose(pim.deltaVij()[0], np.sum(w * ax), atol=1e-9)
    np.testing.assert_allclose(pim.deltaVij()[2], G * (tb - ta), atol=1e-9)


def test_preintegration_outside_the_buffer_is_an_error():
    tl = _timeline(imu_until=1.0)
    with pytest.raises(ValueError, match="does not cover"):
        tl.preintegrate(0.5, 1.2, gtsam.imuBias.ConstantBias())
    tl2 = StateTimeline(TimelineConfig(), F.ImuModelConfig())
    with pytest.raises(ValueError):
        tl2.preintegrate(0.0, 0.1, gtsam.imuBias.ConstantBias())


# -- GraphUpdate ---------------------------------------------------------------------------

def test_merge_cancels_pending_factors():
    f = BARO_BIAS.between_factor(0, 1, 0.2)
    u1 = GraphUpdate(factors=[(0, f), (1, f)], timestamps={X(0): 0.0}, new_states=[0])
    u1.removed = [7]
    u2 = GraphUpdate(factors=[(2, f)], removed=[1, 9], timestamps={X(1): 0.2}, new_states=[1])
    u1.merge(u2)
    assert [h for h, _ in u1.factors] == [0, 2]
    assert sorted(u1.removed) == [7, 9]  # 1 was never sent, so it is not removed from the backend
    assert u1.new_states == [0, 1] and set(u1.timestamps) == {X(0), X(1)}
    assert GraphUpdate().empty() and not u1.empty()


# -- with a real backend -------------------------------------------------------------------

def test_split_updates_are_accepted_by_isam2():
    tl = _timeline(imu_until=1.0)
    be = IncrementalBackend(SmootherConfig())
    be.update(tl.start(0.0, _prior()))
    be.update(tl.advance(be.estimate))
    i, upd = tl.state_at(0.5, be.estimate)
    be.update(upd)
    assert be.rebuilds == 0
    g, vals = be.factors_and_values()
    # one IMU factor per chain interval: the split one is gone
    imu = [g.at(k) for k in range(g.size()) if isinstance(g.at(k), gtsam.CombinedImuFactor)]
    assert len(imu) == len(tl.chain) - 1
    for k in range(len(tl.chain) - 1):
        np.testing.assert_allclose(be.estimate(tl.chain[k]).nav.pose().translation(), 0.0, atol=1e-6)
    np.testing.assert_allclose(be.estimate(i).nav.velocity(), 0.0, atol=1e-6)


def test_predict_at_integrates_from_the_preceding_state():
    """Constant velocity 3 m/s east, stationary-level IMU: p(t) = 3 t from any state before t."""
    tl, _, _ = _started()
    est = _fixed_estimate(v=(3.0, 0.0, 0.0))  # every state at the origin with 3 m/s east
    nav = tl.predict_at(0.35, est)  # preceding state is the keyframe at 0.2 s
    np.testing.assert_allclose(nav.pose().translation(), [3.0 * 0.15, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(nav.velocity(), [3.0, 0.0, 0.0], atol=1e-9)
    assert tl.predict_at(0.4, est).pose().translation() == pytest.approx([0.0, 0.0, 0.0])  # on a state
    assert tl.predict_at(-0.1, est) is None
    assert tl.predict_at(tl.imu_end + 1.0, est) is None
