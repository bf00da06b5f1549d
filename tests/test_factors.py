"""Tests of vgnav.estimation.factors: Jacobians by finite differences, errors in closed form.

Pose3 tangent order in GTSAM is [rot, trans]; perturbations are applied with
``Pose3.retract(xi)`` (right-multiplied, body frame), the chart the Jacobians
are defined in.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X, Z
from scipy.spatial.transform import Rotation

from vgnav.estimation import factors as F
from vgnav.estimation.measurements import (
    ImuSample,
    LandmarkPoseFix,
    PositionFix,
    RelativePose,
    WorldDisplacement,
    WorldVelocity,
)
from vgnav.flight import ImuNoise
from vgnav.sensors.baro import BARO_BIAS, BaroAltitude, altitude_to_kpa, baro_factor
from vgnav.sensors.base import StateKeys

EPS = 1e-6


def _pose(rotvec, t) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(Rotation.from_rotvec(rotvec).as_matrix()), np.asarray(t, float))


def _num_jac_pose(fun, pose: gtsam.Pose3) -> np.ndarray:
    """Central differences of fun(pose) w.r.t. the Pose3 tangent (retract)."""
    cols = []
    for k in range(6):
        e = np.zeros(6)
        e[k] = EPS
        cols.append((fun(pose.retract(e)) - fun(pose.retract(-e))) / (2 * EPS))
    return np.column_stack(cols)


def _num_jac_vec(fun, v: np.ndarray) -> np.ndarray:
    cols = []
    for k in range(v.size):
        e = np.zeros(v.size)
        e[k] = EPS
        cols.append((fun(v + e) - fun(v - e)) / (2 * EPS))
    return np.column_stack(cols)


POSES = [
    (_pose([0.0, 0.0, 0.0], [0, 0, 0]), _pose([0.0, 0.0, 0.0], [1, 2, 3])),
    (_pose([0.3, -0.2, 1.1], [10, -4, 50]), _pose([-0.1, 0.4, -2.0], [13, -1, 47])),
    (_pose([2.5, 0.5, -0.7], [-3, 8, 1]), _pose([0.9, -1.2, 0.2], [0, 0, 0])),
]
AXES = [(0, 1), (2,), (0, 1, 2), (1, 0), (2, 0)]


# -- pure residuals ---------------------------------------------------------------

@pytest.mark.parametrize("axes", AXES)
@pytest.mark.parametrize("pi,pj", POSES)
def test_world_displacement_residual_value_and_jacobians(pi, pj, axes):
    d = np.linspace(0.3, -1.0, len(axes))
    r, Hi, Hj = F.world_displacement_residual(pi, pj, axes, d)
    ax = list(axes)
    np.testing.assert_allclose(r, (pj.matrix()[:3, 3] - pi.matrix()[:3, 3])[ax] - d, atol=1e-12)
    Ni = _num_jac_pose(lambda p: F.world_displacement_residual(p, pj, axes, d)[0], pi)
    Nj = _num_jac_pose(lambda p: F.world_displacement_residual(pi, p, axes, d)[0], pj)
    np.testing.assert_allclose(Hi, Ni, atol=1e-7)
    np.testing.assert_allclose(Hj, Nj, atol=1e-7)
    assert Hi.shape == Hj.shape == (len(axes), 6)


@pytest.mark.parametrize("axes", AXES)
def test_world_velocity_residual_value_and_jacobian(axes):
    v = np.array([3.0, -1.5, 0.25])
    z = np.arange(len(axes), dtype=float)
    r, J = F.world_velocity_residual(v, axes, z)
    np.testing.assert_allclose(r, v[list(axes)] - z, atol=1e-15)
    np.testing.assert_allclose(J, _num_jac_vec(lambda x: F.world_velocity_residual(x, axes, z)[0], v), atol=1e-8)


# -- custom factors: linearize() vs numeric derivative of unwhitenedError ------------------

def _check_linearization(factor, values: gtsam.Values, kinds: dict[int, str]) -> None:
    """Whitened A, b of factor.linearize against numeric derivatives of unwhitenedError."""
    lf = factor.linearize(values)
    A, b = lf.jacobian()
    Rw = factor.noiseModel().R()  # sqrt information (Gaussian model)
    r0 = factor.unwhitenedError(values)
    np.testing.assert_allclose(b, -Rw @ r0, atol=1e-9)
    blocks = []
    for key in factor.keys():
        def err(x, key=key):
            v = gtsam.Values(values)
            v.erase(key)
            v.insert(key, x)
            return factor.unwhitenedError(v)

        if kinds[key] == "pose":
            blocks.append(_num_jac_pose(err, values.atPose3(key)))
        else:
            blocks.append(_num_jac_vec(err, values.atVector(key)))
    np.testing.assert_allclose(A, Rw @ np.hstack(blocks), atol=1e-6)


@pytest.mark.parametrize("axes", [(0, 1), (2,), (0, 1, 2)])
@pytest.mark.parametrize("pi,pj", POSES)
def test_world_displacement_factor_linearization(pi, pj, axes):
    n = len(axes)
    cov = np.diag(np.linspace(0.5, 2.0, n)) + 0.1
    m = WorldDisplacement(t_from=1.0, t_to=2.0, d_world=np.linspace(1, 2, n), cov=cov, axes=axes)
    f = F.world_displacement_factor(3, 7, m)
    assert list(f.keys()) == [X(3), X(7)]
    vals = gtsam.Values()
    vals.insert(X(3), pi)
    vals.insert(X(7), pj)
    ax = list(axes)
    r = f.unwhitenedError(vals)
    np.testing.assert_allclose(r, (pj.translation() - pi.translation())[ax] - m.d_world, atol=1e-12)
    np.testing.assert_allclose(f.error(vals), 0.5 * r @ np.linalg.solve(cov, r), rtol=1e-9)
    _check_linearization(f, vals, {X(3): "pose", X(7): "pose"})


@pytest.mark.parametrize("axes", [(0, 1), (1,), (2, 0, 1)])
def test_world_velocity_factor_linearization(axes):
    n = len(axes)
    cov = np.eye(n) * 0.04 + 0.01
    m = WorldVelocity(t=1.0, v_world=np.linspace(-1, 1, n), cov=cov, axes=axes)
    f = F.world_velocity_factor(5, m)
    assert list(f.keys()) == [V(5)]
    vals = gtsam.Values()
    v = np.array([4.0, -2.0, 0.5])
    vals.insert(V(5), v)
    r = f.unwhitenedError(vals)
    np.testing.assert_allclose(r, v[list(axes)] - m.v_world, atol=1e-12)
    _check_linearization(f, vals, {V(5): "vec"})


# -- C++ factors built here: errors in closed form -------------------------------------

def test_position_fix_error_is_position_minus_measurement():
    pose = _pose([0.2, -0.1, 0.8], [100.0, -20.0, 35.0])
    z = np.array([97.0, -18.5, 36.0])
    cov = np.array([[4.0, 1.0, 0.0], [1.0, 9.0, 0.0], [0.0, 0.0, 16.0]])
    f = F.position_fix_factor(2, PositionFix(t=0.0, p_world=z, cov=cov))
    assert isinstance(f, gtsam.GPSFactor)
    vals = gtsam.Values()
    vals.insert(X(2), pose)
    r = f.unwhitenedError(vals)
    np.testing.assert_allclose(r, pose.translation() - z, atol=1e-12)
    np.testing.assert_allclose(f.error(vals), 0.5 * r @ np.linalg.solve(cov, r), rtol=1e-9)


def test_position_fix_with_lever_arm():
    R = Rotation.from_euler("ZYX", [1.0, 0.1, -0.2])
    pose = gtsam.Pose3(gtsam.Rot3(R.as_matrix()), np.array([5.0, 6.0, 7.0]))
    arm = np.array([0.5, -0.2, 0.3])
    z = np.array([5.5, 5.0, 7.1])
    f = F.position_fix_factor(0, PositionFix(t=0.0, p_world=z, cov=np.ones(3), lever_arm_body=arm))
    assert isinstance(f, gtsam.GPSFactorArm)
    vals = gtsam.Values()
    vals.insert(X(0), pose)
    np.testing.assert_allclose(f.unwhitenedError(vals), pose.translation() + R.apply(arm) - z, atol=1e-12)


def test_robust_fix_downweights_a_50m_outlier():
    pose = _pose([0, 0, 0], [0, 0, 0])
    vals = gtsam.Values()
    vals.insert(X(0), pose)
    k = 1.345
    out = np.array([50.0, 0.0, 0.0])
    fg = F.position_fix_factor(0, PositionFix(t=0.0, p_world=out, cov=np.ones(3)))
    fr = F.position_fix_factor(0, PositionFix(t=0.0, p_world=out, cov=np.ones(3), robust=True), huber_k=k)
    np.testing.assert_allclose(fg.error(vals), 0.5 * 50.0**2, rtol=1e-12)
    np.testing.assert_allclose(fr.error(vals), k * 50.0 - 0.5 * k**2, rtol=1e-9)  # Huber, linear tail
    # IRLS weight of the linearised factor: sqrt(k / |e|) on the whitened rows
    Ag, bg = fg.linearize(vals).jacobian()
    Ar, br = fr.linearize(vals).jacobian()
    w = np.sqrt(k / 50.0)
    np.testing.assert_allclose(Ar, w * Ag, atol=1e-9)
    np.testing.assert_allclose(br, w * bg, atol=1e-9)
    # an inlier (inside the quadratic zone) is untouched
    inl = np.array([0.5, -0.3, 0.2])
    fg2 = F.position_fix_factor(0, PositionFix(t=0.0, p_world=inl, cov=np.ones(3)))
    fr2 = F.position_fix_factor(0, PositionFix(t=0.0, p_world=inl, cov=np.ones(3), robust=True), huber_k=k)
    np.testing.assert_allclose(fr2.error(vals), fg2.error(vals), rtol=1e-12)


@pytest.mark.parametrize("h", [-400.0, 0.0, 12.5, 668.0, 3000.0, 9000.0])
def test_altitude_to_kpa_round_trips_through_gtsam(h):
    f = gtsam.BarometricFactor(X(0), Z(0), 101.0, gtsam.noiseModel.Isotropic.Sigma(1, 1.0))
    np.testing.assert_allclose(f.heightOut(altitude_to_kpa(h)), h, atol=1e-7)


def test_altitude_to_kpa_is_standard_atmosphere_like():
    # about 101.3 kPa at sea level and ~1.2 kPa less per 100 m near the ground
    assert altitude_to_kpa(0.0) == pytest.approx(101.325, abs=0.15)
    assert altitude_to_kpa(0.0) - altitude_to_kpa(100.0) == pytest.approx(1.2, abs=0.05)


def test_baro_factor_error_is_altitude_plus_bias_minus_measured():
    pose = _pose([0.1, 0.2, 0.3], [3.0, 4.0, 120.0])
    m = BaroAltitude(t=0.0, altitude=118.0, sigma=0.5)
    f = baro_factor(StateKeys(4), m)
    assert list(f.keys()) == [X(4), Z(4)]
    vals = gtsam.Values()
    vals.insert(X(4), pose)
    vals.insert(Z(4), 1.25)
    r = f.unwhitenedError(vals)
    np.testing.assert_allclose(r, [120.0 + 1.25 - 118.0], atol=1e-6)
    np.testing.assert_allclose(f.error(vals), 0.5 * (r[0] / 0.5) ** 2, rtol=1e-9)


def test_landmark_pose_factor_error_closed_form():
    prior = _pose([0.4, -0.3, 1.2], [10.0, 20.0, 30.0])
    cov = np.diag([1e-4, 1e-4, 4e-4, 0.25, 0.25, 1.0])
    f = F.landmark_pose_factor(1, LandmarkPoseFix(t=0.0, world_T_body=prior.matrix(), cov=cov))
    assert isinstance(f, gtsam.PriorFactorPose3)
    d = np.array([0.3, -0.7, 1.1])
    for offset, expect in [
        (gtsam.Pose3(gtsam.Rot3(), d), np.r_[0, 0, 0, d]),                     # pure body translation
        (gtsam.Pose3(gtsam.Rot3.Rz(0.2), np.zeros(3)), np.r_[0, 0, 0.2, 0, 0, 0]),  # pure yaw
    ]:
        vals = gtsam.Values()
        vals.insert(X(1), prior.compose(offset))
        r = f.unwhitenedError(vals)
        np.testing.assert_allclose(r, expect, atol=1e-9)
        np.testing.assert_allclose(f.error(vals), 0.5 * r @ np.linalg.solve(cov, r), rtol=1e-8)


def test_relative_pose_factor_error_closed_form():
    Ti = _pose([0.1, 0.2, -0.5], [1.0, 2.0, 3.0])
    meas = _pose([0.0, 0.0, 0.3], [2.0, 0.0, 0.1])
    d = np.array([0.05, -0.1, 0.2])
    Tj = Ti.compose(meas).compose(gtsam.Pose3(gtsam.Rot3(), d))
    f = F.relative_pose_factor(0, 1, RelativePose(t_from=0.0, t_to=0.2, from_T_to=meas.matrix(),
                                                  cov=np.eye(6) * 0.01))
    assert isinstance(f, gtsam.BetweenFactorPose3)
    vals = gtsam.Values()
    vals.insert(X(0), Ti)
    vals.insert(X(1), Tj)
    np.testing.assert_allclose(f.unwhitenedError(vals), np.r_[0, 0, 0, d], atol=1e-9)
    vals.update(X(1), Ti.compose(meas))
    np.testing.assert_allclose(f.unwhitenedError(vals), np.zeros(6), atol=1e-9)


def test_baro_bias_between_sigma_scales_with_sqrt_dt():
    for dt in (0.2, 0.8):
        f = BARO_BIAS.between_factor(0, 1, dt)
        assert list(f.keys()) == [Z(0), Z(1)]
        np.testing.assert_allclose(f.noiseModel().sigmas(), [0.05 * np.sqrt(dt)], rtol=1e-12)
    assert BARO_BIAS.between_factor(0, 1, 0.0).noiseModel().sigmas()[0] > 0  # never singular


def test_dispatch_and_key_dims():
    assert F.key_dim(X(3)) == 6 and F.key_dim(V(3)) == 3 and F.key_dim(B(3)) == 6 and F.key_dim(Z(3)) == 1
    fix = PositionFix(t=0.0, p_world=np.zeros(3), cov=np.ones(3))
    assert isinstance(F.unary_factor(0, fix), gtsam.GPSFactor)
    assert isinstance(F.unary_factor(0, BaroAltitude(t=0.0, altitude=1.0, sigma=1.0)), gtsam.BarometricFactor)
    with pytest.raises(TypeError):
        F.unary_factor(0, ImuSample(t=0.0, gyro=np.zeros(3), accel=np.zeros(3)))
    with pytest.raises(TypeError):
        F.binary_factor(0, 1, fix)


def test_prior_factors_mean_and_sigmas():
    T = _pose([0.0, 0.0, 0.5], [1.0, 2.0, 3.0])
    prior = F.StatePrior(world_T_body=T.matrix(), v_world=np.array([1.0, 0.0, 0.0]))
    g = F.prior_factors(0, prior, (BARO_BIAS,))
    assert g.size() == 4
    assert F.prior_factors(0, prior).size() == 3
    np.testing.assert_allclose(g.at(3).noiseModel().sigmas(), [BARO_BIAS.prior_sigma])
    vals = gtsam.Values()
    vals.insert(X(0), T)
    vals.insert(V(0), np.array([1.0, 0.0, 0.0]))
    vals.insert(B(0), gtsam.imuBias.ConstantBias())
    vals.insert(Z(0), 0.0)
    assert g.error(vals) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(g.at(0).noiseModel().sigmas(), np.r_[prior.sigma_rot, prior.sigma_pos])


# -- IMU preintegration parameters ----------------------------------------------------------

def _cov_getters(p):
    return {
        "gyro": p.getGyroscopeCovariance(),
        "accel": p.getAccelerometerCovariance(),
        "integration": p.getIntegrationCovariance(),
        "bias_acc": p.getBiasAccCovariance(),
        "bias_omega": p.getBiasOmegaCovariance(),
    }


@pytest.mark.parametrize("noise", [ImuNoise(), ImuNoise.zero(), ImuNoise(1e-3, 1e-4, 1e-2, 1e-3)])
def test_preintegration_params_sets_every_covariance(noise):
    cfg = F.ImuModelConfig(noise=noise, noise_inflation=2.0)
    p = F.preintegration_params(cfg)
    covs = _cov_getters(p)
    for name, c in covs.items():
        assert not np.allclose(c, np.eye(3)), f"{name} covariance left at GTSAM's identity default"
        assert np.all(np.linalg.eigvalsh(c) > 0), f"{name} covariance not positive definite"
    np.testing.assert_allclose(p.n_gravity, [0, 0, -F.GRAVITY])
    if noise.gyro_noise_density > 0:
        k = cfg.noise_inflation
        np.testing.assert_allclose(covs["gyro"], np.eye(3) * (k * noise.gyro_noise_density) ** 2)
        np.testing.assert_allclose(covs["accel"], np.eye(3) * (k * noise.accel_noise_density) ** 2)
        np.testing.assert_allclose(covs["bias_acc"], np.eye(3) * (k * noise.accel_random_walk) ** 2)
        np.testing.assert_allclose(covs["bias_omega"], np.eye(3) * (k * noise.gyro_random_walk) ** 2)
    np.testing.assert_allclose(covs["integration"], np.eye(3) * cfg.integration_sigma ** 2)


def test_preintegration_params_body_T_imu():
    T = _pose([0.0, 0.0, np.pi / 2], [0.1, 0.0, -0.05])
    p = F.preintegration_params(F.ImuModelConfig(body_T_imu=T.matrix()))
    assert p.getBodyPSensor().equals(T, 1e-12)


def _integrate(p, accel, gyro, T, dt=0.005, bias=None):
    pim = gtsam.PreintegratedCombinedMeasurements(p, bias or gtsam.imuBias.ConstantBias())
    for _ in range(int(round(T / dt))):
        pim.integrateMeasurement(np.asarray(accel, float), np.asarray(gyro, float), dt)
    return pim


def test_stationary_imu_predicts_no_motion():
    p = F.preintegration_params(F.ImuModelConfig())
    pim = _integrate(p, [0.0, 0.0, F.GRAVITY], [0.0, 0.0, 0.0], 2.0)
    start = gtsam.NavState(_pose([0.0, 0.0, 0.0], [5.0, 6.0, 7.0]), np.zeros(3))
    pred = pim.predict(start, gtsam.imuBias.ConstantBias())
    np.testing.assert_allclose(pred.pose().translation(), [5.0, 6.0, 7.0], atol=1e-9)
    np.testing.assert_allclose(pred.velocity(), np.zeros(3), atol=1e-9)
    np.testing.assert_allclose(pred.pose().rotation().matrix(), np.eye(3), atol=1e-12)
    # a wrong gravity sign would fall 2 g t^2 / 2: make sure the test can see that
    pim_wrong = _integrate(p, [0.0, 0.0, -F.GRAVITY], [0.0, 0.0, 0.0], 2.0)
    assert abs(pim_wrong.predict(start, gtsam.imuBias.ConstantBias()).pose().translation()[2] - 7.0) > 30


def test_constant_rate_and_level_acceleration_closed_form():
    p = F.preintegration_params(F.ImuModelConfig())
    w, a, T = 0.3, 1.5, 1.0
    pim = _integrate(p, [0.0, 0.0, F.GRAVITY], [0.0, 0.0, w], T)
    np.testing.assert_allclose(pim.deltaRij().matrix(), gtsam.Rot3.Rz(w * T).matrix(), atol=1e-9)
    pim = _integrate(p, [a, 0.0, F.GRAVITY], [0.0, 0.0, 0.0], T)
    pred = pim.predict(gtsam.NavState(gtsam.Pose3(), np.array([2.0, 0.0, 0.0])), gtsam.imuBias.ConstantBias())
    np.testing.assert_allclose(pred.velocity(), [2.0 + a * T, 0, 0], atol=1e-9)
    np.testing.assert_allclose(pred.pose().translation(), [2.0 * T + 0.5 * a * T**2, 0, 0], atol=1e-9)


def test_bias_random_walk_covariance_grows_linearly_with_interval():
    noise = ImuNoise()
    p = F.preintegration_params(F.ImuModelConfig(noise=noise))
    stat = ([0.0, 0.0, F.GRAVITY], [0.0, 0.0, 0.0])
    c1 = _integrate(p, *stat, 0.1).preintMeasCov()
    c4 = _integrate(p, *stat, 0.4).preintMeasCov()
    assert c1.shape == (15, 15)
    ba1, bg1 = c1[9:12, 9:12], c1[12:15, 12:15]
    ba4, bg4 = c4[9:12, 9:12], c4[12:15, 12:15]
    np.testing.assert_allclose(ba4, 4.0 * ba1, rtol=1e-9)
    np.testing.assert_allclose(bg4, 4.0 * bg1, rtol=1e-9)
    # and equals density^2 * interval (continuous-time random walk)
    np.testing.assert_allclose(ba1, np.eye(3) * noise.accel_random_walk**2 * 0.1, rtol=1e-9)
    np.testing.assert_allclose(bg1, np.eye(3) * noise.gyro_random_walk**2 * 0.1, rtol=1e-9)
