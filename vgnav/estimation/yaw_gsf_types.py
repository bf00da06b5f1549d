"""Configuration, output state and small rotation helpers of the yaw Gaussian-sum filter.

See :mod:`vgnav.estimation.yaw_gsf` for the filter and docs/yaw-alignment.md for the
method. Conventions: world ENU, body FLU, yaw about world up counter-clockwise from
east (0 = body x east), SI units, float seconds; rotations are 3x3 ``world_R_body``
matrices (no quaternions here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GRAVITY", "GsfState", "YawGsfConfig", "exp_so3", "rz", "skew", "wrap", "yaw_of"]

GRAVITY = 9.80665
"""Standard gravity [m/s^2]."""

TWO_PI = 2.0 * math.pi


def yaw_of(world_R_body: np.ndarray) -> float:
    """Yaw [rad] of a world_R_body: ``atan2(R[1, 0], R[0, 0])`` (CCW from east)."""
    return float(math.atan2(world_R_body[1, 0], world_R_body[0, 0]))


def wrap(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % TWO_PI - math.pi


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def exp_so3(phi) -> np.ndarray:
    """Rodrigues: rotation matrix of the rotation vector ``phi`` [rad]."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return np.array([[1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
                     [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
                     [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)]])


@dataclass(frozen=True)
class YawGsfConfig:
    """Options of the yaw Gaussian-sum filter.

    Attributes:
        n_models: number of yaw hypotheses, spread evenly over 360 deg (the first at
            -180 deg + half the spacing, as EKF-GSF does); each starts with a yaw sigma
            of half the spacing.
        accel_noise: white horizontal acceleration error [m/s^2/sqrt(Hz)] (velocity
            random walk: vibration, accelerometer noise, unmodelled errors).
        tilt_sigma0: initial sigma of the tilt error ``b`` [m/s^2] (= g x tilt: how well
            the caller's roll/pitch levels the specific force at the start).
        tilt_walk: random walk of ``b`` [m/s^3/sqrt(Hz)] beyond what the gyro bias explains.
        accel_bias_sigma: initial sigma of the horizontal accelerometer bias [m/s^2].
        accel_bias_walk: its random walk [m/s^3/sqrt(Hz)].
        gyro_bias_sigma: initial sigma of the gyro bias residual ``eps`` per axis [rad/s]
            (the bias left after ``gyro_bias0``; vgnav's initialiser assumes 0.003).
        gyro_bias_walk: random walk of ``eps`` [rad/s^2/sqrt(Hz)].
        yaw_noise: random walk of each model's yaw [rad/sqrt(s)] (gyro noise, scale errors).
        vertical_accel_noise: white vertical acceleration error of the shared vertical
            channel [m/s^2/sqrt(Hz)].
        sigma_v0: initial velocity sigma per axis [m/s] when the caller gives none.
        still_window: the level-frame specific force is averaged over windows of this
            length [s] for the "no acceleration" pseudo-measurement.
        still_gate: the pseudo-measurement is applied when the mixture's estimate of the
            window's horizontal acceleration is within this many sigmas of zero (sigma:
            ``still_sigma`` and the uncertainty of the error states).
        still_sigma: its sigma [m/s^2] (how far from zero the acceleration of a window
            that passes the gate may be: hover wobble, gentle turns).
        still_max_rate: ... and only when the RMS body rate over the window is below this
            [rad/s]: a turn at constant speed is an acceleration that a wrong tilt estimate
            can hide from the gate, and it turns the body (unless the vehicle crabs).
        feedback_interval: the mixture's tilt and biases are moved into the attitude and
            the bias corrections this often [s] (0: never).
        cov_interval: the covariances are propagated over steps of about this length [s]
            (the means follow every IMU sample; the Jacobians use the step's mean
            acceleration): the cost then hardly depends on the IMU rate.
        fix_sigma_scale: factor on every fix sigma (robustness against optimistic fixes).
        min_fix_sigma: floor of a fix sigma [m].
        innovation_clip: a model's state correction is scaled down so its innovation
            counts at most this many sigmas (EKF-GSF: 5); its weight uses the full
            innovation.
        min_weight: floor of a normalised model weight (a model can recover).
        max_delay: how far back a late fix can be applied [s] (IMU steps kept for replay).
        converged_deg: default threshold of :meth:`YawGsf.converged` [deg].
    """

    n_models: int = 8
    accel_noise: float = 0.05
    tilt_sigma0: float = 0.1
    tilt_walk: float = 0.002
    accel_bias_sigma: float = 0.1
    accel_bias_walk: float = 0.003
    gyro_bias_sigma: float = 0.003
    gyro_bias_walk: float = 2e-5
    yaw_noise: float = 0.002
    vertical_accel_noise: float = 0.5
    sigma_v0: float = 3.0
    still_window: float = 0.5
    still_gate: float = 2.0
    still_sigma: float = 0.03
    still_max_rate: float = 0.05
    feedback_interval: float = 1.0
    cov_interval: float = 0.05
    fix_sigma_scale: float = 1.0
    min_fix_sigma: float = 0.3
    innovation_clip: float = 5.0
    min_weight: float = 1e-5
    max_delay: float = 3.0
    converged_deg: float = 5.0

    def __post_init__(self) -> None:
        if not (isinstance(self.n_models, int) and 3 <= self.n_models <= 64):
            raise ValueError(f"n_models must be an int in [3, 64], got {self.n_models}")
        positive = ("accel_noise", "tilt_sigma0", "accel_bias_sigma", "gyro_bias_sigma", "yaw_noise",
                    "vertical_accel_noise", "sigma_v0", "still_window", "still_sigma", "still_max_rate",
                    "cov_interval",
                    "fix_sigma_scale", "min_fix_sigma", "innovation_clip", "converged_deg")
        nonneg = ("tilt_walk", "accel_bias_walk", "gyro_bias_walk", "still_gate", "feedback_interval",
                  "max_delay")
        for k in positive + nonneg:
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 if k in positive else v >= 0)):
                raise ValueError(f"{k} must be finite and {'>' if k in positive else '>='} 0, got {v}")
        if not 0.0 < self.min_weight < 1.0 / self.n_models:
            raise ValueError(f"min_weight must lie in (0, 1/n_models), got {self.min_weight}")


@dataclass(frozen=True)
class GsfState:
    """The mixture's estimate at time ``t``.

    Attributes:
        t: time [s].
        p_world: (3,) position, ENU [m] (horizontal from the mixture, up from the shared channel).
        v_world: (3,) velocity [m/s].
        cov_p: (3, 3) position covariance [m^2] (horizontal part includes the hypotheses' spread).
        cov_v: (3, 3) velocity covariance [(m/s)^2].
        yaw: mixture yaw [rad] (circular mean), CCW from east.
        yaw_sigma: its sigma [rad] (models' variances plus their spread).
        world_R_body: (3, 3) attitude: the levelled attitude turned to the mixture yaw.
        gyro_bias: (3,) the mixture's gyro bias estimate [rad/s].
        accel_bias: (3,) its accelerometer bias estimate [m/s^2] (z is not estimated: 0).
        weights: (M,) model weights (sum 1).
        yaws: (M,) each model's yaw [rad].
        yaw_sigmas: (M,) each model's own yaw sigma [rad].
    """

    t: float
    p_world: np.ndarray
    v_world: np.ndarray
    cov_p: np.ndarray
    cov_v: np.ndarray
    yaw: float
    yaw_sigma: float
    world_R_body: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    weights: np.ndarray
    yaws: np.ndarray
    yaw_sigmas: np.ndarray
