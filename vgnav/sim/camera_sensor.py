"""The simulated camera's sensor model: exposure gains, vignetting, noise and quantisation.

Moved out of :mod:`vgnav.sim.camera_sim` (which renders the frames through
:func:`apply_sensor` and re-exports :func:`exposure_gains`, :func:`apply_sensor` and
:func:`frame_rng`). Pure functions of the settings in
:class:`~vgnav.sim.camera_sim.CameraSimConfig`; all intensities in digital numbers
(DN, 0..255):

* :func:`exposure_gains`: per-frame gain, a slow Ornstein-Uhlenbeck drift of log-gain
  (stationary std ``exposure_jitter``, time constant ``exposure_tau_s`` [s]) plus
  auto-exposure steps (rate ``exposure_step_rate_hz`` [1/s], log-size
  ~ N(0, ``exposure_step``)), discretised exactly;
* :func:`apply_sensor`: BGR -> gray (unless ``color``), times the gain, times the
  vignetting ``1 - vignetting * (r / r_corner)^2`` (r [px] from the principal point),
  plus Gaussian noise of variance ``noise_sigma^2 + shot_noise * signal``, rounded and
  clipped to uint8;
* :func:`frame_rng`: the generator of frame i,
  ``default_rng(SeedSequence([seed, CAMERA_SENSOR_ID, i]))``.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from vgnav.sim.simulate import CAMERA_SENSOR_ID
from vgnav.vision.camera import PinholeCamera

if TYPE_CHECKING:  # camera_sim imports this module
    from vgnav.sim.camera_sim import CameraSimConfig

__all__ = ["apply_sensor", "exposure_gains", "frame_rng"]


def exposure_gains(n: int, rate_hz: float, cfg: CameraSimConfig, rng: np.random.Generator) -> np.ndarray:
    """Exposure gain of each of ``n`` frames (log-gain OU drift + steps, exact discretisation)."""
    dt = 1.0 / rate_hz
    phi = math.exp(-dt / cfg.exposure_tau_s)
    drive = cfg.exposure_jitter * math.sqrt(1.0 - phi * phi) * rng.standard_normal(n)
    steps = (rng.random(n) < cfg.exposure_step_rate_hz * dt) * cfg.exposure_step * rng.standard_normal(n)
    x = np.empty(n)
    state = cfg.exposure_jitter * rng.standard_normal()
    for i in range(n):   # steps are added to the state, which then relaxes back (auto exposure)
        state = phi * state + drive[i] + steps[i]
        x[i] = state
    return np.exp(np.clip(x, -1.0, 1.0))


@functools.lru_cache(maxsize=4)
def _vignette(camera: PinholeCamera, strength: float) -> np.ndarray:
    u = (np.arange(camera.width, dtype=np.float32) - camera.cx)[None, :]
    v = (np.arange(camera.height, dtype=np.float32) - camera.cy)[:, None]
    r2_corner = max((cx * cx + cy * cy) for cx in (camera.cx, camera.width - 1 - camera.cx)
                    for cy in (camera.cy, camera.height - 1 - camera.cy))
    out = 1.0 - np.float32(strength) * (u * u + v * v) / np.float32(max(r2_corner, 1.0))
    out.flags.writeable = False
    return out


def apply_sensor(bgr: np.ndarray, gain: float, cfg: CameraSimConfig, rng: np.random.Generator,
                 camera: PinholeCamera) -> np.ndarray:
    """Exposure, vignetting, noise and quantisation: (h, w) uint8 gray, or (h, w, 3) BGR if ``cfg.color``."""
    img = bgr if cfg.color else cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    x = img.astype(np.float32)
    scale = np.float32(gain) * _vignette(camera, cfg.vignetting)
    x *= scale if x.ndim == 2 else scale[..., None]
    if cfg.noise_sigma > 0 or cfg.shot_noise > 0:
        var = np.float32(cfg.noise_sigma ** 2) + np.float32(cfg.shot_noise) * np.maximum(x, 0)
        x += np.sqrt(var) * rng.standard_normal(x.shape, dtype=np.float32)
    np.clip(x, 0, 255, out=x)
    return np.rint(x).astype(np.uint8)


def frame_rng(seed: int, i: int) -> np.random.Generator:
    """Generator of frame ``i``: ``default_rng(SeedSequence([seed, CAMERA_SENSOR_ID, i]))``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), CAMERA_SENSOR_ID, int(i)]))
