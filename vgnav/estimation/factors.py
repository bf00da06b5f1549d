"""The one place where measurements become GTSAM factors.

Every estimator (batch, iSAM2, fixed-lag, EKF-compatible filter) builds its
factors here, so all of them share one measurement model. C++ factors are
used wherever GTSAM has one; the two Python ``CustomFactor``s (world-frame
displacement and world-frame velocity on selected axes) have analytic
Jacobians tested against finite differences.

Keys (``gtsam.symbol_shorthand``): X(i) Pose3 world_T_body, V(i) world
velocity [m/s], B(i) IMU bias (accel, gyro); sensor plug-ins add nuisance
blocks with their own letters (:class:`vgnav.sensors.base.StateBlock`, e.g. the
barometer bias ``z``) and build their own factors in their modules.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from vgnav.estimation.measurements import (
    HeadingFix,
    LandmarkPoseFix,
    PositionFix,
    RelativePose,
    WorldDisplacement,
    WorldVelocity,
)
from vgnav.flight import ImuNoise
from vgnav.sensors.base import StateBlock, StateKeys

GRAVITY = 9.80665  # [m/s^2], world ENU: gravity is (0, 0, -GRAVITY)

#: Tangent dimension of each core key type (nuisance blocks carry their own ``dim``).
KEY_DIMS = {"x": 6, "v": 3, "b": 6}


def key_dim(key: int, blocks: tuple[StateBlock, ...] = ()) -> int:
    """Tangent dimension of a vgnav key (by its symbol character)."""
    c = chr(gtsam.Symbol(key).chr())
    if c in KEY_DIMS:
        return KEY_DIMS[c]
    for b in blocks:
        if b.letter == c:
            return b.dim
    from vgnav.sensors import known_blocks
    for b in known_blocks():
        if b.letter == c:
            return b.dim
    raise KeyError(f"unknown key type {c!r}")


@dataclass(frozen=True)
class ImuModelConfig:
    """IMU preintegration settings.

    Attributes:
        noise: continuous-time noise densities (from imu0/sensor.yaml).
        noise_inflation: multiplies every density (covers unmodelled errors).
        integration_sigma: velocity-integration noise [m/s/sqrt(Hz)] (GTSAM's integrationCovariance).
        body_T_imu: pose of the IMU in the body frame (4x4), None = identity.
    """

    noise: ImuNoise = ImuNoise()
    noise_inflation: float = 1.0
    integration_sigma: float = 1e-4
    body_T_imu: np.ndarray | None = None


def preintegration_params(cfg: ImuModelConfig) -> gtsam.PreintegrationCombinedParams:
    """GTSAM combined-preintegration parameters for an ENU (z-up) world.

    Every covariance is set explicitly (GTSAM's defaults are identity).
    Continuous-time densities are squared; GTSAM scales them by each
    integration step internally, and the bias random walk by each interval's
    length inside the CombinedImuFactor.
    """
    k = cfg.noise_inflation
    n = cfg.noise
    # A zero density (noise-free data) would make the factor singular: floor it.
    def var(x: float, floor: float) -> np.ndarray:
        return np.eye(3) * max(k * x, floor) ** 2

    p = gtsam.PreintegrationCombinedParams.MakeSharedU(GRAVITY)
    p.setGyroscopeCovariance(var(n.gyro_noise_density, 1e-6))
    p.setAccelerometerCovariance(var(n.accel_noise_density, 1e-5))
    p.setBiasOmegaCovariance(var(n.gyro_random_walk, 1e-7))
    p.setBiasAccCovariance(var(n.accel_random_walk, 1e-6))
    p.setIntegrationCovariance(np.eye(3) * cfg.integration_sigma ** 2)
    if cfg.body_T_imu is not None and not np.allclose(cfg.body_T_imu, np.eye(4)):
        p.setBodyPSensor(gtsam.Pose3(np.asarray(cfg.body_T_imu, dtype=float)))
    return p


def imu_factor(i: int, j: int, pim: gtsam.PreintegratedCombinedMeasurements) -> gtsam.CombinedImuFactor:
    """Combined IMU factor (motion + bias random walk) between states i and j."""
    return gtsam.CombinedImuFactor(X(i), V(i), X(j), V(j), B(i), B(j), pim)


def position_fix_factor(i: int, m: PositionFix, huber_k: float = 1.345) -> gtsam.NoiseModelFactor:
    """GPS-like factor on X(i); lever arm in the body frame if given; optional Huber kernel."""
    model: gtsam.noiseModel.Base = gtsam.noiseModel.Gaussian.Covariance(np.array(m.cov))
    if m.robust:
        model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), model)
    if m.lever_arm_body is not None:
        return gtsam.GPSFactorArm(X(i), np.array(m.p_world), np.array(m.lever_arm_body), model)
    return gtsam.GPSFactor(X(i), np.array(m.p_world), model)


def landmark_pose_factor(i: int, m: LandmarkPoseFix) -> gtsam.PriorFactorPose3:
    """Full-pose prior on X(i) from a landmark PnP/COPOSIT solve."""
    return gtsam.PriorFactorPose3(X(i), gtsam.Pose3(m.world_T_body), _model(m.cov, m.robust))


def relative_pose_factor(i: int, j: int, m: RelativePose) -> gtsam.BetweenFactorPose3:
    """Relative pose X(i)^-1 X(j) (visual odometry)."""
    return gtsam.BetweenFactorPose3(X(i), X(j), gtsam.Pose3(m.from_T_to), _model(m.cov, m.robust))


def _model(cov: np.ndarray, robust: bool, huber_k: float = 1.345) -> gtsam.noiseModel.Base:
    """Gaussian noise model, wrapped in a Huber kernel when ``robust``."""
    model = gtsam.noiseModel.Gaussian.Covariance(np.array(cov))
    if robust:
        model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), model)
    return model


# --- pure residual functions (frame-explicit) and their custom factors --------

def world_displacement_residual(world_T_i: gtsam.Pose3, world_T_j: gtsam.Pose3, axes: tuple[int, ...],
                                d_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r = (p_j - p_i)[axes] - d_world [m] and its Jacobians w.r.t. Pose3 tangents [rot, trans].

    With GTSAM's retraction T*Exp(xi), the position moves by R * xi_trans to
    first order and does not depend on xi_rot.
    """
    ax = list(axes)
    r = (world_T_j.translation() - world_T_i.translation())[ax] - d_world
    n = len(ax)
    Hi = np.zeros((n, 6))
    Hj = np.zeros((n, 6))
    Hi[:, 3:] = -world_T_i.rotation().matrix()[ax, :]
    Hj[:, 3:] = world_T_j.rotation().matrix()[ax, :]
    return r, Hi, Hj


def world_velocity_residual(v_world: np.ndarray, axes: tuple[int, ...],
                            measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """r = v[axes] - measured [m/s] and its Jacobian w.r.t. the velocity vector."""
    ax = list(axes)
    return np.asarray(v_world)[ax] - measured, np.eye(3)[ax, :]


def wrap_angle(a: float) -> float:
    """``a`` [rad] wrapped to (-pi, pi]."""
    return float(np.pi - np.mod(np.pi - a, 2.0 * np.pi))


def heading_residual(world_R_body: np.ndarray, yaw: float) -> tuple[float, np.ndarray]:
    """r = wrap(yaw(world_R_body) - yaw) [rad] and its Jacobian w.r.t. the Pose3 tangent [rot, trans].

    ``yaw(R) = atan2(R10, R00)``. With the right perturbation ``R Exp(w)`` the first
    column moves by ``R[:, 1] w_z - R[:, 2] w_y``, so
    ``d yaw = ((R10 R02 - R00 R12) w_y + (R00 R11 - R10 R01) w_z) / (R00^2 + R10^2)``;
    roll about the body x axis and translation do not change it. Singular only when
    the body x axis points straight up or down (no heading exists there).
    """
    R = np.asarray(world_R_body, float)
    den = R[0, 0] ** 2 + R[1, 0] ** 2
    r = wrap_angle(np.arctan2(R[1, 0], R[0, 0]) - yaw)
    H = np.zeros((1, 6))
    if den > 1e-12:
        H[0, 1] = (R[1, 0] * R[0, 2] - R[0, 0] * R[1, 2]) / den
        H[0, 2] = (R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]) / den
    return r, H


def heading_factor(i: int, m: HeadingFix, huber_k: float = 1.345) -> gtsam.CustomFactor:
    """Custom factor for :func:`heading_residual` on X(i) (Huber when ``m.robust``)."""
    yaw = float(m.yaw)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        r, J = heading_residual(values.atPose3(this.keys()[0]).rotation().matrix(), yaw)
        if H is not None:
            H[0] = J
        return np.array([r])

    return gtsam.CustomFactor(_model(np.array([[m.sigma ** 2]]), m.robust, huber_k), [X(i)], error)


def world_displacement_factor(i: int, j: int, m: WorldDisplacement) -> gtsam.CustomFactor:
    """Custom factor for :func:`world_displacement_residual`."""
    axes, d = m.axes, np.array(m.d_world)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        ki, kj = this.keys()
        r, Hi, Hj = world_displacement_residual(values.atPose3(ki), values.atPose3(kj), axes, d)
        if H is not None:
            H[0] = Hi
            H[1] = Hj
        return r

    model = gtsam.noiseModel.Gaussian.Covariance(np.array(m.cov))
    return gtsam.CustomFactor(model, [X(i), X(j)], error)


def world_velocity_factor(i: int, m: WorldVelocity) -> gtsam.CustomFactor:
    """Custom factor for :func:`world_velocity_residual` on V(i)."""
    axes, z = m.axes, np.array(m.v_world)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        r, J = world_velocity_residual(values.atVector(this.keys()[0]), axes, z)
        if H is not None:
            H[0] = J
        return r

    model = gtsam.noiseModel.Gaussian.Covariance(np.array(m.cov))
    return gtsam.CustomFactor(model, [V(i)], error)


def unary_factor(i: int, m) -> gtsam.NonlinearFactor:
    """Factor for a single-state measurement attached to state i (its own ``factor``)."""
    if hasattr(m, "t_from") or not callable(getattr(m, "factor", None)):
        raise TypeError(f"not a unary measurement: {type(m).__name__}")
    return m.factor(StateKeys(i))


def binary_factor(i: int, j: int, m) -> gtsam.NonlinearFactor:
    """Factor for a two-state measurement between states i (earlier) and j."""
    if not hasattr(m, "t_from") or not callable(getattr(m, "factor", None)):
        raise TypeError(f"not a binary measurement: {type(m).__name__}")
    return m.factor(StateKeys(i), StateKeys(j))


@dataclass(frozen=True)
class StatePrior:
    """Prior on the first state: mean and standard deviations.

    Attributes:
        world_T_body: 4x4 initial pose.
        v_world: initial velocity [m/s].
        sigma_rot: attitude sigma per axis [rad] (roll, pitch, yaw about body axes).
        sigma_pos: position sigma per axis [m].
        sigma_vel: velocity sigma [m/s].
        sigma_accel_bias, sigma_gyro_bias: initial bias sigmas [m/s^2], [rad/s].

    Nuisance blocks (the barometer bias, ...) take their priors from their
    :class:`~vgnav.sensors.base.StateBlock`; ``block_means`` (letter -> mean) replaces a
    block's prior mean (e.g. the barometer's offset measured at the start).
    """

    world_T_body: np.ndarray
    v_world: np.ndarray
    sigma_rot: tuple[float, float, float] = (0.05, 0.05, 0.3)
    sigma_pos: tuple[float, float, float] = (5.0, 5.0, 5.0)
    sigma_vel: float = 1.0
    sigma_accel_bias: float = 0.1
    sigma_gyro_bias: float = 0.01
    block_means: dict = field(default_factory=dict)


def prior_factors(i: int, prior: StatePrior, blocks: tuple[StateBlock, ...] = ()) -> gtsam.NonlinearFactorGraph:
    """Priors on X(i), V(i), B(i) and on each nuisance block at state i."""
    g = gtsam.NonlinearFactorGraph()
    sig = np.r_[prior.sigma_rot, prior.sigma_pos]
    g.add(gtsam.PriorFactorPose3(X(i), gtsam.Pose3(prior.world_T_body), gtsam.noiseModel.Diagonal.Sigmas(sig)))
    g.add(gtsam.PriorFactorVector(V(i), np.asarray(prior.v_world, float),
                                  gtsam.noiseModel.Isotropic.Sigma(3, prior.sigma_vel)))
    bsig = np.r_[[prior.sigma_accel_bias] * 3, [prior.sigma_gyro_bias] * 3]
    g.add(gtsam.PriorFactorConstantBias(B(i), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(bsig)))
    for b in blocks:
        g.add(b.prior_factor(i, mean=prior.block_means.get(b.letter)))
    return g
