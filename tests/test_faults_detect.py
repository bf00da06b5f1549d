"""Fault detectors (vgnav.estimation.faults) on synthetic data built with the fault inside.

Cases follow shared/repro/faults-2026-12-20.sh: B2 (a fix repeated 10 times), B9d (fixes
before the first IMU sample), B8 (fix stamps 2 s late), B7 (a barometer step), and the
gate / reset monitor. Every random draw is seeded; the false-alarm tests run over seeds
and allow at most one alarm in all (docs/faults.md gives the measured rates).
"""

from __future__ import annotations

import functools
import math
import sys

import numpy as np
import pytest
from scipy.stats import chi2

from vgnav.estimation.faults import (BaroStepConfig, BaroStepDetector, ResetMonitor, drop_duplicate_fixes,
                                     estimate_time_offset, find_baro_steps, find_frozen_fixes,
                                     scan_time_offset, split_fixes_outside, time_offset_event)
from vgnav.estimation.health import Innovation, health_track
from vgnav.estimation.measurements import PositionFix
from vgnav.sensors.baro import BaroParams, simulate_baro_noise


def test_module_is_pure():
    import subprocess
    code = "import sys, vgnav.estimation.faults; print('gtsam' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ============================================================ duplicates (B2)

def _fixes(n: int = 30, rate: float = 1.0, seed: int = 0) -> list[PositionFix]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        t = 1.0 + k / rate
        p = np.array([1200.0 + 10 * t, -300.0 + 2 * t, 80.0]) + rng.normal(0, 3, 3)
        out.append(PositionFix(t=t, p_world=p, cov=np.array([9.0, 9.0, 25.0]), arrival=t + 0.485))
    return out


def _has(fixes, f) -> bool:
    return any(x is f for x in fixes)


def test_b2_one_fix_repeated_ten_times_keeps_one():
    fixes = _fixes()
    b2 = fixes[:21] + [fixes[20]] * 9 + fixes[21:]         # the repro's edit: row 20 written 10 times
    kept, ev = drop_duplicate_fixes(b2)
    assert len(kept) == len(fixes)
    assert [f.t for f in kept] == [f.t for f in fixes]
    assert ev is not None and ev.kind == "duplicate_fix" and ev.flag == "fault_duplicate_fix"
    assert ev.count == 9 and ev.t_start == ev.t_end == fixes[20].t


def test_duplicate_tolerance_and_what_is_not_a_duplicate():
    f = _fixes(3)
    p = f[1].p_world
    near = PositionFix(t=f[1].t, p_world=p * (1 + 1e-12), cov=np.eye(3) * 4.0,        # a re-sent copy
                       arrival=f[1].arrival + 1.0)
    moved = PositionFix(t=f[1].t, p_world=p + np.array([1e-3, 0, 0]), cov=f[1].cov)   # 1 mm: a second source
    kept, ev = drop_duplicate_fixes([*f, near, moved])
    assert len(kept) == 4 and _has(kept, moved) and not _has(kept, near) and ev.count == 1
    later = PositionFix(t=f[1].t + 0.5, p_world=p, cov=f[1].cov)                      # same position, other time
    kept, ev = drop_duplicate_fixes([*f, later])
    assert len(kept) == 4 and ev is None
    assert drop_duplicate_fixes([]) == ([], None)


def test_duplicate_keeps_the_first_arrival_in_input_order():
    f = _fixes(4)
    late = PositionFix(t=f[2].t, p_world=f[2].p_world, cov=f[2].cov, arrival=f[2].arrival + 3.0)
    early = PositionFix(t=f[2].t, p_world=f[2].p_world, cov=f[2].cov, arrival=f[2].t)
    kept, ev = drop_duplicate_fixes([f[0], late, f[1], early, f[3]])
    assert [id(x) for x in kept] == [id(x) for x in (f[0], f[1], early, f[3])] and ev.count == 1


