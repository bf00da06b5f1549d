"""SatLoc-Fusion baseline KF (vgnav.satloc.kf) against independent truth.

Truths used: a textbook 2-D Kalman filter written out here, closed-form
weighted averages and variance sums of the documented model, and simulated
constant-velocity flights (NEES, replay vs on-time delivery).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from vgnav.satloc.kf import (
    AbsoluteInput,
    DelayHandling,
    FusionMode,
    Layer,
    SatlocKf,
    SatlocKfConfig,
    VelocityInput,
    absolute_noise,
    fuse_velocities,
    run_satloc_kf,
    velocity_from_displacement,
)

I2 = np.eye(2)


def _random_spd(rng: np.random.Generator, scale: float) -> np.ndarray:
    a = rng.normal(size=(2, 2))
    return scale**2 * (a @ a.T + 0.3 * I2)


def _textbook_update(x, P, z, R):
    S = P + R
    K = P @ np.linalg.inv(S)
    return x + K @ (z - x), (I2 - K) @ P


# ---------------------------------------------------------------- textbook equivalence


def test_fixes_only_equals_textbook_random_walk_kf():
    rng = np.random.default_rng(11)
    q = 0.3
    cfg = SatlocKfConfig(q_pos=q, initial_velocity_sigma=0.0, max_coast=math.inf, gate_probability=None)
    x = np.array([100.0, -50.0])
    P = np.diag([25.0, 9.0])
    kf = SatlocKf(cfg, 0.0, x, P)
    t_prev = 0.0
    for k, t in enumerate(np.cumsum(rng.uniform(0.2, 1.5, size=25))):
        z = rng.normal([100.0, -50.0], 6.0)
        if k % 3 == 0:
            R = _random_spd(rng, 3.0)
            fix = AbsoluteInput(t=t, arrival=t, p_en=z, cov=R, confidence=0.7)
        else:
            c = rng.uniform(0.05, 1.0)
            R = cfg.abs_sigma**2 / c * I2
            fix = AbsoluteInput(t=t, arrival=t, p_en=z, confidence=c)
        P = P + q * (t - t_prev) * I2  # textbook predict: F = I, Q = q dt I
        x, P = _textbook_update(x, P, z, R)
        t_prev = t
        assert kf.add_absolute(fix)
        np.testing.assert_allclose(kf.state(), x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(kf.cov(), P, rtol=1e-9, atol=1e-12)
    kf.advance(t_prev + 2.0)
    np.testing.assert_allclose(kf.cov(), P + q * 2.0 * I2, rtol=1e-12)
    assert kf.stats.fixes_accepted == 25


def test_single_source_velocity_is_textbook_control_input():
    """One VO source: x_k = x_{k-1} + v dt, Q = (sigma^2/c dt^2 + q dt) I, then the fix update."""
    rng = np.random.default_rng(5)
    q, sv = 0.02, 0.4
    cfg = SatlocKfConfig(q_pos=q, vo_sigma_v=sv, gate_probability=None, max_coast=math.inf)
    x, P = np.zeros(2), 4.0 * I2
    kf = SatlocKf(cfg, 0.0, x, P)
    dt = 0.1
    for k in range(1, 60):
        t = k * dt
        v = rng.normal([6.0, 2.0], 1.0)
        c = rng.uniform(0.3, 1.0)
        kf.add_velocity(VelocityInput(t=t, v_en=v, confidence=c, source=Layer.VO))
        x = x + v * dt
        P = P + (sv**2 / c * dt**2 + q * dt) * I2
        if k % 7 == 0:
            z = rng.normal(x, 3.0)
            cz = rng.uniform(0.2, 1.0)
            x, P = _textbook_update(x, P, z, cfg.abs_sigma**2 / cz * I2)
            kf.add_absolute(AbsoluteInput(t=t, arrival=t, p_en=z, confidence=cz))
        np.testing.assert_allclose(kf.state(), x, atol=1e-9)
        np.testing.assert_allclose(kf.cov(), P, rtol=1e-9)


# ---------------------------------------------------------------- weighting


def test_two_sources_weighted_by_confidence_closed_form():
    s_vo, s_fl, q = 0.5, 0.8, 0.01
    cfg = SatlocKfConfig(vo_sigma_v=s_vo, flow_sigma_v=s_fl, q_pos=q)
    c_vo, c_fl = 0.9, 0.3
    vo = VelocityInput(t=0.2, v_en=[10.0, 0.0], confidence=c_vo, source=Layer.VO)
    fl = VelocityInput(t=0.2, v_en=[0.0, 10.0], confidence=c_fl, source=Layer.FLOW)
    kf = SatlocKf(cfg, 0.0, [1.0, 2.0], I2)
    kf.add_velocity(vo)
    kf.add_velocity(fl)
    kf.advance(0.2)
    v_exp = np.array([10.0 * c_vo, 10.0 * c_fl]) / (c_vo + c_fl)  # (7.5, 2.5)
    np.testing.assert_allclose(kf.velocity(), v_exp)
    np.testing.assert_allclose(kf.state(), [1.0, 2.0] + 0.2 * v_exp)
    assert kf.velocity()[0] > 2.9 * kf.velocity()[1]  # the low-confidence flow pulls less
    var = (c_vo**2 * s_vo**2 / c_vo + c_fl**2 * s_fl**2 / c_fl) / (c_vo + c_fl) ** 2
    np.testing.assert_allclose(kf.cov(), I2 * (1.0 + var * 0.04 + q * 0.2))
    v_f, var_f = fuse_velocities([vo, fl], cfg)
    assert var_f == pytest.approx(var)

    static = SatlocKfConfig(vo_sigma_v=s_vo, flow_sigma_v=s_fl, q_pos=q, fusion=FusionMode.STATIC)
    v_s, var_s = fuse_velocities([vo, fl], static)
    np.testing.assert_allclose(v_s, [5.0, 5.0])
    assert var_s == pytest.approx((s_vo**2 + s_fl**2) / 4.0)


def test_source_below_threshold_is_ignored():
    cfg = SatlocKfConfig(flow_min_confidence=0.4)
    kf = SatlocKf(cfg, 0.0, [0.0, 0.0], I2)
    kf.add_velocity(VelocityInput(t=0.1, v_en=[3.0, 0.0], confidence=0.5, source=Layer.VO))
    kf.add_velocity(VelocityInput(t=0.1, v_en=[-50.0, 9.0], confidence=0.4, source=Layer.FLOW))  # not above
    kf.add_velocity(VelocityInput(t=0.2, v_en=[3.0, 0.0], confidence=0.5, source=Layer.VO))
    np.testing.assert_allclose(kf.state(), [0.6, 0.0])
    assert kf.stats.velocity_inputs_below_threshold == 1
    assert kf.stats.velocity_steps == 1  # the step at 0.2 is still pending


def test_confidence_to_R():
    cfg = SatlocKfConfig(abs_sigma=4.0)
    fix = AbsoluteInput(t=0.0, arrival=0.0, p_en=[0, 0], confidence=0.25)
    np.testing.assert_allclose(absolute_noise(fix, cfg), 64.0 * I2)
    given = AbsoluteInput(t=0.0, arrival=0.0, p_en=[0, 0], cov=[[9.0, 1.0], [1.0, 4.0]], confidence=0.25)
    np.testing.assert_allclose(absolute_noise(given, cfg), [[9.0, 1.0], [1.0, 4.0]])
    static = SatlocKfConfig(abs_sigma=4.0, fusion=FusionMode.STATIC)
    np.testing.assert_allclose(absolute_noise(given, static), 16.0 * I2)


# ---------------------------------------------------------------- coasting and intervals


def test_coasting_on_last_velocity_and_growth_after_max_coast():
    q, psd, mc = 0.04, 0.7, 1.5
    cfg = SatlocKfConfig(q_pos=q, coast_accel_psd=psd, max_coast=mc)
    kf = SatlocKf(cfg, 0.0, [0.0, 0.0], I2)
    for k in range(1, 21):
        kf.add_velocity(VelocityInput(t=0.1 * k, v_en=[4.0, -1.0], confidence=0.8, source=Layer.FLOW))
    kf.advance(2.0)
    p2, P2 = kf.state(), kf.cov()
    var_v = cfg.flow_sigma_v**2 / 0.8
    kf.advance(3.0)  # 1 s of coasting < max_coast: velocity error only
    np.testing.assert_allclose(kf.state(), p2 + [4.0, -1.0])
    np.testing.assert_allclose(kf.cov(), P2 + (var_v * 1.0 + q * 1.0) * I2)
    kf.advance(6.0)  # 4 s: the velocity becomes a random walk after 1.5 s
    np.testing.assert_allclose(kf.state(), p2 + 4.0 * np.array([4.0, -1.0]))
    np.testing.assert_allclose(kf.cov(), P2 + (var_v * 16.0 + q * 4.0 + psd * (4.0 - mc) ** 3 / 3.0) * I2)
    x6, P6 = kf.state(), kf.cov()

    # a fix while coasting re-anchors the position; the velocity keeps the variance it has
    # accumulated (var_v + psd * s with s = 2.5 s past max_coast) and its random walk goes on
    coasting = SatlocKf(cfg, 0.0, [0.0, 0.0], I2)
    for k in range(1, 21):
        coasting.add_velocity(VelocityInput(t=0.1 * k, v_en=[4.0, -1.0], confidence=0.8, source=Layer.FLOW))
    z = x6 + [3.0, -2.0]
    coasting.add_absolute(AbsoluteInput(t=6.0, arrival=6.0, p_en=z, confidence=1.0))
    x_u, P_u = _textbook_update(x6, P6, z, cfg.abs_sigma**2 * I2)
    np.testing.assert_allclose(coasting.state(), x_u)
    coasting.advance(7.0)
    np.testing.assert_allclose(coasting.state(), x_u + [4.0, -1.0])
    s6 = 6.0 - 2.0 - mc
    np.testing.assert_allclose(coasting.cov(), P_u + ((var_v + psd * s6) * 1.0 + psd / 3.0 + q) * I2)

    # coasting through unusable steps is the same as receiving nothing
    kf2 = SatlocKf(cfg, 0.0, [0.0, 0.0], I2)
    for k in range(1, 61):
        c = 0.8 if k <= 20 else 0.05
        kf2.add_velocity(VelocityInput(t=0.1 * k, v_en=[4.0, -1.0] if k <= 20 else [40.0, 40.0], confidence=c,
                                       source=Layer.FLOW))
    kf2.advance(6.0)
    np.testing.assert_allclose(kf2.state(), kf.state(), atol=1e-12)
    np.testing.assert_allclose(kf2.cov(), kf.cov(), rtol=1e-12)
    assert kf2.stats.velocity_steps_unusable == 39  # step 60 still pending


def test_velocity_applies_only_over_its_interval():
    q = 0.0
    cfg = SatlocKfConfig(q_pos=q, initial_velocity_sigma=2.0, max_coast=math.inf, max_velocity_interval=0.5)
    kf = SatlocKf(cfg, 0.0, [0.0, 0.0], I2)
    kf.add_velocity(velocity_from_displacement(0.9, 1.0, [1.0, 0.5], 1.0))  # 0.1 s interval after a 0.9 s gap
    kf.advance(1.0)
    np.testing.assert_allclose(kf.state(), [1.0, 0.5])
    var_vo = cfg.vo_sigma_v**2
    np.testing.assert_allclose(kf.cov(), I2 * (1.0 + 4.0 * 0.9**2 + var_vo * 0.1**2))
    kf = SatlocKf(cfg, 0.0, [0.0, 0.0], I2)
    kf.add_velocity(VelocityInput(t=1.0, v_en=[10.0, 5.0], confidence=1.0, source=Layer.VO))  # no dt: <= 0.5 s
    kf.advance(1.0)
    np.testing.assert_allclose(kf.state(), [5.0, 2.5])
    np.testing.assert_allclose(kf.cov(), I2 * (1.0 + 4.0 * 0.5**2 + var_vo * 0.5**2))


# ---------------------------------------------------------------- gating


def test_outlier_fix_is_gated_out():
    cfg = SatlocKfConfig(gate_probability=0.999)
    assert cfg.gate_threshold == pytest.approx(stats.chi2.ppf(0.999, 2))
    kf = SatlocKf(cfg, 0.0, [0.0, 0.0], 4.0 * I2)
    assert kf.add_absolute(AbsoluteInput(t=0.5, arrival=0.5, p_en=[2.0, -1.0], confidence=1.0))
    p, P = kf.state(), kf.cov()
    assert not kf.add_absolute(AbsoluteInput(t=1.0, arrival=1.0, p_en=[300.0, 0.0], confidence=1.0))
    kf.advance(1.0)
    x_pred, P_pred = kf.state(), kf.cov()
    np.testing.assert_allclose(x_pred, p)  # not moved by the outlier
    assert np.all(np.diag(P_pred) > np.diag(P))
    assert kf.stats.fixes_rejected_gate == 1 and kf.stats.fixes_accepted == 1

    ungated = SatlocKfConfig(gate_probability=None)
    kf = SatlocKf(ungated, 0.0, [0.0, 0.0], 4.0 * I2)
    kf.add_absolute(AbsoluteInput(t=0.5, arrival=0.5, p_en=[2.0, -1.0], confidence=1.0))
    assert kf.add_absolute(AbsoluteInput(t=1.0, arrival=1.0, p_en=[300.0, 0.0], confidence=1.0))
    assert kf.state()[0] > 50.0

    kf = SatlocKf(SatlocKfConfig(abs_min_confidence=0.3), 0.0, [0.0, 0.0], I2)
    assert not kf.add_absolute(AbsoluteInput(t=0.0, arrival=0.1, p_en=[1.0, 1.0], confidence=0.3))
    assert kf.stats.fixes_rejected_confidence == 1


# ---------------------------------------------------------------- simulated flights


def _flight(rng: np.random.Generator, duration: float, latency, p0=(0.0, 0.0), accel=(0.0, 0.0),
            v0=(8.0, -3.0), fix_every: int = 10):
    """Truth p(t) = p0 + v0 t + a t^2 / 2; VO + flow at 10 Hz; fixes every ``fix_every`` frames."""
    cfg = SatlocKfConfig(q_pos=0.0, gate_probability=None)
    p0, a, v0 = np.asarray(p0), np.asarray(accel), np.asarray(v0)

    def truth(t):
        return p0 + v0 * t + 0.5 * a * t**2

    vels, fixes = [], []
    n = int(round(duration * 10))
    for k in range(1, n + 1):
        t, tp = k / 10.0, (k - 1) / 10.0
        v_avg = (truth(t) - truth(tp)) / 0.1
        for src, sig in ((Layer.VO, cfg.vo_sigma_v), (Layer.FLOW, cfg.flow_sigma_v)):
            c = rng.uniform(0.3, 1.0)
            vels.append(VelocityInput(t=t, v_en=v_avg + rng.normal(0, sig / math.sqrt(c), 2), confidence=c,
                                      source=src))
        if k % fix_every == 0:
            c = rng.uniform(0.3, 1.0)
            lat = latency(rng) if callable(latency) else latency
            z = truth(t) + rng.normal(0, cfg.abs_sigma / math.sqrt(c), 2)
            fixes.append(AbsoluteInput(t=t, arrival=t + lat, p_en=z, confidence=c))
    return cfg, truth, vels, fixes


@pytest.mark.parametrize("delay,latency,fix_every", [
    (DelayHandling.AT_ARRIVAL, 0.0, 10),  # fixes at 1 Hz, on time
    (DelayHandling.REPLAY, 0.485, 10),  # the paper's latency, replayed
    (DelayHandling.AT_ARRIVAL, 0.0, 10**6),  # no fixes: dead reckoning on the fused velocity
])
def test_nees_consistent_on_constant_velocity_flight(delay, latency, fix_every):
    rng = np.random.default_rng(2024)
    runs, duration = 40, 20.0
    P0 = np.diag([16.0, 9.0])
    nees_end, nees_all = [], []
    for _ in range(runs):
        cfg, truth, vels, fixes = _flight(rng, duration, latency, fix_every=fix_every)
        cfg = SatlocKfConfig(q_pos=0.0, gate_probability=None, delay=delay)
        p0 = truth(0.0) + np.linalg.cholesky(P0) @ rng.normal(size=2)
        t, p, c = run_satloc_kf(vels, fixes, cfg, 0.0, p0, P0, out_rate_hz=10.0, t_end=duration)
        e = p - np.array([truth(tk) for tk in t])
        nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(c), e)
        nees_end.append(nees[-1])
        nees_all.append(nees.mean())
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 2 * runs) / runs  # end times are independent across runs
    assert lo < np.mean(nees_end) < hi
    assert 1.5 < np.mean(nees_all) < 2.5  # time samples are correlated: a looser band


def test_at_arrival_with_latency_is_biased_replay_is_not():
    """The paper's own caveat: a 485 ms old fix applied at arrival drags the estimate back."""
    rng = np.random.default_rng(3)
    duration, runs = 20.0, 8
    bias = {mode: [] for mode in DelayHandling}
    for _ in range(runs):
        _, truth, vels, fixes = _flight(rng, duration, 0.485, v0=(15.0, 0.0), fix_every=5)
        for mode in DelayHandling:
            c = SatlocKfConfig(q_pos=0.0, gate_probability=None, delay=mode)
            t, p, cov = run_satloc_kf(vels, fixes, c, 0.0, truth(0.0), I2, t_end=duration)
            bias[mode].append((p - np.array([truth(tk) for tk in t]))[t > 5.0, 0].mean())  # along-track
    sigma = math.sqrt(cov[-1, 0, 0])  # ~0.9 m: the filter's own 1-sigma
    assert np.mean(bias[DelayHandling.AT_ARRIVAL]) < -3.0 * sigma  # ~ -4 m: lags the truth
    assert abs(np.mean(bias[DelayHandling.REPLAY])) < 0.7 * sigma  # mean of 8 correlated-run averages


