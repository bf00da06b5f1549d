"""A simulated heading aid (magnetometer compass) for the SatLoc KF baseline's INS.

SatLoc-Fusion takes attitude from the UAV's flight controller, whose heading is
held by a magnetometer. vgnav's stand-in for that INS (a filter over IMU,
barometer and the fixes before the denial) has no magnetometer, so its heading
drifts with the gyro bias and the baseline's layers turn image motion the wrong
way — a weakness of the stand-in, not of the paper's design. On simulated flights
:func:`compass_fixes` gives that INS what a compass would: absolute yaw
measurements from the ground truth with a constant per-flight bias (residual hard
iron, declination error) and white noise, as
:class:`~vgnav.estimation.measurements.HeadingFix` measurements
(:func:`vgnav.pipelines.satloc.heading_fix`). Only the baseline's INS gets them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vgnav.errors import VgnavError
from vgnav.estimation.measurements import HeadingFix
from vgnav.pipelines.satloc import heading_fix
from vgnav.trajectory import Trajectory

__all__ = ["CompassConfig", "compass_fixes"]


@dataclass(frozen=True)
class CompassConfig:
    """The simulated compass.

    Attributes:
        rate_hz: measurement rate [Hz].
        sigma_deg: white heading noise per measurement [deg].
        bias_sigma_deg: standard deviation of the constant per-flight heading bias [deg].
    """

    rate_hz: float = 1.0
    sigma_deg: float = 1.0
    bias_sigma_deg: float = 2.0

    def __post_init__(self) -> None:
        for name in ("rate_hz", "sigma_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise VgnavError(f"compass: {name} must be positive, got {v}")
        if not (math.isfinite(self.bias_sigma_deg) and self.bias_sigma_deg >= 0):
            raise VgnavError(f"compass: bias_sigma_deg must be >= 0, got {self.bias_sigma_deg}")


def compass_fixes(gt: Trajectory, t_from: float, t_to: float, cfg: CompassConfig,
                  rng: np.random.Generator) -> tuple[HeadingFix, ...]:
    """Compass headings at ``cfg.rate_hz`` over [t_from, t_to] from the ground truth.

    Each is the true body pose with its heading moved by ``bias + noise`` (bias drawn
    once, N(0, bias_sigma_deg); noise N(0, sigma_deg) per measurement), stated with
    sigma ``sqrt(sigma_deg^2 + bias_sigma_deg^2)`` about world up and uninformative
    otherwise (1 rad about the horizontal axes, 1e5 m in translation: the truth's
    other components carry no usable information). Times on the estimator clock [s].
    """
    lo, hi = max(float(t_from), float(gt.t[0])), min(float(t_to), float(gt.t[-1]))
    if not hi > lo:
        return ()
    ts = np.arange(lo, hi, 1.0 / cfg.rate_hz)
    g = gt.interpolate(ts)
    R = g.rotations.as_matrix()
    bias = rng.normal(0.0, cfg.bias_sigma_deg) if cfg.bias_sigma_deg > 0 else 0.0
    noise = bias + rng.normal(0.0, cfg.sigma_deg, ts.size)
    sigma = math.hypot(cfg.sigma_deg, cfg.bias_sigma_deg)
    out = []
    for t, Rk, pk, nk in zip(ts, R, g.p, noise):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = Rk, pk
        out.append(heading_fix(float(t), T, -float(nk), sigma, robust=True))
    return tuple(out)
