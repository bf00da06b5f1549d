"""Effective IMU white-noise scale, estimated from the flight's own IMU samples.

The densities of ``imu0/sensor.yaml`` are a starting point: a real airframe adds
vibration, a consumer part is noisier than its datasheet. :func:`estimate_imu_noise`
measures the white noise the samples actually carry and returns the factor by which
each triad's density must be multiplied (``--imu-noise auto``; docs/estimation.md,
"IMU noise scale").

Method (Allan variance at the shortest cluster time, made robust to motion):

* per axis, the second difference ``d_k = x_(k+1) - 2 x_k + x_(k-1)`` of consecutive,
  equally spaced samples removes the motion signal up to its curvature (a rate or
  specific force that changes smoothly over 2 sample intervals contributes
  ``x'' dt^2``: ~1e-4 m/s^2 at 200 Hz for a jerk rate of 4 m/s^4, against a white
  noise of ~0.03 m/s^2 of an ADIS16448); for white noise of standard deviation
  ``sigma`` per sample, ``Var(d) = 6 sigma^2``;
* per block of ``block_s`` seconds, ``sigma = 1.4826 MAD(d) / sqrt(6)`` per axis (the
  MAD ignores a manoeuvre's few large differences) and the triad's
  ``sigma = sqrt(mean over the axes of sigma_axis^2)``;
* a density ``N`` sampled at ``rate`` gives ``sigma = N sqrt(rate)``: the block's scale
  is ``sigma / (N sqrt(rate))``; the flight's scale is the median over blocks (robust
  to blocks that are all manoeuvre), clamped to ``[min_scale, max_scale]``.

Why not residuals of the preintegrated IMU between fix-aided states: over the 0.5-1 s
between fixes the white noise moves the position by millimetres (ADIS16448: 2e-3
m/s^2/sqrt(Hz) gives ~1 mm in 1 s), under fixes of metres: such residuals see the
fixes and the biases, not the density. A still segment is not needed either: the
second difference works in flight, and a flight need not start still.

Limits: it measures white noise (and vibration, which preintegration must treat as
such) only, not scale-factor, misalignment or bias-instability errors; a log that is
low-pass filtered before logging shows less sample-to-sample noise than the density
it integrates with, which is why the scale is never taken below ``min_scale`` (1: the
file's values are a floor).

Causality: online modes apply :attr:`ImuNoiseEstimate.schedule`: the scale known at
time t is the median over the blocks that end at or before t (1 before the first
block ends); a factor starting at t integrates with it. Batch uses the whole flight's.
Only the white-noise densities are scaled; the bias random walks keep the file's values.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

import numpy as np

from vgnav.flight import ImuNoise

#: Robust sigma of a Gaussian from its median absolute deviation.
MAD_TO_SIGMA = 1.4826


class ImuNoiseMode(Enum):
    """Where the IMU white-noise densities come from."""

    AUTO = "auto"    # sensor.yaml scaled by the estimate of this module
    FIXED = "fixed"  # sensor.yaml as written


@dataclass(frozen=True)
class ImuNoiseConfig:
    """Options of the noise-scale estimate.

    Attributes:
        mode: AUTO (estimate and apply) or FIXED (the file's densities).
        block_s: block length of the per-block robust sigma [s].
        min_scale: smallest applied scale (1: never below the file's densities).
        max_scale: largest applied scale.
        schedule_step: the causal schedule gets a new entry when the scale changed by more
            than this fraction since its last entry.
        uniform_tol: a second difference is used only when its two intervals agree within
            this fraction (not across gaps or dropped samples).
    """

    mode: ImuNoiseMode = ImuNoiseMode.FIXED
    block_s: float = 1.0
    min_scale: float = 1.0
    max_scale: float = 100.0
    schedule_step: float = 0.1
    uniform_tol: float = 0.01

    def __post_init__(self) -> None:
        if not isinstance(self.mode, ImuNoiseMode):
            object.__setattr__(self, "mode", ImuNoiseMode(self.mode))
        for name in ("block_s", "min_scale", "max_scale", "schedule_step", "uniform_tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ImuNoiseConfig.{name} must be a positive number, got {v!r}")
        if self.max_scale < self.min_scale:
            raise ValueError("ImuNoiseConfig.max_scale must be >= min_scale")


@dataclass(frozen=True)
class ImuNoiseEstimate:
    """Result of :func:`estimate_imu_noise`.

    Attributes:
        mode: the mode it was made for.
        scale_gyro, scale_accel: applied scales of the whole flight (clamped) [-].
        raw_gyro, raw_accel: the measured scales before clamping (nan: no usable block) [-].
        blocks: number of blocks used.
        source: one line: how the scale was found.
        schedule: causal ((t_from [s], scale_gyro, scale_accel), ...), increasing t_from,
            first entry at -inf with scale 1: from t_from on, the scale known then.
    """

    mode: ImuNoiseMode
    scale_gyro: float
    scale_accel: float
    raw_gyro: float
    raw_accel: float
    blocks: int
    source: str
    schedule: tuple[tuple[float, float, float], ...] = ((-np.inf, 1.0, 1.0),)

    def scaled_noise(self, noise: ImuNoise) -> ImuNoise:
        """``noise`` with its white-noise densities multiplied by the whole-flight scales."""
        return scaled_noise(noise, self.scale_gyro, self.scale_accel)

    def to_dict(self) -> dict:
        """JSON-ready form (for metrics.json's ``imu_noise``)."""
        def num(x: float) -> float | None:
            return float(x) if np.isfinite(x) else None

        return {"mode": self.mode.value, "scale_gyro": self.scale_gyro, "scale_accel": self.scale_accel,
                "raw_gyro": num(self.raw_gyro), "raw_accel": num(self.raw_accel), "blocks": self.blocks,
                "source": self.source,
                "schedule": [[num(t), g, a] for t, g, a in self.schedule]}


def fixed_estimate() -> ImuNoiseEstimate:
    """The estimate of ``--imu-noise fixed``: scale 1, the file's densities."""
    return ImuNoiseEstimate(ImuNoiseMode.FIXED, 1.0, 1.0, float("nan"), float("nan"), 0,
                            "imu0/sensor.yaml as written (--imu-noise fixed)")


def scaled_noise(noise: ImuNoise, scale_gyro: float, scale_accel: float) -> ImuNoise:
    """``noise`` with the gyro / accel white-noise densities multiplied (random walks kept)."""
    return replace(noise, gyro_noise_density=noise.gyro_noise_density * scale_gyro,
                   accel_noise_density=noise.accel_noise_density * scale_accel)


def block_sigmas(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, block_s: float = 1.0,
                 uniform_tol: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per block of ``block_s`` seconds: end time, median sample interval and robust white-noise sigmas.

    Args:
        t: (N,) sample times [s], increasing. gyro: (N, 3) [rad/s]. accel: (N, 3) [m/s^2].

    Returns:
        (t_end (K,) [s], dt (K,) [s], sigma_gyro (K,) [rad/s], sigma_accel (K,) [m/s^2]) per
        sample, for the K blocks with at least 10 usable second differences.
    """
    t = np.asarray(t, float).reshape(-1)
    x = np.hstack([np.asarray(gyro, float).reshape(-1, 3), np.asarray(accel, float).reshape(-1, 3)])
    if t.size < 3:
        e = np.empty(0)
        return e, e, e, e
    dt = np.diff(t)
    ok = np.abs(dt[1:] - dt[:-1]) <= uniform_tol * np.maximum(dt[1:], dt[:-1])  # centred at sample k = 1..N-2
    d = x[2:] - 2.0 * x[1:-1] + x[:-2]
    tc = t[1:-1]
    blk = np.floor((tc - t[0]) / block_s).astype(np.int64)
    ends, dts, sg, sa = [], [], [], []
    for b in np.unique(blk):
        m = (blk == b) & ok
        if m.sum() < 10:
            continue
        db = d[m]
        mad = np.median(np.abs(db - np.median(db, axis=0)), axis=0)
        s = MAD_TO_SIGMA * mad / np.sqrt(6.0)
        ends.append(float(t[0] + (b + 1) * block_s))
        dts.append(float(np.median(dt[1:][m])))
        sg.append(float(np.sqrt(np.mean(s[:3] ** 2))))
        sa.append(float(np.sqrt(np.mean(s[3:] ** 2))))
    return np.array(ends), np.array(dts), np.array(sg), np.array(sa)


def estimate_imu_noise(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, noise: ImuNoise,
                       cfg: ImuNoiseConfig = ImuNoiseConfig(mode=ImuNoiseMode.AUTO)) -> ImuNoiseEstimate:
    """The effective white-noise scale of each triad (module docstring).

    Args:
        t, gyro, accel: the (cleaned) IMU samples: times [s], rates [rad/s], specific force [m/s^2].
        noise: the file's densities.
        cfg: options; FIXED returns :func:`fixed_estimate`.

    Returns:
        :class:`ImuNoiseEstimate` (scale 1 with ``blocks == 0`` when no block is usable, or a
        density of the file is zero).
    """
    if cfg.mode is ImuNoiseMode.FIXED:
        return fixed_estimate()
    t_end, dts, sg, sa = block_sigmas(t, gyro, accel, cfg.block_s, cfg.uniform_tol)
    ng, na = float(noise.gyro_noise_density), float(noise.accel_noise_density)
    if t_end.size == 0 or ng <= 0 or na <= 0:
        return ImuNoiseEstimate(cfg.mode, 1.0, 1.0, float("nan"), float("nan"), 0,
                                "no usable IMU block (or a zero density in sensor.yaml): the file's densities")
    root_rate = 1.0 / np.sqrt(dts)
    kg, ka = sg / (ng * root_rate), sa / (na * root_rate)  # per-block scales

    def clamp(x: float) -> float:
        return float(np.clip(x, cfg.min_scale, cfg.max_scale))

    schedule: list[tuple[float, float, float]] = [(-np.inf, 1.0, 1.0)]
    for k in range(t_end.size):  # causal: median over the blocks ended by t_end[k]
        g, a = clamp(np.median(kg[:k + 1])), clamp(np.median(ka[:k + 1]))
        _, g0, a0 = schedule[-1]
        if abs(g / g0 - 1.0) > cfg.schedule_step or abs(a / a0 - 1.0) > cfg.schedule_step:
            schedule.append((float(t_end[k]), g, a))
    raw_g, raw_a = float(np.median(kg)), float(np.median(ka))
    source = (f"Allan variance at the sample interval (robust second differences), median over "
              f"{t_end.size} block(s) of {cfg.block_s:g} s; applied scale clamped to "
              f"[{cfg.min_scale:g}, {cfg.max_scale:g}]")
    return ImuNoiseEstimate(cfg.mode, clamp(raw_g), clamp(raw_a), raw_g, raw_a, int(t_end.size), source,
                            tuple(schedule))


def scale_at(schedule: tuple[tuple[float, float, float], ...], t: float) -> tuple[int, float, float]:
    """(entry index, scale_gyro, scale_accel) of ``schedule`` in force at time ``t`` [s]."""
    k = 0
    for i, (t_from, _, _) in enumerate(schedule):
        if t_from <= t:
            k = i
        else:
            break
    return k, schedule[k][1], schedule[k][2]


def apply_imu_noise(cfg, stream) -> tuple:
    """``(cfg, estimate)``: the estimator config with the noise scale of ``cfg.imu_noise`` applied.

    Args:
        cfg: an :class:`~vgnav.estimation.config.EstimatorConfig`.
        stream: the :class:`~vgnav.estimation.driver.MeasurementStream` (its cleaned IMU).

    Returns:
        FIXED: ``cfg`` unchanged and :func:`fixed_estimate`. AUTO: batch gets the whole
        flight's scale in ``cfg.imu.noise``; an online mode keeps ``cfg.imu.noise`` and gets
        the causal schedule in ``cfg.timeline.noise_schedule``.
    """
    if cfg.imu_noise.mode is ImuNoiseMode.FIXED:
        return cfg, fixed_estimate()
    est = estimate_imu_noise(stream.imu_t, stream.imu_gyro, stream.imu_accel, cfg.imu.noise, cfg.imu_noise)
    if cfg.mode.online:
        return replace(cfg, timeline=replace(cfg.timeline, noise_schedule=est.schedule)), est
    return replace(cfg, imu=replace(cfg.imu, noise=est.scaled_noise(cfg.imu.noise))), est