def test_frozen_receiver_is_reported_not_dropped():
    f = _fixes(10)
    frozen = f[:4] + [PositionFix(t=f[k].t, p_world=f[3].p_world, cov=f[3].cov) for k in range(4, 8)] + f[8:]
    kept, ev = drop_duplicate_fixes(frozen)
    assert ev is None and len(kept) == 10
    fz = find_frozen_fixes(kept)
    assert fz is not None and fz.kind == "fix_frozen" and fz.count == 5
    assert (fz.t_start, fz.t_end) == (f[3].t, f[7].t)
    assert find_frozen_fixes(f) is None
    two = f[:3] + [PositionFix(t=f[3].t, p_world=f[2].p_world, cov=f[2].cov)] + f[4:]
    assert find_frozen_fixes(two) is None                      # a pair is not a run (min_run = 3)


# ============================================================ fixes outside the IMU (B9d)

def test_b9d_fixes_before_the_first_imu_sample_are_skipped_and_counted():
    f = _fixes(6, seed=1)
    pre = [PositionFix(t=f[0].t - s - 1.0, p_world=f[0].p_world, cov=f[0].cov) for s in (2, 1)]  # -2, -1 s
    inside, ev = split_fixes_outside(pre + f, 0.0, 3.485)
    assert [x.t for x in inside] == [x.t for x in f if x.t <= 3.485]
    assert ev.kind == "fix_outside_imu" and ev.count == 2 + sum(x.t > 3.485 for x in f)
    assert ev.t_start == -2.0 and "2 before" in ev.detail
    inside, ev = split_fixes_outside(f, 0.0, 100.0)
    assert [id(x) for x in inside] == [id(x) for x in f] and ev is None
    with pytest.raises(ValueError):
        split_fixes_outside(f, 5.0, 1.0)


# ============================================================ fix clock offset (B8)

def _figure8(T: float, A: float = 150.0, period: float = 60.0, dt: float = 0.1):
    t = np.arange(0.0, T + 1e-9, dt)
    w = 2 * np.pi / period
    p = np.stack([A * np.sin(w * t), 0.5 * A * np.sin(2 * w * t), 50.0 + 0 * t], 1)
    v = np.stack([A * w * np.cos(w * t), A * w * np.cos(2 * w * t), 0 * t], 1)
    return t, p, v


def _straight(T: float, speed: float = 10.0, dt: float = 0.1):
    t = np.arange(0.0, T + 1e-9, dt)
    return t, np.stack([speed * t, 0 * t, 50 + 0 * t], 1), np.tile([speed, 0.0, 0.0], (t.size, 1))


def _offset_fixes(t, p, rate, delta, sigma, rng):
    """Stamps t_k whose fixes were captured at t_k + delta."""
    tk = np.arange(5.0, t[-1] - 5.0, 1.0 / rate)
    cap = tk + delta
    pk = np.stack([np.interp(cap, t, p[:, a]) for a in range(3)], 1) + rng.normal(0, sigma, (tk.size, 3))
    return tk, pk


def _trajectory_error(t, rng, amp=1.5, periods=(20.0, 45.0, 90.0)):
    """A smooth position error of an IMU-driven estimate and its (consistent) velocity error."""
    e, de = np.zeros((t.size, 3)), np.zeros((t.size, 3))
    for P in periods:
        w, ph = 2 * np.pi / P, rng.uniform(0, 2 * np.pi, 3)
        a = amp / math.sqrt(len(periods)) * rng.normal(size=3)
        e += a * np.sin(w * t[:, None] + ph)
        de += a * w * np.cos(w * t[:, None] + ph)
    return e, de


@pytest.mark.parametrize("rate", [1.0, 2.0])
@pytest.mark.parametrize("delta", [0.0, 0.3, -1.0, 2.0])
def test_time_offset_recovered_on_a_turning_path(rate, delta):
    t, p, v = _figure8(120.0)
    for seed in range(5):
        tk, pk = _offset_fixes(t, p, rate, delta, 3.0, np.random.default_rng(seed))
        est = scan_time_offset(tk, pk, 3.0, t, p, v)
        assert abs(est.offset_s - delta) <= 0.05, (seed, est)
        assert est.significant == (delta != 0.0)
        assert est.sigma_s < 0.03 and est.excitation_mps > 10.0
        if abs(delta) <= 1.0:                       # Gauss-Newton alone from 0 converges within 1 s
            gn = estimate_time_offset(tk, pk, 3.0, t, p, v)
            assert gn.converged and abs(gn.offset_s - est.offset_s) < 1e-3