# ---------------------------------------------------------------- delayed fixes


def _on_time(fixes):
    return [AbsoluteInput(t=f.t, arrival=f.t, p_en=f.p_en, cov=f.cov, confidence=f.confidence) for f in fixes]


@pytest.mark.parametrize("latency,fix_every", [(0.485, 10), (lambda r: r.uniform(0.05, 0.9), 4)])
def test_replay_equals_on_time_delivery_and_at_arrival_does_not(latency, fix_every):
    rng = np.random.default_rng(17)
    duration = 12.0
    _, truth, vels, fixes = _flight(rng, duration, latency, accel=(0.8, -1.2), fix_every=fix_every)
    arrivals = [f.arrival for f in fixes]
    if callable(latency):
        assert arrivals != sorted(arrivals)  # some fixes overtake earlier ones
    P0 = 9.0 * I2
    base = dict(q_pos=0.05, gate_probability=0.999, replay_window=2.0)
    duration = max(arrivals) + 0.3
    t, p_rep, c_rep = run_satloc_kf(vels, fixes, SatlocKfConfig(delay=DelayHandling.REPLAY, **base), 0.0,
                                    truth(0.0), P0, t_end=duration)
    _, p_now, c_now = run_satloc_kf(vels, _on_time(fixes), SatlocKfConfig(delay=DelayHandling.AT_ARRIVAL, **base),
                                    0.0, truth(0.0), P0, t_end=duration)
    _, p_arr, _ = run_satloc_kf(vels, fixes, SatlocKfConfig(delay=DelayHandling.AT_ARRIVAL, **base), 0.0,
                                truth(0.0), P0, t_end=duration)
    in_flight = np.zeros(len(t), bool)
    for f in fixes:
        in_flight |= (t >= f.t - 1e-9) & (t < f.arrival)
    assert not in_flight[-1] and (~in_flight).sum() >= 10
    np.testing.assert_allclose(p_rep[~in_flight], p_now[~in_flight], atol=1e-9)
    np.testing.assert_allclose(c_rep[~in_flight], c_now[~in_flight], rtol=1e-9)
    assert np.abs(p_arr[~in_flight] - p_now[~in_flight]).max() > 0.5


