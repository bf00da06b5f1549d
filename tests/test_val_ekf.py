"""The paper's VAL (COPOSIT-EKF) 9-state filter: model, Jacobians, Q modes, updates, consistency.

Truth comes from outside the filter: closed-form motion (free fall, constant body
rate, hover), the simulator's exact ground truth, finite differences, and
Monte-Carlo draws for the NIS statistics.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from vgnav.errors import VgnavError
from vgnav.estimation.measurements import LandmarkPoseFix
from vgnav.estimation.val_ekf import (
    EulerConvention, FirstVelocity, QMode, QSpace, ValEkf, ValEkfConfig, euler_rate_matrix,
    euler_to_matrix, matrix_to_euler, noise_jacobian, predict_state, run_val_ekf,
    transition_jacobian, wrap_angle, x0_from_pose,
)
from vgnav.sim.scenarios import Scenario
from vgnav.sim.simulate import SimConfig, simulate
from vgnav.trajectory import rotation_from_wxyz

G = np.array([0.0, 0.0, -9.80665])
CONVENTIONS = list(EulerConvention)


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _rot_err(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(Rotation.from_matrix(Ra.T @ Rb).magnitude())


def _hover_imu(theta: np.ndarray, n: int, rate: float, euler=EulerConvention.ZYX_ENU_FLU):
    """n samples of a body at rest with attitude theta: gyro 0, accel = R^T (-g)."""
    R = euler_to_matrix(theta, euler)
    t = np.arange(n) / rate
    return t, np.zeros((n, 3)), np.tile(R.T @ -G, (n, 1))


# ---------------------------------------------------------------- simulator flights (shared)

@pytest.fixture(scope="module")
def clean_flight():
    return simulate(SimConfig(scenario=Scenario.LANDING, noise_free=True, duration=40))


@pytest.fixture(scope="module")
def noisy_flight():
    return simulate(SimConfig(scenario=Scenario.LANDING, duration=40, seed=3))


def _imu_and_truth(flight):
    imu, gt = flight.imu, flight.groundtruth
    t = (imu.stamps_ns - imu.stamps_ns[0]) / 1e9
    assert np.array_equal(imu.stamps_ns, gt.stamps_ns)
    return t, imu.gyro, imu.accel, gt.p, rotation_from_wxyz(gt.q_wxyz).as_matrix(), gt.v


# ---------------------------------------------------------------- rotations and conventions

def test_conventions_mean_what_the_docs_say():
    e1, e2 = np.eye(3)[0], np.eye(3)[1]
    enu, ned = EulerConvention.ZYX_ENU_FLU, EulerConvention.ZYX_NED_FRD
    # heading: ENU yaw 0 = east, pi/2 = north; NED yaw 0 = north, pi/2 = east
    np.testing.assert_allclose(euler_to_matrix([0, 0, 0], enu) @ e1, [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix([0, 0, np.pi / 2], enu) @ e1, [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix([0, 0, 0], ned) @ e1, [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix([0, 0, np.pi / 2], ned) @ e1, [1, 0, 0], atol=1e-15)
    # pitch: NED positive = nose up; ENU/FLU positive = nose down
    assert (euler_to_matrix([0, 0.1, 0.4], ned) @ e1)[2] == pytest.approx(math.sin(0.1))
    assert (euler_to_matrix([0, 0.1, 0.4], enu) @ e1)[2] == pytest.approx(-math.sin(0.1))
    # roll positive = right side (body -y in FLU) down, in both
    for conv in CONVENTIONS:
        assert (euler_to_matrix([0.1, 0, 0.4], conv) @ -e2)[2] == pytest.approx(-math.sin(0.1))
    # body up (FLU z) is world up when level, in both
    for conv in CONVENTIONS:
        np.testing.assert_allclose(euler_to_matrix([0, 0, 1.0], conv)[:, 2], [0, 0, 1], atol=1e-15)


def test_euler_round_trip_and_convention_relation():
    rng = np.random.default_rng(1)
    for _ in range(50):
        th = np.array([rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)])
        for conv in CONVENTIONS:
            np.testing.assert_allclose(matrix_to_euler(euler_to_matrix(th, conv), conv), th, atol=1e-9)
        R = euler_to_matrix(th, EulerConvention.ZYX_ENU_FLU)
        ned = matrix_to_euler(R, EulerConvention.ZYX_NED_FRD)
        want = np.array([th[0], -th[1], np.pi / 2 - th[2]])
        np.testing.assert_allclose(wrap_angle(ned - want), 0.0, atol=1e-9)


@pytest.mark.parametrize("conv", CONVENTIONS)
def test_euler_rate_matrix_matches_body_rate_kinematics(conv):
    """R(theta + h E w) = R(theta) expm(h [w]x) + O(h^2) for body-frame (FLU) rates w."""
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(20):
        th = np.array([rng.uniform(-3, 3), rng.uniform(-1.3, 1.3), rng.uniform(-3, 3)])
        w = rng.normal(size=3)
        R1 = euler_to_matrix(th + h * euler_rate_matrix(th, conv) @ w, conv)
        R2 = euler_to_matrix(th, conv) @ expm(h * _skew(w))
        assert np.abs(R1 - R2).max() < 1e-10


def test_euler_rate_matrix_refuses_gimbal_lock():
    with pytest.raises(ValueError, match="gimbal lock"):
        euler_rate_matrix(np.array([0.0, np.pi / 2, 0.0]))


# ---------------------------------------------------------------- prediction model

@pytest.mark.parametrize("conv", CONVENTIONS)
@pytest.mark.parametrize("half", [True, False])
def test_jacobians_match_finite_differences(conv, half):
    rng = np.random.default_rng(3)
    dt, h = 0.05, 1e-6
    for _ in range(10):
        x = np.concatenate([rng.normal(size=3) * 50, rng.normal(size=3) * 3,
                            [rng.uniform(-2, 2), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)]])
        w, f = rng.normal(size=3), rng.normal(size=3) * 3 + [0, 0, 9.8]
        F = transition_jacobian(x, w, f, dt, conv, half)
        F_fd = np.empty((9, 9))
        for j in range(9):
            d = np.zeros(9)
            d[j] = h
            F_fd[:, j] = (predict_state(x + d, w, f, dt, G, conv, half)
                          - predict_state(x - d, w, f, dt, G, conv, half)) / (2 * h)
        np.testing.assert_allclose(F, F_fd, atol=1e-7)
        L = noise_jacobian(x, dt, conv, half)
        L_fd = np.empty((9, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = h
            L_fd[:, j] = (predict_state(x, w + d[3:], f + d[:3], dt, G, conv, half)
                          - predict_state(x, w - d[3:], f - d[:3], dt, G, conv, half)) / (2 * h)
        np.testing.assert_allclose(L, L_fd, atol=1e-7)


@pytest.mark.parametrize("conv", CONVENTIONS)
def test_free_fall_with_constant_body_rate_matches_closed_form(conv):
    """f = 0: p, v are exact ballistic; attitude follows R0 expm(t [w]x); yaw crosses +-pi."""
    th0 = np.array([0.2, -0.3, 3.0])
    w = np.array([0.3, -0.2, 0.5])
    x0 = np.concatenate([[10.0, -5.0, 100.0], [1.0, 2.0, 3.0], th0])
    rate, T = 1000.0, 2.0
    n = int(T * rate) + 1
    t = np.arange(n) / rate
    ekf = ValEkf(ValEkfConfig(euler=conv), 0.0, x0)
    yaws = []
    for k in range(1, n):
        ekf.propagate(t[k - 1:k + 1], np.tile(w, (2, 1)), np.zeros((2, 3)))
        yaws.append(ekf.x[8])
    assert ekf.t == pytest.approx(T)
    np.testing.assert_allclose(ekf.x[3:6], x0[3:6] + G * T, atol=1e-9)
    np.testing.assert_allclose(ekf.x[0:3], x0[0:3] + x0[3:6] * T + 0.5 * G * T ** 2, atol=1e-9)
    R_true = euler_to_matrix(th0, conv) @ expm(T * _skew(w))
    assert _rot_err(ekf.world_T_body()[:3, :3], R_true) < 2e-3
    yaws = np.array(yaws)
    assert np.all((yaws >= -np.pi) & (yaws < np.pi))


def test_prediction_alone_tracks_noise_free_simulator_truth(clean_flight):
    t, gyro, accel, p, R, v = _imu_and_truth(clean_flight)
    k0, k1 = 2000, 4000  # 10 s .. 20 s: the approach accelerates and pitches
    trajs = {}
    for conv in CONVENTIONS:
        x0 = x0_from_pose(_pose(R[k0], p[k0]), v[k0], conv)
        trajs[conv] = tr = run_val_ekf(t[:k1 + 1], gyro[:k1 + 1], accel[:k1 + 1], [],
                                       ValEkfConfig(euler=conv), t[k0], x0)
        np.testing.assert_allclose(tr.t, t[k0:k1 + 1])
        assert np.abs(tr.p - p[k0:k1 + 1]).max() < 0.1
        assert np.abs(tr.v - v[k0:k1 + 1]).max() < 0.01
        ang = (tr.rotations.inv() * Rotation.from_matrix(R[k0:k1 + 1])).magnitude()
        assert ang.max() < 5e-4
        # the motion is real: the truth moved and turned its velocity
        assert np.linalg.norm(p[k1] - p[k0]) > 5.0
    a, b = trajs.values()
    np.testing.assert_allclose(a.p, b.p, atol=1e-9)
    assert (a.rotations.inv() * b.rotations).magnitude().max() < 1e-9


# ---------------------------------------------------------------- process noise modes

def _hover_P(cfg: ValEkfConfig, rate: float, T: float, split_at: np.ndarray | None = None) -> np.ndarray:
    theta = np.array([0.0, 0.0, 0.3])
    n = int(round(T * rate)) + 1
    t, g, a = _hover_imu(theta, n, rate, cfg.euler)
    ekf = ValEkf(cfg, 0.0, np.concatenate([np.zeros(6), theta]), np.zeros((9, 9)))
    for ts in (split_at if split_at is not None else []):
        ekf.propagate_to(ts, t, g, a)
    ekf.propagate(t, g, a)
    assert ekf.t == pytest.approx(T)
    return ekf.P


def test_q_modes_closed_form_at_hover():
    """Level hover, no rotation: the attitude block only collects Q; the U axis is a double integrator."""
    qa, qg = 25.0, 0.25
    T = 2.0
    cont = _hover_P(ValEkfConfig(q_mode=QMode.CONTINUOUS), 100.0, T)
    np.testing.assert_allclose(np.diag(cont)[6:9], qg * T, rtol=1e-12)
    assert cont[5, 5] == pytest.approx(qa * T, rel=1e-12)
    assert cont[2, 5] == pytest.approx(qa * T ** 2 / 2, rel=1e-9)
    assert cont[2, 2] == pytest.approx(qa * T ** 3 / 3, rel=1e-9)
    disc = _hover_P(ValEkfConfig(q_mode=QMode.DISCRETE_PER_STEP), 100.0, T)
    np.testing.assert_allclose(np.diag(disc)[6:9], qg * 0.01 ** 2 * 200, rtol=1e-9)
    assert disc[5, 5] == pytest.approx(qa * 0.01 ** 2 * 200, rel=1e-9)
    frame = _hover_P(ValEkfConfig(q_mode=QMode.PER_FRAME, frame_period_s=0.5), 100.0, T)
    np.testing.assert_allclose(np.diag(frame)[6:9], 4 * qg * 0.5 ** 2, rtol=1e-9)  # ticks 0.5 .. 2.0
    assert frame[5, 5] == pytest.approx(4 * qa * 0.5 ** 2, rel=1e-9)


def test_continuous_q_is_rate_independent_and_discrete_is_not():
    T = 2.0
    c100 = _hover_P(ValEkfConfig(q_mode=QMode.CONTINUOUS), 100.0, T)
    c50 = _hover_P(ValEkfConfig(q_mode=QMode.CONTINUOUS), 50.0, T)
    np.testing.assert_allclose(np.diag(c50)[5:9], np.diag(c100)[5:9], rtol=1e-9)
    # horizontal velocity also collects attitude noise through gravity: qa T + g^2 qg T^3 / 3,
    # up to the O(dt) discretisation of that coupling
    want = 25.0 * T + 9.80665 ** 2 * 0.25 * T ** 3 / 3
    for P in (c100, c50):
        np.testing.assert_allclose(np.diag(P)[3:5], want, rtol=1e-2)
    d100 = _hover_P(ValEkfConfig(q_mode=QMode.DISCRETE_PER_STEP), 100.0, T)
    d50 = _hover_P(ValEkfConfig(q_mode=QMode.DISCRETE_PER_STEP), 50.0, T)
    np.testing.assert_allclose(np.diag(d50)[6:9], 2 * np.diag(d100)[6:9], rtol=1e-9)


def test_discrete_q_is_shared_when_an_update_time_splits_a_sample():
    cfg = ValEkfConfig(q_mode=QMode.DISCRETE_PER_STEP)
    whole = _hover_P(cfg, 100.0, 2.0)
    split = _hover_P(cfg, 100.0, 2.0, split_at=np.array([0.003, 0.5047, 1.2991]))
    np.testing.assert_allclose(np.diag(split)[6:9], np.diag(whole)[6:9], rtol=1e-9)


def test_state_space_q_and_its_attitude_block():
    cfg = ValEkfConfig(q_mode=QMode.DISCRETE_PER_STEP, q_space=QSpace.STATE)
    P = _hover_P(cfg, 100.0, 2.0)
    np.testing.assert_allclose(np.diag(P)[6:9], 0.0)  # the paper's Q read as [p, v]: no attitude noise
    np.testing.assert_allclose(np.diag(P)[3:6], 0.25 * 200, rtol=1e-9)
    P = _hover_P(replace(cfg, q_att_diag=(1e-3, 2e-3, 3e-3)), 100.0, 2.0)
    np.testing.assert_allclose(np.diag(P)[6:9], np.array([1e-3, 2e-3, 3e-3]) * 200, rtol=1e-9)
    P = _hover_P(replace(cfg, q_mode=QMode.CONTINUOUS), 100.0, 2.0)
    np.testing.assert_allclose(np.diag(P)[3:6], 0.25 * 2.0, rtol=1e-9)


# ---------------------------------------------------------------- corrections

def test_yaw_innovation_wraps_across_pi():
    theta = np.array([0.0, 0.0, np.pi - 0.05])
    t, g, a = _hover_imu(theta, 21, 100.0)
    g[:, 2] = 0.5  # level: yaw rate = body z rate; 0.2 s -> yaw = pi + 0.05
    a[:] = [0.0, 0.0, 9.80665]
    ekf = ValEkf(ValEkfConfig(), 0.0, np.concatenate([np.zeros(6), theta]))
    ekf.propagate(t, g, a)
    assert ekf.x[8] == pytest.approx(-np.pi + 0.05, abs=1e-9)
    assert _rot_err(ekf.world_T_body()[:3, :3], euler_to_matrix([0, 0, np.pi + 0.05])) < 1e-9
    nis = ekf.update_pose(ekf.t, _pose(euler_to_matrix([0, 0, np.pi + 0.06]), ekf.x[0:3]))
    assert ekf.last_innovation[-1] == pytest.approx(0.01, abs=1e-9)
    assert nis < 1.0
    assert -np.pi <= ekf.x[8] < -np.pi + 0.06
    # and the other way round: state just below +pi... measured just above -pi
    ekf = ValEkf(ValEkfConfig(), 0.0, np.r_[np.zeros(6), 0.0, 0.0, -np.pi + 0.01])
    ekf.update_pose(0.0, _pose(euler_to_matrix([0, 0, np.pi - 0.01]), np.zeros(3)))
    assert ekf.last_innovation[-1] == pytest.approx(-0.02, abs=1e-9)
    assert abs(wrap_angle(ekf.x[8] - np.pi)) < 0.02


def test_first_velocity_policies():
    theta = np.array([0.02, -0.01, 0.7])
    v0 = np.array([2.0, -1.0, 0.5])
    x0 = np.concatenate([[1.0, 2.0, 30.0], v0, theta])
    R0 = euler_to_matrix(theta)
    cfg = ValEkfConfig()
    pv, rv = cfg.p0_diag[3], cfg.r_diag[3]
    # SKIP: position and angles only; with a diagonal P0 the velocity is untouched
    skip = ValEkf(cfg, 0.0, x0)
    skip.update_pose(0.0, _pose(R0, [1.5, 2.5, 29.0]))
    assert skip.last_innovation.shape == (6,)
    np.testing.assert_array_equal(skip.x[3:6], v0)
    np.testing.assert_array_equal(skip.P[3:6, 3:6], ValEkf(cfg, 0.0, x0).P[3:6, 3:6])
    # ZERO: velocity measured as 0 -> v+ = v0 * rv / (pv + rv)
    zero = ValEkf(replace(cfg, first_velocity=FirstVelocity.ZERO), 0.0, x0)
    zero.update_pose(0.0, _pose(R0, [1.5, 2.5, 29.0]))
    assert zero.last_innovation.shape == (9,)
    np.testing.assert_allclose(zero.x[3:6], v0 * rv / (pv + rv), rtol=1e-12)
    # the next pose differences the two COPOSIT positions (paper eq. 4), whatever the policy
    t, g, a = _hover_imu(theta, 51, 100.0)
    p1 = np.array([2.5, 2.0, 29.4])
    for ekf in (skip, zero):
        ekf.propagate(t, g, a)
        v_pred = ekf.x[3:6]
        ekf.update_pose(0.5, _pose(R0, p1))
        assert ekf.last_innovation.shape == (9,)
        np.testing.assert_allclose(ekf.last_innovation[3:6],
                                   (p1 - [1.5, 2.5, 29.0]) / 0.5 - v_pred, atol=1e-12)
    # a pose too far from its predecessor is treated like the first one
    gap = ValEkf(replace(cfg, velocity_max_gap_s=0.2), 0.0, x0)
    gap.update_pose(0.0, _pose(R0, [1.5, 2.5, 29.0]))
    gap.propagate(t, g, a)
    gap.update_pose(0.5, _pose(R0, p1))
    assert gap.last_innovation.shape == (6,)


def _mc_nis(q_scale: float, runs: int, rng: np.random.Generator) -> np.ndarray:
    """NIS of one pose update after 1 s of noisy IMU, truth drawn from (x0, P0), noise from (Q, R)."""
    rate, T = 50.0, 1.0
    sa, sg = 2.0, 0.2  # per-sample IMU noise std [m/s^2], [rad/s]
    r_diag = (0.0025,) * 3 + (1.0,) * 3 + (1e-4,) * 3
    cfg = ValEkfConfig(q_diag=(q_scale * sa ** 2,) * 3 + (q_scale * sg ** 2,) * 3, r_diag=r_diag,
                       q_mode=QMode.DISCRETE_PER_STEP, first_velocity=FirstVelocity.SKIP)
    P0 = np.diag([0.01] * 3 + [0.01] * 3 + [1e-4] * 3)
    th_true = np.array([0.05, -0.04, 1.0])
    x_true = np.concatenate([[5.0, -3.0, 40.0], [1.0, 0.5, -0.2], th_true])
    n = int(T * rate) + 1
    t, g_true, a_true = _hover_imu(th_true, n, rate)  # constant-velocity truth: f = R^T(-g), w = 0
    p_T = x_true[0:3] + x_true[3:6] * T
    L0 = np.linalg.cholesky(P0)
    out = np.empty(runs)
    for i in range(runs):
        ekf = ValEkf(cfg, 0.0, x_true + L0 @ rng.standard_normal(9), P0)
        ekf.propagate(t, g_true + sg * rng.standard_normal((n, 3)),
                      a_true + sa * rng.standard_normal((n, 3)))
        z_th = th_true + 1e-2 * rng.standard_normal(3)
        z_p = p_T + 0.05 * rng.standard_normal(3)
        out[i] = ekf.update_pose(T, _pose(euler_to_matrix(z_th), z_p))
    return out


def test_nis_is_chi2_when_q_and_r_match_the_noise():
    rng = np.random.default_rng(11)
    nis = _mc_nis(1.0, 200, rng)
    assert 5.0 < nis.mean() < 7.0  # E = 6 dof, std of the mean 0.245
    frac = np.mean(nis > chi2.ppf(0.95, 6))
    assert 0.01 < frac < 0.10
    # an overconfident filter (Q / 100) shows in the same statistic
    assert _mc_nis(0.01, 100, rng).mean() > 12.0


# ---------------------------------------------------------------- whole flights

@pytest.mark.parametrize("cfg", [ValEkfConfig(), ValEkfConfig(q_mode=QMode.PER_FRAME, frame_period_s=0.1)],
                         ids=["default-continuous", "per-frame-10Hz"])
def test_exact_poses_at_10hz_converge_within_3_sigma(noisy_flight, cfg):
    t, gyro, accel, p, R, v = _imu_and_truth(noisy_flight)
    x0 = x0_from_pose(_pose(R[0], p[0]), v[0]) + np.r_[4, -3, 2, 0.8, -0.5, 0.3, 0.02, -0.02, 0.05]
    ekf = ValEkf(cfg, 0.0, x0)
    ekf.propagate(t[:1], gyro[:1], accel[:1])
    ks = np.arange(20, t.size, 20)  # 10 Hz
    errs, sig, nis = [], [], []
    for k in ks:
        ekf.propagate_to(t[k], t, gyro, accel)
        nis.append(ekf.update_pose(t[k], _pose(R[k], p[k])))
        e = ekf.x - np.concatenate([p[k], v[k], matrix_to_euler(R[k])])
        e[6:9] = wrap_angle(e[6:9])
        errs.append(e)
        sig.append(np.sqrt(np.diag(ekf.P)))
    errs, sig, nis = np.array(errs), np.array(sig), np.array(nis)
    assert np.all(np.abs(errs) <= 3.0 * sig)
    late = t[ks] > 20.0
    assert np.abs(errs[late, 0:3]).mean() < 0.1       # from 5.4 m at the start
    assert np.abs(errs[late, 3:6]).mean() < 0.01      # from 1.0 m/s
    assert np.abs(errs[late, 6:9]).mean() < 1e-3      # from 0.05 rad
    assert np.all(np.isfinite(nis)) and nis.mean() < 9.0  # exact data, the paper's R: conservative


def test_run_val_ekf_matches_the_step_by_step_filter(noisy_flight):
    t, gyro, accel, p, R, v = _imu_and_truth(noisy_flight)
    n = 801  # 4 s
    t, gyro, accel = t[:n], gyro[:n], accel[:n]
    cfg = ValEkfConfig()
    x0 = x0_from_pose(_pose(R[0], p[0]), v[0])
    fixes = [LandmarkPoseFix(t=float(t[k]) + off, world_T_body=_pose(R[k], p[k]), cov=np.eye(6))
             for k, off in ((200, 0.0), (400, 0.0021), (600, 0.0))]
    tr = run_val_ekf(t, gyro, accel, fixes[::-1], cfg, 0.0, x0)
    np.testing.assert_allclose(tr.t, t)
    assert tr.cov_p.shape == (n, 3, 3) and tr.v.shape == (n, 3)
    ekf = ValEkf(cfg, 0.0, x0)
    ekf.propagate(t[:1], gyro[:1], accel[:1])
    for m in fixes:
        ekf.propagate_to(m.t, t, gyro, accel)
        ekf.update_pose(m.t, m.world_T_body)
    ekf.propagate(t, gyro, accel)
    np.testing.assert_allclose(tr.p[-1], ekf.x[0:3], atol=1e-9)
    np.testing.assert_allclose(tr.cov_p[-1], ekf.position_cov(), rtol=1e-9)
    # the row at a pose's stamp is the corrected state; a pose between stamps shows from the next one
    ref = ValEkf(cfg, 0.0, x0)
    ref.propagate(t[:201], gyro[:201], accel[:201])
    before = ref.x
    ref.update_pose(t[200], fixes[0].world_T_body)
    np.testing.assert_allclose(tr.p[200], ref.x[0:3], atol=1e-9)
    assert not np.allclose(before[0:3], ref.x[0:3])


# ---------------------------------------------------------------- bad input

def test_bad_config_is_a_user_error():
    with pytest.raises(VgnavError, match="q_diag"):
        ValEkfConfig(q_diag=(1.0, 2.0))
    with pytest.raises(VgnavError, match="r_diag"):
        ValEkfConfig(r_diag=(25, 25, 25, 0.09, 0.09, 0.0, 1e-4, 1e-4, 1e-4))
    with pytest.raises(VgnavError, match="q_mode"):
        ValEkfConfig(q_mode="continuous")
    with pytest.raises(VgnavError, match="frame_period_s"):
        ValEkfConfig(frame_period_s=0.0)
    with pytest.raises(VgnavError, match="gravity"):
        ValEkfConfig(gravity=(0.0, -9.8))


def test_misuse_raises_clear_errors():
    x0 = np.zeros(9)
    t, g, a = _hover_imu(np.zeros(3), 11, 100.0)
    ekf = ValEkf(ValEkfConfig(), 0.05, x0)
    with pytest.raises(ValueError, match="no IMU sample"):
        ekf.propagate(t[6:], g[6:], a[6:])
    ekf.propagate(t, g, a)
    with pytest.raises(ValueError, match="propagate_to"):
        ekf.update_pose(0.05, np.eye(4))
    with pytest.raises(ValueError, match="backwards"):
        ekf.propagate_to(0.01, t, g, a)
    with pytest.raises(ValueError, match="orthonormal"):
        ekf.update_pose(ekf.t, np.diag([2.0, 1.0, 1.0, 1.0]))
    ekf.update_pose(ekf.t, np.eye(4))
    with pytest.raises(ValueError, match="does not follow"):
        ekf.update_pose(ekf.t, np.eye(4))
    with pytest.raises(ValueError, match="strictly increasing"):
        ekf.propagate(t[::-1], g, a)
    with pytest.raises(ValueError, match="x0"):
        ValEkf(ValEkfConfig(), 0.0, np.zeros(8))
    fix = LandmarkPoseFix(t=0.5, world_T_body=np.eye(4), cov=np.eye(6))
    with pytest.raises(ValueError, match="outside the IMU span"):
        run_val_ekf(t, g, a, [fix], ValEkfConfig(), 0.0, x0)
    fix = LandmarkPoseFix(t=0.05, world_T_body=np.eye(4), cov=np.eye(6))
    with pytest.raises(ValueError, match="two poses"):
        run_val_ekf(t, g, a, [fix, fix], ValEkfConfig(), 0.0, x0)