def test_b8_stamps_two_seconds_late_give_minus_two_and_an_event():
    t, p, v = _figure8(60.0)
    rng = np.random.default_rng(8)
    cap = np.arange(3.0, 55.0, 1.0)
    pk = np.stack([np.interp(cap, t, p[:, a]) for a in range(3)], 1) + rng.normal(0, 3.0, (cap.size, 3))
    stamps = cap + 2.0                                        # written 2 s late
    est = scan_time_offset(stamps, pk, np.array([3.0, 3.0, 5.0])[None].repeat(cap.size, 0), t, p, v)
    assert est.significant and abs(est.offset_s + 2.0) < 0.1
    ev = time_offset_event(est, stamps)
    assert ev.kind == "time_offset" and ev.count == cap.size and (ev.t_start, ev.t_end) == (stamps[0], stamps[-1])
    assert time_offset_event(estimate_time_offset(cap, pk, 3.0, t, p, v), cap) is None


@functools.lru_cache(maxsize=None)
def _survey_truth(T):
    from vgnav.sim.scenarios import Scenario, build_truth
    t = np.arange(0.0, T, 0.02)
    s = build_truth(Scenario.SURVEY, T).sample(t)
    return t, s.p_W, s.v_W


def _survey_fixes(T, delta, seed):
    """The simulator's survey (12 m/s legs, 180 deg turns from 60 s) with 1 Hz fixes of sigma
    (3, 3, 5) m whose stamps are ``delta`` early: captured at stamp + delta."""
    t, p, v = _survey_truth(T)
    rng = np.random.default_rng(seed)
    cap = np.arange(1.0, T - 1.0, 1.0)
    pk = np.stack([np.interp(cap, t, p[:, a]) for a in range(3)], 1) + rng.normal(0, 1, (cap.size, 3)) * [3, 3, 5]
    return cap - delta, pk, np.tile([3.0, 3.0, 5.0], (cap.size, 1)), t, p, v


def test_b8_on_the_survey_with_a_turn_and_without():
    """120 s (one turn): -2 s recovered. 60 s, as in the repro: one straight leg, the offset is a
    24 m along-track shift that nothing distinguishes from a position error: not significant."""
    for seed in range(3):
        est = scan_time_offset(*_survey_fixes(120.0, -2.0, seed))
        assert est.significant and abs(est.offset_s + 2.0) <= 0.1
        short = scan_time_offset(*_survey_fixes(60.0, -2.0, seed))
        assert not short.significant and short.excitation_mps < 1.0 and math.isinf(short.sigma_s)


def test_time_offset_no_false_alarm_with_trajectory_error():
    """delta = 0, the trajectory off by a smooth 1.5 m error: measured 0 alarms in 40 seeds (1 and 2 Hz)."""
    t, p, v = _figure8(120.0)
    alarms = 0
    for seed in range(20):
        rng = np.random.default_rng(1000 + seed)
        tk, pk = _offset_fixes(t, p, 1.0 + seed % 2, 0.0, 3.0, rng)
        e, de = _trajectory_error(t, rng)
        alarms += scan_time_offset(tk, pk, 3.0, t, p + e, v + de).significant
    assert alarms <= 1


@pytest.mark.parametrize("delta", [0.0, 1.0, -2.0])
def test_straight_constant_velocity_path_is_never_confident(delta):
    t, p, v = _straight(120.0)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        tk, pk = _offset_fixes(t, p, 2.0, delta, 3.0, rng)
        e, de = _trajectory_error(t, rng)
        for traj in ((p, v), (p + e, v + de)):
            for est in (scan_time_offset(tk, pk, 3.0, t, *traj), estimate_time_offset(tk, pk, 3.0, t, *traj)):
                assert not est.significant
                assert est.sigma_s > 1.0                    # inf: excitation below 1 m/s
                assert est.excitation_mps < 1.0


