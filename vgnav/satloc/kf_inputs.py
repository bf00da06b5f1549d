"""Inputs, options and noise models of the SatLoc-Fusion baseline filter (:mod:`vgnav.satloc.kf`).

The velocity inputs of Layers 2/3 (:class:`VelocityInput`, and
:func:`velocity_from_displacement` for VO displacements) and the Layer 1 absolute
fixes (:class:`AbsoluteInput`) with their validation, the enums selecting the
source layer, the fusion mode and the delay handling, the filter options
(:class:`SatlocKfConfig`), and the confidence models the filter applies to them:
the fused velocity of one step (:func:`fuse_velocities`) and a fix's measurement
covariance (:func:`absolute_noise`). Formulas: see the :mod:`vgnav.satloc.kf`
module docstring and docs/satloc-kf.md.

Frames and units: horizontal world ENU, vectors ``[E, N]``; positions [m],
velocities [m/s], covariances [m^2] / variances [m^2/s^2]; times float seconds;
confidences in [0, 1]. Invalid inputs raise ``ValueError``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

__all__ = [
    "AbsoluteInput",
    "DelayHandling",
    "FusionMode",
    "Layer",
    "SatlocKfConfig",
    "VelocityInput",
    "absolute_noise",
    "fuse_velocities",
    "velocity_from_displacement",
]


class Layer(Enum):
    """Source of a velocity input."""

    VO = "vo"  # Layer 2: homography VO displacement divided by its interval
    FLOW = "flow"  # Layer 3: optical-flow velocity


class FusionMode(Enum):
    """How confidences enter the filter."""

    ADAPTIVE = "adaptive"  # the paper: confidence-weighted velocities, confidence-derived R
    STATIC = "static"  # ablation "static fusion": equal weights, fixed sigmas and R


class DelayHandling(Enum):
    """How a fix captured at ``t`` and delivered at ``arrival`` is applied."""

    AT_ARRIVAL = "at_arrival"  # the paper: update the state at arrival time with the old fix
    REPLAY = "replay"  # rewind to the capture time and re-propagate the later inputs


def _finite(x: float, name: str) -> float:
    v = float(x)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {x!r}")
    return v


def _unit(x: float, name: str) -> float:
    v = _finite(x, name)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {x!r}")
    return v


def _vec2(x: np.ndarray, name: str) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 2 finite numbers [E, N], got {x!r}")
    a.setflags(write=False)
    return a


def _cov2(c: np.ndarray, name: str) -> np.ndarray:
    m = np.array(c, dtype=float)
    if m.shape == (2,):
        m = np.diag(m)
    if m.shape != (2, 2) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite 2x2 covariance [m^2] (or its (2,) diagonal)")
    if abs(m[0, 1] - m[1, 0]) > 1e-9 * max(1.0, float(np.abs(m).max())):
        raise ValueError(f"{name} must be symmetric")
    m = 0.5 * (m + m.T)
    if np.linalg.eigvalsh(m).min() <= 0.0:
        raise ValueError(f"{name} must be positive definite")
    m.setflags(write=False)
    return m


@dataclass(frozen=True)
class VelocityInput:
    """A horizontal velocity from Layer 2 or Layer 3.

    Attributes:
        t: time the velocity ends at (the later frame's capture time) [s].
        v_en: average velocity [E, N] in world ENU over the interval ending at ``t`` [m/s].
        confidence: the layer's confidence in [0, 1].
        source: ``Layer.VO`` or ``Layer.FLOW``.
        dt: length of the interval the velocity averages over [s] (None: since the
            previous velocity step, at most ``SatlocKfConfig.max_velocity_interval``).
    """

    t: float
    v_en: np.ndarray
    confidence: float
    source: Layer
    dt: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _finite(self.t, "VelocityInput.t"))
        object.__setattr__(self, "v_en", _vec2(self.v_en, "VelocityInput.v_en"))
        object.__setattr__(self, "confidence", _unit(self.confidence, "VelocityInput.confidence"))
        if not isinstance(self.source, Layer):
            raise ValueError(f"VelocityInput.source must be a Layer, got {self.source!r}")
        if self.dt is not None:
            dt = _finite(self.dt, "VelocityInput.dt")
            if dt <= 0.0:
                raise ValueError(f"VelocityInput.dt must be > 0, got {self.dt!r}")
            object.__setattr__(self, "dt", dt)


def velocity_from_displacement(t_from: float, t_to: float, d_en: np.ndarray, confidence: float) -> VelocityInput:
    """Layer 2 displacement -> velocity input (the paper's ``v = d / dt``).

    Args:
        t_from, t_to: capture times of the two frames [s], ``t_from < t_to``.
        d_en: displacement [E, N] in world ENU between the frames [m].
        confidence: Layer 2 confidence in [0, 1].

    Returns:
        A ``VelocityInput`` at ``t_to`` with ``dt = t_to - t_from`` and source ``Layer.VO``.
    """
    dt = _finite(t_to, "t_to") - _finite(t_from, "t_from")
    if dt <= 0.0:
        raise ValueError(f"velocity_from_displacement needs t_from < t_to, got {t_from} and {t_to}")
    return VelocityInput(t=t_to, v_en=_vec2(d_en, "d_en") / dt, confidence=confidence, source=Layer.VO, dt=dt)


@dataclass(frozen=True)
class AbsoluteInput:
    """A Layer 1 absolute horizontal position fix.

    Attributes:
        t: capture time of the image the fix was computed from [s].
        arrival: time the fix reaches the filter [s], ``>= t`` (the paper: ~0.485 s later).
        p_en: measured position [E, N] in world ENU [m].
        cov: 2x2 covariance [m^2] given by Layer 1 (a (2,) vector means diagonal), or
            None to derive it from ``confidence`` (``sigma_abs^2 / confidence``).
        confidence: Layer 1 confidence in [0, 1] (thresholded in every mode).
    """

    t: float
    arrival: float
    p_en: np.ndarray
    cov: np.ndarray | None = None
    confidence: float = 1.0

    def __post_init__(self) -> None:
        t = _finite(self.t, "AbsoluteInput.t")
        arrival = _finite(self.arrival, "AbsoluteInput.arrival")
        if arrival < t:
            raise ValueError(f"AbsoluteInput.arrival {arrival} precedes its capture time {t}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "arrival", arrival)
        object.__setattr__(self, "p_en", _vec2(self.p_en, "AbsoluteInput.p_en"))
        if self.cov is not None:
            object.__setattr__(self, "cov", _cov2(self.cov, "AbsoluteInput.cov"))
        object.__setattr__(self, "confidence", _unit(self.confidence, "AbsoluteInput.confidence"))


@dataclass(frozen=True)
class SatlocKfConfig:
    """Options of the SatLoc baseline filter (defaults: the paper's choices where it gives them).

    Attributes:
        fusion: ``ADAPTIVE`` (paper) or ``STATIC`` (ablation: ignore confidences).
        delay: ``AT_ARRIVAL`` (paper) or ``REPLAY`` (re-propagate from the capture time).
        vo_min_confidence, flow_min_confidence, abs_min_confidence: a source is used
            iff its confidence is strictly above this, in [0, 1).
        vo_sigma_v, flow_sigma_v: velocity sigma per axis at confidence 1 [m/s].
        abs_sigma: Layer 1 position sigma per axis at confidence 1 [m] (used when a fix has no cov).
        q_pos: white position process noise [m^2/s] (model error on top of the velocity noise).
        initial_velocity_sigma: sigma of the zero velocity assumed before the first usable step [m/s].
        max_coast: coasting time after the last usable velocity step beyond which the
            velocity uncertainty grows [s] (``math.inf``: never).
        coast_accel_psd: acceleration PSD of that velocity random walk [m^2/s^3].
        max_velocity_interval: longest interval a velocity input without ``dt`` is applied over [s].
        step_tolerance: VO and flow inputs within this of each other form one step [s].
        gate_probability: chi^2 (2 dof) gate on the fix innovation, e.g. 0.999; None disables it.
        replay_window: how long REPLAY keeps its history [s]; older fixes are applied at arrival.
    """

    fusion: FusionMode = FusionMode.ADAPTIVE
    delay: DelayHandling = DelayHandling.AT_ARRIVAL
    vo_min_confidence: float = 0.2
    flow_min_confidence: float = 0.2
    abs_min_confidence: float = 0.0
    vo_sigma_v: float = 0.5
    flow_sigma_v: float = 0.5
    abs_sigma: float = 5.0
    q_pos: float = 0.05
    initial_velocity_sigma: float = 5.0
    max_coast: float = 2.0
    coast_accel_psd: float = 0.5
    max_velocity_interval: float = 0.5
    step_tolerance: float = 1e-3
    gate_probability: float | None = 0.999
    replay_window: float = 2.0

    def __post_init__(self) -> None:
        if not isinstance(self.fusion, FusionMode):
            raise ValueError(f"fusion must be a FusionMode, got {self.fusion!r}")
        if not isinstance(self.delay, DelayHandling):
            raise ValueError(f"delay must be a DelayHandling, got {self.delay!r}")
        for name in ("vo_min_confidence", "flow_min_confidence", "abs_min_confidence"):
            v = _finite(getattr(self, name), name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"{name} must lie in [0, 1), got {v!r}")
        for name in ("vo_sigma_v", "flow_sigma_v", "abs_sigma"):
            if not _finite(getattr(self, name), name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        for name in ("q_pos", "initial_velocity_sigma", "coast_accel_psd", "step_tolerance"):
            if not _finite(getattr(self, name), name) >= 0.0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("max_velocity_interval", "replay_window"):
            if not _finite(getattr(self, name), name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        if math.isnan(self.max_coast) or self.max_coast < 0.0:
            raise ValueError(f"max_coast must be >= 0 (math.inf allowed), got {self.max_coast!r}")
        if self.gate_probability is not None and not 0.0 < _finite(self.gate_probability, "gate_probability") < 1.0:
            raise ValueError(f"gate_probability must lie in (0, 1) or be None, got {self.gate_probability!r}")

    @property
    def gate_threshold(self) -> float:
        """chi^2 threshold for 2 dof: ``-2 ln(1 - p)`` (inf when gating is off)."""
        if self.gate_probability is None:
            return math.inf
        return -2.0 * math.log1p(-self.gate_probability)



def _usable(m: VelocityInput, cfg: SatlocKfConfig) -> bool:
    thr = cfg.vo_min_confidence if m.source is Layer.VO else cfg.flow_min_confidence
    return m.confidence > thr


def fuse_velocities(inputs: Sequence[VelocityInput], cfg: SatlocKfConfig) -> tuple[np.ndarray, float] | None:
    """The paper's fused velocity of one step.

    Args:
        inputs: the VO and/or flow inputs of one step (at most one per source is expected).
        cfg: thresholds, base sigmas and fusion mode.

    Returns:
        ``(v_en, var)`` -- fused velocity [m/s] and its per-axis variance [m^2/s^2] -- or
        None when no input is above its threshold. ADAPTIVE: weights ``c_i / sum c``,
        variance ``sum w_i^2 sigma_i^2 / c_i``. STATIC: weights ``1 / n``, variance
        ``sum sigma_i^2 / n^2``.
    """
    used = [m for m in inputs if _usable(m, cfg)]
    if not used:
        return None
    sig2 = np.array([(cfg.vo_sigma_v if m.source is Layer.VO else cfg.flow_sigma_v) ** 2 for m in used])
    v = np.stack([m.v_en for m in used])
    if cfg.fusion is FusionMode.STATIC:
        w = np.full(len(used), 1.0 / len(used))
        var_i = sig2
    else:
        c = np.array([m.confidence for m in used])
        w = c / c.sum()
        var_i = sig2 / c
    return w @ v, float(np.sum(w**2 * var_i))


def absolute_noise(m: AbsoluteInput, cfg: SatlocKfConfig) -> np.ndarray:
    """Measurement covariance R [m^2] of a Layer 1 fix.

    ADAPTIVE: the fix's own ``cov`` when given, else ``abs_sigma^2 / confidence * I``.
    STATIC: ``abs_sigma^2 * I`` always.
    """
    if cfg.fusion is FusionMode.STATIC:
        return cfg.abs_sigma**2 * np.eye(2)
    if m.cov is not None:
        return np.array(m.cov)
    if m.confidence <= 0.0:
        raise ValueError("a fix without cov needs confidence > 0 to derive R")
    return cfg.abs_sigma**2 / m.confidence * np.eye(2)
