"""Simulated IMU: exact specific force and angular rate plus the EuRoC noise model.

Measurement model at sample k (body = IMU frame, FLU):

    gyro_k  = omega_B(t_k) + b_g,k + sigma_g / sqrt(dt) * n_k
    accel_k = f_B(t_k)     + b_a,k + sigma_a / sqrt(dt) * n_k
    b_{k+1} = b_k + rw * sqrt(dt) * n_k,     b_0 ~ N(0, turn_on_sigma^2 I)

with ``sigma`` the continuous-time noise densities and ``rw`` the bias random
walks of :class:`vgnav.flight.ImuNoise` (the values written to sensor.yaml),
``dt`` the sample period and ``n_k`` independent standard normals. The
biases at every sample go into the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgnav.flight import ImuNoise
from vgnav.sim.truth import TruthSample

__all__ = ["ImuSimParams", "ImuSimResult", "simulate_imu_measurements"]


@dataclass(frozen=True)
class ImuSimParams:
    """IMU simulation settings.

    Attributes:
        rate_hz: sample rate [Hz].
        noise: continuous-time white noise densities and bias random walks.
        accel_turn_on_sigma: per-axis std of the initial accelerometer bias [m/s^2].
        gyro_turn_on_sigma: per-axis std of the initial gyroscope bias [rad/s].
    """

    rate_hz: float = 200.0
    noise: ImuNoise = ImuNoise()
    accel_turn_on_sigma: float = 0.05
    gyro_turn_on_sigma: float = 0.002

    def __post_init__(self) -> None:
        if not self.rate_hz > 0.0:
            raise ValueError(f"IMU rate must be positive, got {self.rate_hz}")
        values = (self.noise.gyro_noise_density, self.noise.gyro_random_walk,
                  self.noise.accel_noise_density, self.noise.accel_random_walk,
                  self.accel_turn_on_sigma, self.gyro_turn_on_sigma)
        if not all(np.isfinite(v) and v >= 0.0 for v in values):
            raise ValueError("IMU noise parameters must be finite and >= 0")

    @staticmethod
    def perfect(rate_hz: float = 200.0) -> "ImuSimParams":
        """No noise, no biases."""
        return ImuSimParams(rate_hz=rate_hz, noise=ImuNoise.zero(),
                            accel_turn_on_sigma=0.0, gyro_turn_on_sigma=0.0)


@dataclass(frozen=True)
class ImuSimResult:
    """Noisy IMU samples and the biases that went into them (all (N, 3), body frame).

    Attributes:
        gyro: [rad/s]. accel: [m/s^2]. b_g: gyro bias [rad/s]. b_a: accel bias [m/s^2].
    """

    gyro: np.ndarray
    accel: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray


def _random_walk(rng: np.random.Generator, n: int, b0: np.ndarray, step_sigma: float
                 ) -> np.ndarray:
    """(n, 3) bias sequence starting at ``b0`` with N(0, step_sigma^2) increments."""
    steps = rng.standard_normal((n - 1, 3)) * step_sigma
    out = np.empty((n, 3))
    out[0] = b0
    np.cumsum(steps, axis=0, out=out[1:])
    out[1:] += b0
    return out


def simulate_imu_measurements(truth: TruthSample, params: ImuSimParams,
                              rng: np.random.Generator) -> ImuSimResult:
    """Add biases and white noise to the exact IMU signals of ``truth``.

    The draws happen in a fixed order (turn-on biases, gyro white noise, gyro bias
    walk, accel white noise, accel bias walk), so a given generator state always
    gives the same streams. Nothing is drawn for a parameter that is zero.

    Args:
        truth: the true state at the IMU sample times (uniform, period 1 / rate).
        params: noise settings.
        rng: the IMU's own generator.
    """
    n = len(truth)
    dt = 1.0 / params.rate_hz
    noise = params.noise

    def draw(sigma: float, shape: tuple[int, ...]) -> np.ndarray:
        return rng.standard_normal(shape) * sigma if sigma > 0.0 else np.zeros(shape)

    b_g0 = draw(params.gyro_turn_on_sigma, (3,))
    b_a0 = draw(params.accel_turn_on_sigma, (3,))
    w_g = draw(noise.gyro_noise_density / np.sqrt(dt), (n, 3))
    b_g = (_random_walk(rng, n, b_g0, noise.gyro_random_walk * np.sqrt(dt))
           if noise.gyro_random_walk > 0.0 else np.tile(b_g0, (n, 1)))
    w_a = draw(noise.accel_noise_density / np.sqrt(dt), (n, 3))
    b_a = (_random_walk(rng, n, b_a0, noise.accel_random_walk * np.sqrt(dt))
           if noise.accel_random_walk > 0.0 else np.tile(b_a0, (n, 1)))
    return ImuSimResult(gyro=truth.omega_B + b_g + w_g,
                        accel=truth.specific_force_B + b_a + w_a,
                        b_g=b_g, b_a=b_a)
