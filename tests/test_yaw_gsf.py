"""The yaw Gaussian-sum filter on synthetic kinematics (known yaw; crabbing, where yaw != course).

World ENU, body FLU, yaw counter-clockwise from east about up. The IMU is generated
analytically from a planar trajectory with a constant-yaw (or constant-rate) body:
specific force ``f_B = R^T (a_W + g e_up)``, rate ``(0, 0, yaw_rate)``; fixes are the true
position plus N(0, sigma^2) from a seeded generator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vgnav.estimation.yaw_gsf import YawGsf, YawGsfConfig
from vgnav.estimation.yaw_gsf_types import GRAVITY, exp_so3, rz, wrap, yaw_of

DT = 0.01  # IMU period [s]


def _kinematics(duration: float, yaw0: float, yaw_rate: float, accel_fn):
    """Times, positions, velocities, attitudes and the IMU of a level planar flight."""
    t = np.arange(0.0, duration + DT / 2, DT)
    a = np.array([accel_fn(tk) for tk in t])                   # (N, 2) world horizontal accel
    v = np.vstack([np.zeros(2), np.cumsum(a[:-1] * DT, axis=0)])
    p = np.vstack([np.zeros(2), np.cumsum(v[:-1] * DT + 0.5 * a[:-1] * DT * DT, axis=0)])
    yaw = yaw0 + yaw_rate * t
    R = np.array([rz(y) for y in yaw])
    a3 = np.column_stack([a, np.full(len(t), GRAVITY)])
    f_b = np.einsum("nji,nj->ni", R, a3)                       # R^T (a + g up)
    gyro = np.tile([0.0, 0.0, yaw_rate], (len(t), 1))
    return t, p, v, yaw, f_b, gyro


def _run(t, p, f_b, gyro, *, fix_every=0.5, sigma=1.0, seed=0, cfg=YawGsfConfig(), delay=0.0):
    rng = np.random.default_rng(seed)
    g = YawGsf(cfg, t[0], np.r_[p[0], 100.0], sigma, np.eye(3))
    step = int(round(fix_every / DT))
    history = []
    pending = []
    for k in range(len(t) - 1):
        if k > 0 and k % step == 0:
            z = np.r_[p[k], 100.0] + rng.normal(0.0, sigma, 3)
            pending.append((t[k] + delay, t[k], z))
        while pending and pending[0][0] <= t[k] + 1e-9:
            _, tc, z = pending.pop(0)
            g.update_position(tc, z, sigma)
        g.propagate(DT, gyro[k], f_b[k])
        history.append((g.t, g.yaw(), g.yaw_sigma()))
    return g, np.array(history)


def _accel_pulses(tk: float) -> np.ndarray:
    """Hover 5 s, then 2 m/s^2 east for 3 s, a 1.5 m/s^2 north pulse at 12-14 s, coast."""
    if 5.0 <= tk < 8.0:
        return np.array([2.0, 0.0])
    if 12.0 <= tk < 14.0:
        return np.array([0.0, 1.5])
    return np.zeros(2)


@pytest.mark.parametrize("yaw0_deg", [-150.0, -20.0, 75.0, 170.0])
def test_hypotheses_converge_to_the_known_yaw(yaw0_deg):
    yaw0 = math.radians(yaw0_deg)
    t, p, _v, yaw, f_b, gyro = _kinematics(30.0, yaw0, 0.0, _accel_pulses)
    g, hist = _run(t, p, f_b, gyro, seed=int(yaw0_deg) % 97)
    # before any horizontal acceleration the heading is unknown: the mixture stays wide
    assert hist[np.searchsorted(hist[:, 0], 4.9), 2] > math.radians(30.0)
    err = abs(float(wrap(g.yaw() - yaw0)))
    assert err < math.radians(3.0)
    assert g.converged()                                       # sigma < 5 deg
    assert g.yaw_sigma() < math.radians(5.0)
    # the truth is inside 3 sigma, and one hypothesis carries most weight
    assert err < 3.0 * g.yaw_sigma()
    assert g.weights().max() > 0.5
    st = g.state()
    assert st.weights.sum() == pytest.approx(1.0)
    assert abs(float(wrap(yaw_of(st.world_R_body) - yaw0))) < math.radians(3.0)


def test_crabbing_yaw_is_not_the_course():
    """The body points 90 deg left of its motion (side-flight): the GSF finds the body yaw."""
    yaw0 = math.radians(120.0)                                 # body x; the flight goes toward 30 deg
    course = yaw0 - math.pi / 2

    def accel(tk):
        if 3.0 <= tk < 7.0:
            return 1.5 * np.array([math.cos(course), math.sin(course)])
        if 15.0 <= tk < 17.0:
            return 1.2 * np.array([-math.sin(course), math.cos(course)])
        return np.zeros(2)

    t, p, v, _yaw, f_b, gyro = _kinematics(30.0, yaw0, 0.0, accel)
    g, _ = _run(t, p, f_b, gyro, seed=3)
    assert abs(float(wrap(g.yaw() - yaw0))) < math.radians(3.0)
    assert abs(float(wrap(g.yaw() - course))) > math.radians(80.0)   # not the course
    np.testing.assert_allclose(g.state().v_world[:2], v[-1], atol=0.3)


def test_yaw_spin_while_moving():
    """Constant yaw rate (4 deg/s spin) while accelerating: the yaw is tracked through it."""
    rate = math.radians(4.0)
    t, p, _v, yaw, f_b, gyro = _kinematics(30.0, -1.0, rate, _accel_pulses)
    g, _ = _run(t, p, f_b, gyro, seed=5)
    assert abs(float(wrap(g.yaw() - yaw[-1]))) < math.radians(3.0)


def test_late_fixes_are_replayed_like_timely_ones():
    t, p, _v, _yaw, f_b, gyro = _kinematics(20.0, 0.7, 0.0, _accel_pulses)
    g0, _ = _run(t, p, f_b, gyro, seed=11)
    g1, _ = _run(t, p, f_b, gyro, seed=11, delay=0.49)
    assert g1.n_replayed_steps > 0 and g1.n_dropped == 0
    assert abs(float(wrap(g1.yaw() - g0.yaw()))) < math.radians(0.5)
    np.testing.assert_allclose(g1.state().p_world, g0.state().p_world, atol=0.5)


def test_no_acceleration_leaves_the_yaw_unknown():
    t, p, _v, _yaw, f_b, gyro = _kinematics(20.0, 0.3, 0.0, lambda tk: np.zeros(2))
    g, _ = _run(t, p, f_b, gyro, seed=2)
    assert not g.converged()
    assert g.yaw_sigma() > math.radians(45.0)
    # position stays locked to the fixes, velocity near zero
    assert np.linalg.norm(g.state().p_world[:2] - p[-1]) < 2.0
    assert np.linalg.norm(g.state().v_world[:2]) < 0.5


def test_tilted_start_is_levelled():
    """A 2 deg roll error in the start attitude is levelled by the still windows.

    Without a yaw change, tilt and horizontal accelerometer bias are one error (both a
    horizontal specific force): the still windows remove their sum, which is what the
    horizontal acceleration (and hence the yaw) depends on.
    """
    t, p, v, _yaw, f_b, gyro = _kinematics(30.0, 0.4, 0.0, _accel_pulses)
    R0 = exp_so3(np.array([math.radians(2.0), 0.0, 0.0]))
    rng = np.random.default_rng(4)
    g = YawGsf(YawGsfConfig(), 0.0, np.r_[p[0], 100.0], 1.0, R0)
    for k in range(len(t) - 1):
        if k > 0 and k % 50 == 0:
            g.update_position(t[k], np.r_[p[k], 100.0] + rng.normal(0, 1.0, 3), 1.0)
        g.propagate(DT, gyro[k], f_b[k])
    assert g.n_still > 0
    st = g.state()
    a_est = st.world_R_body @ (f_b[-1] - st.accel_bias)         # true acceleration is 0 here
    assert np.linalg.norm(a_est[:2]) < 0.05                      # 2 deg tilt alone: 0.34 m/s^2
    assert abs(float(wrap(g.yaw() - 0.4))) < math.radians(3.0)
    np.testing.assert_allclose(st.v_world[:2], v[-1], atol=0.3)


@pytest.mark.parametrize("bad", [dict(n_models=2), dict(accel_noise=0.0), dict(min_weight=0.5),
                                 dict(max_delay=-1.0), dict(still_sigma=float("nan"))])
def test_bad_config(bad):
    with pytest.raises(ValueError):
        YawGsfConfig(**bad)


def test_bad_inputs():
    g = YawGsf(YawGsfConfig(), 0.0, np.zeros(3), 1.0, np.eye(3))
    with pytest.raises(ValueError):
        g.propagate(0.0, np.zeros(3), np.r_[0, 0, GRAVITY])
    with pytest.raises(ValueError):
        g.update_position(0.0, np.full(3, np.nan), 1.0)
    with pytest.raises(ValueError):
        YawGsf(YawGsfConfig(), 0.0, np.zeros(3), 1.0, 2.0 * np.eye(3))
    g.propagate(1.0, np.zeros(3), np.r_[0, 0, GRAVITY])
    assert not g.update_position(-10.0, np.zeros(3), 1.0)      # older than the replay buffer
    assert g.n_dropped == 1