def test_replay_counts_and_too_old_fallback():
    rng = np.random.default_rng(8)
    _, truth, vels, fixes = _flight(rng, 6.0, 0.485, fix_every=5)
    kf = SatlocKf(SatlocKfConfig(delay=DelayHandling.REPLAY), 0.0, truth(0.0), I2)
    events = sorted([(m.t, 0, i) for i, m in enumerate(vels)] + [(m.arrival, 1, i) for i, m in enumerate(fixes)])
    for _, kind, i in events:
        kf.add_velocity(vels[i]) if kind == 0 else kf.add_absolute(fixes[i])
    # every fix but the last (nothing was processed after its capture) was inserted into the past
    assert kf.stats.fixes_replayed == len(fixes) - 1 and kf.stats.fixes_too_old == 0
    assert kf.stats.fixes_accepted + kf.stats.fixes_rejected_gate == len(fixes)

    # a history shorter than the latency: every fix falls back to the paper's at-arrival rule
    short = SatlocKfConfig(delay=DelayHandling.REPLAY, replay_window=0.3)
    arrival = SatlocKfConfig(delay=DelayHandling.AT_ARRIVAL)
    kf_s, kf_a = SatlocKf(short, 0.0, truth(0.0), I2), SatlocKf(arrival, 0.0, truth(0.0), I2)
    for _, kind, i in events:
        for f in (kf_s, kf_a):
            f.add_velocity(vels[i]) if kind == 0 else f.add_absolute(fixes[i])
    assert kf_s.stats.fixes_too_old == len(fixes)
    np.testing.assert_allclose(kf_s.state(), kf_a.state(), atol=1e-12)


