"""Simulated absolute position fixes (pure functions of truth + a generator).

The barometer's model lives with the barometer plug-in (:mod:`vgnav.sensors.baro`:
``BaroParams``, ``baro_altitude``, ``simulate_baro_noise``); they are re-exported here.

Fixes: true body position at capture times k / rate plus per-axis Gaussian noise
(``sigma_h`` on east/north, ``sigma_v`` on up); with probability
``outlier_rate`` a fix is instead displaced by ``outlier_magnitude`` metres in a
uniformly random 3-D direction. Each fix arrives ``delay_s`` after capture.
Captures inside an outage window, and fixes that would arrive after the end of
the flight, are dropped. Noise for every nominal capture is drawn before
dropping, so outages never change the other fixes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vgnav.errors import VgnavError
from vgnav.sensors.baro import BaroParams, baro_altitude, simulate_baro_noise

__all__ = ["BaroParams", "FixParams", "NOMINAL_SIGMA_NOISE_FREE", "baro_altitude",
           "fix_capture_mask", "simulate_baro_noise", "simulate_fix_noise"]

NOMINAL_SIGMA_NOISE_FREE = 0.01
"""Sigma [m] written for the exact fixes (and baro) of a ``--noise-free`` flight."""


@dataclass(frozen=True)
class FixParams:
    """Absolute position fix model.

    Attributes:
        rate_hz: capture rate [Hz].
        delay_s: capture -> arrival latency [s].
        sigma_h: east/north noise std [m]. sigma_v: up noise std [m].
        outlier_rate: probability that a fix is an outlier, in [0, 1].
        outlier_magnitude: displacement of an outlier [m].
        outages: ((start, duration), ...) windows [s from the flight start] with no
            captures (start <= t < start + duration).
    """

    rate_hz: float = 1.0
    delay_s: float = 0.485
    sigma_h: float = 3.0
    sigma_v: float = 5.0
    outlier_rate: float = 0.0
    outlier_magnitude: float = 50.0
    outages: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise VgnavError(f"fix rate must be a positive number of Hz, got {self.rate_hz}")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise VgnavError(f"fix delay must be >= 0 s, got {self.delay_s}")
        for name, value in (("sigma_h", self.sigma_h), ("sigma_v", self.sigma_v)):
            if not (math.isfinite(value) and value > 0.0):
                raise VgnavError(f"fix {name} must be positive [m], got {value}")
        if not (math.isfinite(self.outlier_rate) and 0.0 <= self.outlier_rate <= 1.0):
            raise VgnavError(f"fix outlier rate must be in [0, 1], got {self.outlier_rate}")
        if not (math.isfinite(self.outlier_magnitude) and self.outlier_magnitude >= 0.0):
            raise VgnavError(f"fix outlier magnitude must be >= 0 m, got {self.outlier_magnitude}")
        outages = tuple((float(s), float(d)) for s, d in self.outages)
        for start, dur in outages:
            if not (math.isfinite(start) and math.isfinite(dur) and start >= 0.0 and dur > 0.0):
                raise VgnavError(f"fix outage {start}:{dur} must have start >= 0 and "
                                 "duration > 0 [s]")
        object.__setattr__(self, "outages", outages)


def fix_capture_mask(offsets_ns: np.ndarray, duration_s: float, params: FixParams
                     ) -> np.ndarray:
    """Which nominal captures (offsets [ns from the start]) are kept.

    A capture is kept if it is outside every outage window and arrives no later
    than the flight end.
    """
    t = np.asarray(offsets_ns, dtype=np.int64) / 1e9
    keep = t + params.delay_s <= duration_s + 1e-9
    for start, dur in params.outages:
        keep &= ~((t >= start - 1e-9) & (t < start + dur - 1e-9))
    return keep


def simulate_fix_noise(n: int, params: FixParams, rng: np.random.Generator
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Fix errors for ``n`` nominal captures.

    Returns:
        ``(errors, outlier)``: (n, 3) errors [m] (Gaussian, or the outlier
        displacement) and the (n,) boolean outlier mask.
    """
    gauss = rng.standard_normal((n, 3)) * np.array([params.sigma_h, params.sigma_h,
                                                    params.sigma_v])
    u = rng.random(n)
    direction = rng.standard_normal((n, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    outlier = u < params.outlier_rate
    return np.where(outlier[:, None], params.outlier_magnitude * direction, gauss), outlier