def test_time_offset_robust_to_outlier_fixes_and_sigma_shapes():
    t, p, v = _figure8(120.0)
    rng = np.random.default_rng(5)
    tk, pk = _offset_fixes(t, p, 2.0, 0.3, 3.0, rng)
    out = rng.random(tk.size) < 0.05
    u = rng.normal(size=(tk.size, 3))
    pk[out] += 50.0 * u[out] / np.linalg.norm(u[out], axis=1)[:, None]
    est = scan_time_offset(tk, pk, 3.0, t, p, v)
    assert abs(est.offset_s - 0.3) < 0.05 and est.significant
    n = tk.size
    for s in (np.full(n, 3.0), np.full((n, 3), 3.0), np.tile(9.0 * np.eye(3), (n, 1, 1))):
        e2 = estimate_time_offset(tk, pk, s, t, p, v, offset0=0.25)
        assert e2.offset_s == pytest.approx(est.offset_s, abs=1e-3)
    with pytest.raises(ValueError):
        estimate_time_offset(tk, pk, np.ones((n, 2)), t, p, v)


def test_time_offset_too_few_fixes_is_not_significant():
    t, p, v = _figure8(20.0)
    est = scan_time_offset(np.array([10.0]), p[100:101], 3.0, t, p, v)
    assert not est.significant and math.isinf(est.sigma_s)


# ============================================================ barometer steps (B7)

def _baro_flight(T, rng, sig_ref, rate=20.0, steps=(), ref_corr_s=None):
    """Baro = altitude + Gauss-Markov drift (0.7 m, 300 s) + white 0.3 m (+ steps);
    reference = altitude + noise of sigma ``sig_ref`` (white, or Gauss-Markov with ``ref_corr_s``)."""
    t = np.arange(0.0, T, 1.0 / rate)
    alt = 50 + 20 * np.sin(2 * np.pi * t / 80) + 0.05 * t
    baro = alt + simulate_baro_noise(t.size, BaroParams(rate_hz=rate), rng)
    for ts, size in steps:
        baro = baro + size * (t >= ts)
    s = np.broadcast_to(np.asarray(sig_ref, float), t.shape).copy()
    if ref_corr_s is None:
        n = rng.standard_normal(t.size)
    else:
        phi = math.exp(-1.0 / rate / ref_corr_s)
        from scipy.signal import lfilter
        e = rng.standard_normal(t.size)
        n = lfilter([math.sqrt(1 - phi * phi)], [1.0, -phi], e[1:], zi=[phi * e[0]])[0]
        n = np.r_[e[0], n]
    return t, baro, alt + s * n, s


def _run(t, b, r, s, cfg=None):
    det = BaroStepDetector(cfg)
    for k in range(t.size):
        det.update(t[k], b[k], r[k], s[k])
    return det


@pytest.mark.parametrize("size", [50.0, 10.0, -8.0])
def test_baro_step_detected_sized_and_dated(size):
    for seed in range(5):
        t, b, r, s = _baro_flight(60.0, np.random.default_rng(seed), 1.0, steps=((30.0, size),))
        det = _run(t, b, r, s)
        assert len(det.steps) == 1, det.steps
        st = det.steps[0]
        assert abs(st.size_m - size) <= 1.0 and abs(st.t_step_estimate - 30.0) <= 0.2
        assert 0.0 < st.t_detected - 30.0 <= 2.0
        assert st.fault.kind == "baro" and (st.fault.t_start, st.fault.t_end) == (st.t_step_estimate, st.t_detected)
        assert det.correction_m == pytest.approx(st.size_m)
        (bs,) = find_baro_steps(t, b, r, s)
        assert abs(bs.t_step_estimate - 30.0) <= 0.2 and abs(bs.size_m - size) <= 1.0


def test_baro_b7_step_with_a_5m_reference():
    for seed in range(5):
        t, b, r, s = _baro_flight(60.0, np.random.default_rng(seed), 5.0, steps=((30.0, 50.0),))
        (st,) = _run(t, b, r, s).steps
        assert st.t_detected - 30.0 <= 2.0 and abs(st.t_step_estimate - 30.0) <= 0.2
        assert abs(st.size_m - 50.0) <= 3.0                 # sigma / sqrt(20 samples): ~1.1 m 1-sigma
        (bs,) = find_baro_steps(t, b, r, s)
        assert abs(bs.t_step_estimate - 30.0) <= 0.2 and abs(bs.size_m - 50.0) <= 2.0