def test_replay_revisits_later_gate_decisions():
    """B alone is gated out; A, captured earlier but arriving later, pulls the prior close enough."""
    cfg = SatlocKfConfig(delay=DelayHandling.REPLAY, gate_probability=0.9999, q_pos=0.0, initial_velocity_sigma=0.0)
    fix_b = AbsoluteInput(t=1.2, arrival=1.3, p_en=[44.0, 0.0], cov=I2)
    fix_a = AbsoluteInput(t=1.0, arrival=1.5, p_en=[40.0, 0.0], cov=100.0 * I2)
    kf = SatlocKf(cfg, 0.0, [0.0, 0.0], 100.0 * I2)
    assert not kf.add_absolute(fix_b)  # d2 = 44^2 / 101 = 19.2 > 18.4
    assert kf.add_absolute(fix_a)
    assert (kf.stats.fixes_accepted, kf.stats.fixes_rejected_gate, kf.stats.fixes_replayed) == (2, 0, 1)
    x, P = _textbook_update(np.zeros(2), 100.0 * I2, fix_a.p_en, fix_a.cov)
    x, P = _textbook_update(x, P, fix_b.p_en, fix_b.cov)
    np.testing.assert_allclose(kf.state(), x)
    np.testing.assert_allclose(kf.cov(), P)