def test_baro_second_step_found_after_rebaseline():
    t, b, r, s = _baro_flight(120.0, np.random.default_rng(3), 1.0, steps=((30.0, 10.0), (70.0, -8.0)))
    det = _run(t, b, r, s)
    assert [round(x.t_step_estimate, 2) for x in det.steps] == [30.0, 70.0]
    assert [x.size_m for x in det.steps] == pytest.approx([10.0, -8.0], abs=1.0)
    assert det.correction_m == pytest.approx(2.0, abs=1.5)
    assert [x.t_step_estimate for x in find_baro_steps(t, b, r, s)] == pytest.approx([30.0, 70.0], abs=0.2)


def test_baro_detector_is_causal():
    t, b, r, s = _baro_flight(60.0, np.random.default_rng(4), 1.0, steps=((20.0, 10.0), (40.0, 12.0)))
    full = _run(t, b, r, s).steps
    cut = int(np.searchsorted(t, 35.0))
    part = _run(t[:cut], b[:cut], r[:cut], s[:cut]).steps
    assert len(full) == 2 and part == [x for x in full if x.t_detected < t[cut]]


def _sigma_1_to_5(t, rng):
    return 1.0 + 4.0 * (0.5 + 0.5 * np.sin(2 * np.pi * t / rng.uniform(30, 200) + rng.uniform(0, 2 * np.pi)))


@pytest.mark.parametrize("ref_corr_s", [None, 30.0])
def test_baro_no_false_alarm_over_20_flights_of_300s(ref_corr_s):
    """Drift 0.7 m / 300 s + white 0.3 m, reference sigma 1-5 m (white, or correlated over 30 s):
    measured 0 alarms in 40 x 300 s either way."""
    alarms = 0
    for seed in range(20):
        rng = np.random.default_rng(500 + seed)
        sig = _sigma_1_to_5(np.arange(0.0, 300.0, 0.05), rng)
        alarms += len(_run(*_baro_flight(300.0, rng, sig, ref_corr_s=ref_corr_s)).steps)
    assert alarms <= 1


def test_baro_small_step_with_a_poor_reference_may_go_undetected():
    """2 m under a 5 m reference sigma is below the detectable size (max(5 sigma, 3 m)): not found,
    and nothing wrong is reported instead."""
    for seed in range(3):
        t, b, r, s = _baro_flight(60.0, np.random.default_rng(seed), 5.0, steps=((30.0, 2.0),))
        assert _run(t, b, r, s).steps == []


def test_baro_cusum_option_finds_smaller_steps_with_a_white_reference():
    cfg = BaroStepConfig(cusum_block_s=0.05)                   # reference error white at the 20 Hz rate
    for seed in range(5):
        t, b, r, s = _baro_flight(60.0, np.random.default_rng(seed), 5.0, steps=((30.0, 10.0),))
        assert _run(t, b, r, s).steps == []                    # 2 sigma: below the persistence rule
        (st,) = _run(t, b, r, s, cfg).steps
        assert st.t_detected - 30.0 <= 2.0 and abs(st.t_step_estimate - 30.0) <= 0.5
        assert abs(st.size_m - 10.0) <= 4.0
    alarms = 0
    for seed in range(20):
        rng = np.random.default_rng(900 + seed)
        alarms += len(_run(*_baro_flight(300.0, rng, _sigma_1_to_5(np.arange(0.0, 300.0, 0.05), rng)), cfg).steps)
    assert alarms <= 1