# ---------------------------------------------------------------- static fusion


def test_static_fusion_ignores_confidences():
    rng = np.random.default_rng(4)
    _, truth, vels, fixes = _flight(rng, 8.0, 0.0, fix_every=4)
    rng2 = np.random.default_rng(99)
    vels2 = [VelocityInput(t=m.t, v_en=m.v_en, confidence=rng2.uniform(0.25, 1.0), source=m.source) for m in vels]
    fixes2 = [AbsoluteInput(t=f.t, arrival=f.arrival, p_en=f.p_en, confidence=rng2.uniform(0.05, 1.0),
                            cov=None if k % 2 else _random_spd(rng2, 2.0)) for k, f in enumerate(fixes)]
    out = {}
    for mode in FusionMode:
        cfg = SatlocKfConfig(fusion=mode, gate_probability=None)
        out[mode] = [run_satloc_kf(v, f, cfg, 0.0, truth(0.0), I2)[1:] for v, f in ((vels, fixes), (vels2, fixes2))]
    (p1, c1), (p2, c2) = out[FusionMode.STATIC]
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(c1, c2)
    (a1, _), (a2, _) = out[FusionMode.ADAPTIVE]
    assert np.abs(a1 - a2).max() > 0.1


# ---------------------------------------------------------------- driver and errors