def test_baro_detector_input_handling():
    det = BaroStepDetector()
    assert det.update(0.0, math.nan, 0.0, 1.0) is None and det.baseline is None
    assert det.update(0.0, 1.0, 0.0, 0.0) is None               # sigma 0: ignored
    det.update(1.0, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        det.update(0.5, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        BaroStepConfig(persist_fraction=0.2)


def test_baro_fault_flags_the_states_it_spans():
    t, b, r, s = _baro_flight(60.0, np.random.default_rng(0), 1.0, steps=((30.0, 50.0),))
    (st,) = _run(t, b, r, s).steps
    ts = np.arange(0.0, 60.0, 0.5)
    tr = health_track(ts, np.arange(0.0, 60.0, 1.0), causal=True, faults=(st.fault,))
    flagged = ts[[("fault_baro" in f) for f in tr.flags]]
    assert flagged.min() == 30.0 and flagged.max() == 31.0


# ============================================================ gate and reset

def test_reset_monitor_gate():
    m = ResetMonitor()
    g3 = chi2.ppf(0.999, 3)
    d = m.update(0.0, g3 * 0.999, 3)
    assert d.accept and not d.reset and d.gate == pytest.approx(g3)
    assert not m.update(1.0, g3 * 1.001, 3).accept
    assert m.update(2.0, chi2.ppf(0.999, 2) * 0.99, 2).accept
    assert not m.update(3.0, math.nan, 3).accept                 # cannot be gated: rejected
    assert ResetMonitor(gate_quantile=0.99).gate(3) == pytest.approx(chi2.ppf(0.99, 3))


def test_reset_after_five_seconds_of_rejection_then_accepts_again():
    m = ResetMonitor()
    dec = {}
    for k in range(0, 31):
        nis = 2.0 if k <= 10 or k > 15 else 500.0                # fixes 11..15 s rejected
        dec[k] = m.update(float(k), nis, 3)
    assert all(dec[k].accept for k in range(11)) and not any(dec[k].reset for k in range(11))
    assert [dec[k].accept for k in range(11, 15)] == [False] * 4
    assert dec[14].rejected_for_s == pytest.approx(4.0)
    assert dec[15].reset and dec[15].accept and dec[15].rejected_for_s == pytest.approx(5.0)
    assert all(dec[k].accept and not dec[k].reset for k in range(16, 31))
    assert m.resets == [15.0]
    (ev,) = m.events()
    assert ev.kind == "fix_rejected" and (ev.t_start, ev.t_end, ev.count) == (11.0, 15.0, 5)


@pytest.mark.parametrize("period", [0.2, 1.0, 15.0])
def test_reset_monitor_never_starves(period):
    """Every fix inconsistent forever: it keeps resetting, never rejects for longer than 5 s + one
    interval (sparse fixes: at the second rejected one)."""
    rng = np.random.default_rng(0)
    m = ResetMonitor()
    t, longest = 0.0, 0.0
    last_accept = None
    for _ in range(400):
        t += period * rng.uniform(0.8, 1.2)
        d = m.update(t, 1e9, 3)
        if last_accept is None:             # the clock starts at the first fix seen
            last_accept = t
        if d.accept:
            longest = max(longest, t - last_accept)
            last_accept = t
        else:
            assert t - last_accept <= max(5.0 + 1.2 * period, 2.4 * period)
    assert len(m.resets) >= 400 * period / (5.0 + 1.2 * period + 2.4 * period) - 1
    assert longest <= max(5.0 + 1.2 * period, 2.4 * period) + 1e-9


def test_single_outlier_is_rejected_without_reset():
    m = ResetMonitor()
    for k in range(20):
        d = m.update(float(k), 1e4 if k == 7 else 1.0, 3)
        assert d.accept == (k != 7) and not d.reset
    (ev,) = m.events()
    assert (ev.t_start, ev.t_end, ev.count) == (7.0, 7.0, 1)


def test_rejected_fixes_after_an_outage_reset_at_the_second():
    m = ResetMonitor()
    for k in range(11):
        assert m.update(float(k), 1.0).accept
    assert not m.update(70.0, 1e3).accept                     # one wild fix after the outage: rejected
    d = m.update(71.0, 1e3)
    assert d.reset and d.rejected_for_s == pytest.approx(61.0)
    inn = Innovation(t=71.5, arrival=72.0, sensor="fix0", norm=1.0, nis=1.0, dof=3)
    assert m.update_innovation(inn).accept