def test_run_matches_manual_loop_and_output_grid():
    rng = np.random.default_rng(1)
    _, truth, vels, fixes = _flight(rng, 3.0, 0.485, fix_every=5)
    cfg = SatlocKfConfig(delay=DelayHandling.REPLAY)
    t, p, c = run_satloc_kf(vels[::-1], fixes[::-1], cfg, 0.0, truth(0.0), I2, out_rate_hz=4.0)
    assert t.shape == (14,) and p.shape == (14, 2) and c.shape == (14, 2, 2)  # 0 .. 3.25 s (last arrival 3.485)
    np.testing.assert_allclose(np.diff(t), 0.25)
    kf = SatlocKf(cfg, 0.0, truth(0.0), I2)
    vi = fi = 0
    for k, tk in enumerate(t):
        while True:
            nv = vels[vi].t if vi < len(vels) else math.inf
            nf = fixes[fi].arrival if fi < len(fixes) else math.inf
            if min(nv, nf) > tk:
                break
            if nv <= nf:
                kf.add_velocity(vels[vi])
                vi += 1
            else:
                kf.add_absolute(fixes[fi])
                fi += 1
        kf.advance(tk)
        # reversed input lists change only the summation order of same-time inputs
        np.testing.assert_allclose(kf.state(), p[k], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(kf.cov(), c[k], rtol=1e-13)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="confidence"):
        VelocityInput(t=0.0, v_en=[1.0, 2.0], confidence=1.5, source=Layer.VO)
    with pytest.raises(ValueError, match="v_en"):
        VelocityInput(t=0.0, v_en=[1.0, 2.0, 3.0], confidence=0.5, source=Layer.VO)
    with pytest.raises(ValueError, match="source"):
        VelocityInput(t=0.0, v_en=[1.0, 2.0], confidence=0.5, source="vo")
    with pytest.raises(ValueError, match="precedes its capture"):
        AbsoluteInput(t=1.0, arrival=0.5, p_en=[0, 0])
    with pytest.raises(ValueError, match="positive definite"):
        AbsoluteInput(t=1.0, arrival=1.0, p_en=[0, 0], cov=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ValueError, match="vo_min_confidence"):
        SatlocKfConfig(vo_min_confidence=1.0)
    with pytest.raises(ValueError, match="gate_probability"):
        SatlocKfConfig(gate_probability=1.0)
    kf = SatlocKf(SatlocKfConfig(), 0.0, [0.0, 0.0], I2)
    kf.advance(2.0)
    with pytest.raises(ValueError, match="nondecreasing time order"):
        kf.add_velocity(VelocityInput(t=1.0, v_en=[1.0, 2.0], confidence=0.5, source=Layer.VO))
    with pytest.raises(ValueError, match="nondecreasing time order"):
        kf.add_absolute(AbsoluteInput(t=0.5, arrival=1.5, p_en=[0, 0]))
    with pytest.raises(ValueError, match="before t0"):
        run_satloc_kf([VelocityInput(t=-1.0, v_en=[0, 0], confidence=1.0, source=Layer.VO)], [],
                      SatlocKfConfig(), 0.0, [0, 0], I2)
