"""The SatLoc-Fusion baseline: the paper's confidence-weighted 2-D position Kalman filter.

Zhou et al., "Towards UAV Localization in GNSS-Denied Environments: The SatLoc
Dataset and a Hierarchical Adaptive Fusion Framework", Remote Sens. 2025, 17,
3048, section 2.2.5. The state is the horizontal position ``x = [E, N]`` in
world ENU [m] with its 2x2 covariance ``P`` [m^2]. Between updates the position
moves with a constant velocity taken from Layer 2 (VO displacement / dt) and
Layer 3 (optical-flow velocity): their confidence-weighted average when both are
usable, the one usable source alone, or -- when neither is -- the last fused
velocity (coasting). Layer 1 (satellite-map) fixes are the measurement update
``H = I`` with ``R`` from their confidence, optionally chi^2 gated.

Every formula the paper leaves implicit is defined in docs/satloc-kf.md; in
short (c = confidence, sigma_* = base standard deviations at c = 1):

* a source is usable iff ``c > min_confidence`` of its layer (paper: "above a
  threshold");
* velocity variance per axis ``sigma_v^2 / c`` (information proportional to
  confidence, which makes the paper's confidence-weighted average the minimum
  variance combination when the base sigmas are equal);
* fused velocity ``v = sum(c_i v_i) / sum(c_i)``, variance
  ``sum(w_i^2 sigma_i^2 / c_i)`` with ``w_i = c_i / sum(c_i)``;
* a velocity step at ``t_k`` moves the position over the interval it measured,
  ``(t_k - dt, t_k]`` (paper: ``x_k = x_{k-1} + v_k dt``), with process noise
  ``Q = (sigma_v^2 dt^2 + q_pos dt) I``; beyond the last step the filter
  extrapolates with the last fused velocity, whose uncertainty becomes a random
  walk (acceleration PSD ``coast_accel_psd``) once ``max_coast`` has passed;
* Layer 1 ``R`` = the fix's own covariance if given, else ``sigma_abs^2 / c I``;
* ``FusionMode.STATIC`` (the ablation's "static fusion"): equal weights,
  ``sigma`` at c = 1 and ``R = sigma_abs^2 I`` whatever the confidences.

Times are float seconds; calls must come in nondecreasing time order (velocity
``t``, fix ``arrival``, ``advance``). Pure numpy; no GTSAM.

The inputs, options and confidence models live in :mod:`vgnav.satloc.kf_inputs`
(re-exported here); this module holds the filter (:class:`SatlocKf`) and the
batch runner (:func:`run_satloc_kf`).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from vgnav.satloc.kf_inputs import (
    AbsoluteInput,
    DelayHandling,
    FusionMode,
    Layer,
    SatlocKfConfig,
    VelocityInput,
    _cov2,
    _finite,
    _usable,
    _vec2,
    absolute_noise,
    fuse_velocities,
    velocity_from_displacement,
)

__all__ = [
    "AbsoluteInput",
    "DelayHandling",
    "FusionMode",
    "Layer",
    "SatlocKf",
    "SatlocKfConfig",
    "SatlocKfStats",
    "VelocityInput",
    "absolute_noise",
    "fuse_velocities",
    "run_satloc_kf",
    "velocity_from_displacement",
]


@dataclass(frozen=True)
class SatlocKfStats:
    """Counters of what the filter did with its inputs.

    Attributes:
        velocity_steps: velocity steps committed (a step = the VO and/or flow inputs of one frame).
        velocity_steps_unusable: steps without any usable input (the filter coasts through them).
        velocity_inputs_below_threshold: velocity inputs ignored for low confidence.
        fixes_accepted: fixes that updated the state (after any replays).
        fixes_rejected_gate: fixes the chi^2 gate refused (after any replays).
        fixes_rejected_confidence: fixes ignored for low confidence.
        fixes_replayed: REPLAY fixes inserted before already-processed inputs.
        fixes_too_old: REPLAY fixes older than the history, applied at arrival instead.
    """

    velocity_steps: int = 0
    velocity_steps_unusable: int = 0
    velocity_inputs_below_threshold: int = 0
    fixes_accepted: int = 0
    fixes_rejected_gate: int = 0
    fixes_rejected_confidence: int = 0
    fixes_replayed: int = 0
    fixes_too_old: int = 0



# --------------------------------------------------------------------------- internals


@dataclass(frozen=True)
class _Core:
    """Committed filter state: the anchor ``(t, x, P)`` and the velocity segment after it."""

    t: float  # anchor time [s]
    x: np.ndarray  # (2,) position at t [m]
    P: np.ndarray  # (2, 2) covariance at t [m^2]
    v: np.ndarray  # (2,) velocity in force after t [m/s]
    var_v: float  # its per-axis variance [m^2/s^2]
    t_valid: float  # time of the last usable velocity step (coast timer origin) [s]
    t_step: float  # time of the last velocity step of any kind [s]


@dataclass(frozen=True)
class _Step:
    t: float
    fused: tuple[np.ndarray, float] | None
    dt: float | None


@dataclass
class _Event:
    time: float  # effective time: step time, or the fix's capture (REPLAY) / arrival time
    step: _Step | None
    fix: AbsoluteInput | None
    before: _Core
    accepted: bool | None = None


def _extrapolate(core: _Core, t: float, cfg: SatlocKfConfig) -> tuple[np.ndarray, np.ndarray]:
    """Position and covariance at ``t >= core.t`` on the current velocity segment."""
    d = t - core.t
    if d <= 0.0:
        return np.array(core.x), np.array(core.P)
    s0 = max(0.0, core.t - core.t_valid - cfg.max_coast)
    s1 = max(0.0, t - core.t_valid - cfg.max_coast)
    psd = cfg.coast_accel_psd
    inc = (core.var_v + psd * s0) * d * d + psd * (s1 - s0) ** 3 / 3.0 + cfg.q_pos * d
    return core.x + core.v * d, core.P + inc * np.eye(2)


def _apply_step(core: _Core, step: _Step, cfg: SatlocKfConfig) -> _Core:
    if step.fused is None:
        return replace(core, t_step=step.t)
    v, var = step.fused
    if step.dt is not None:
        start = max(core.t, step.t - step.dt)
    else:
        start = max(core.t, core.t_step, step.t - cfg.max_velocity_interval)
    x, P = _extrapolate(core, start, cfg)  # coast on the old segment up to the measured interval
    d = step.t - start
    x = x + v * d
    P = P + (var * d * d + cfg.q_pos * d) * np.eye(2)
    return _Core(step.t, x, P, np.array(v), var, step.t, step.t)


def _apply_fix(core: _Core, t: float, m: AbsoluteInput, cfg: SatlocKfConfig) -> tuple[_Core, bool]:
    x, P = _extrapolate(core, t, cfg)
    R = absolute_noise(m, cfg)
    S = P + R
    nu = m.p_en - x
    if float(nu @ np.linalg.solve(S, nu)) > cfg.gate_threshold:
        return core, False
    K = np.linalg.solve(S, P).T  # P S^-1 (P, S symmetric)
    A = np.eye(2) - K
    P_new = A @ P @ A.T + K @ R @ K.T  # Joseph form
    return replace(core, t=t, x=x + K @ nu, P=0.5 * (P_new + P_new.T)), True


class SatlocKf:
    """The SatLoc-Fusion Kalman filter (online; see the module docstring and docs/satloc-kf.md).

    Args:
        cfg: filter options.
        t0: start time [s].
        p0_en: initial position [E, N] in world ENU [m].
        P0: initial 2x2 covariance [m^2] (or its (2,) diagonal).
    """

    def __init__(self, cfg: SatlocKfConfig, t0: float, p0_en: np.ndarray, P0: np.ndarray) -> None:
        if not isinstance(cfg, SatlocKfConfig):
            raise ValueError(f"cfg must be a SatlocKfConfig, got {type(cfg).__name__}")
        self._cfg = cfg
        t0 = _finite(t0, "t0")
        self._core = _Core(t0, np.array(_vec2(p0_en, "p0_en")), np.array(_cov2(P0, "P0")), np.zeros(2),
                           cfg.initial_velocity_sigma**2, t0, t0)
        self._now = t0
        self._pending: list[VelocityInput] = []
        self._history: list[_Event] = []
        self._pruned_until = -math.inf  # time of the newest event dropped from the history
        self._n: dict[str, int] = dict.fromkeys(SatlocKfStats.__dataclass_fields__, 0)

    # ----------------------------------------------------------------- inputs

    def _check_order(self, t: float, what: str) -> None:
        if t < self._now:
            raise ValueError(f"{what} at t={t:.6f} s precedes the filter time {self._now:.6f} s; "
                             "inputs must come in nondecreasing time order")

    def add_velocity(self, m: VelocityInput) -> None:
        """Add a Layer 2 / Layer 3 velocity; inputs of one frame (within ``step_tolerance``) fuse into one step."""
        self._check_order(m.t, "velocity input")
        if self._pending and (m.t - self._pending[0].t > self._cfg.step_tolerance
                              or any(p.source is m.source for p in self._pending)):
            self._commit_pending()
        self._pending.append(m)
        self._now = m.t

    def add_absolute(self, m: AbsoluteInput) -> bool:
        """Process a Layer 1 fix at ``m.arrival`` (AT_ARRIVAL) or at ``m.t`` by replay (REPLAY).

        Returns:
            Whether the fix updated the state (False: below the confidence threshold or gated out).
        """
        self._check_order(m.arrival, "absolute fix arrival")
        self._now = m.arrival
        if not m.confidence > self._cfg.abs_min_confidence:
            self._n["fixes_rejected_confidence"] += 1
            return False
        if self._cfg.delay is DelayHandling.REPLAY:
            accepted = self._replay_fix(m)
            if accepted is not None:
                return accepted
            self._n["fixes_too_old"] += 1
        self._commit_pending()
        return self._commit(_Event(m.arrival, None, m, self._core))

    def advance(self, t: float) -> None:
        """Move the filter time to ``t`` (prediction only; nothing is committed)."""
        t = _finite(t, "t")
        self._check_order(t, "advance")
        self._now = t

    # ----------------------------------------------------------------- outputs

    @property
    def t(self) -> float:
        """Current filter time [s]."""
        return self._now

    def _current(self) -> _Core:
        core = self._core
        if self._pending:
            core = _apply_step(core, self._make_step(self._pending), self._cfg)
        return core

    def state(self) -> np.ndarray:
        """Position estimate [E, N] at ``t`` [m] (the online estimate, extrapolated beyond the last input)."""
        return _extrapolate(self._current(), self._now, self._cfg)[0]

    def cov(self) -> np.ndarray:
        """2x2 covariance of ``state()`` [m^2]."""
        return _extrapolate(self._current(), self._now, self._cfg)[1]

    def velocity(self) -> np.ndarray:
        """Velocity [E, N] the filter currently propagates with [m/s]."""
        return np.array(self._current().v)

    @property
    def stats(self) -> SatlocKfStats:
        """Counters so far (pending velocity inputs not yet counted)."""
        return SatlocKfStats(**self._n)

    # ----------------------------------------------------------------- internals

    def _make_step(self, inputs: list[VelocityInput]) -> _Step:
        dts = [m.dt for m in inputs if m.dt is not None]
        return _Step(max(m.t for m in inputs), fuse_velocities(inputs, self._cfg), max(dts) if dts else None)

    def _commit_pending(self) -> None:
        if not self._pending:
            return
        step = self._make_step(self._pending)
        self._n["velocity_steps"] += 1
        self._n["velocity_steps_unusable"] += step.fused is None
        self._n["velocity_inputs_below_threshold"] += sum(not _usable(m, self._cfg) for m in self._pending)
        self._pending = []
        self._commit(_Event(step.t, step, None, self._core))

    def _apply(self, ev: _Event, core: _Core) -> _Core:
        """Apply one event to ``core``; for fixes, record the decision and keep the counters right."""
        ev.before = core
        if ev.step is not None:
            return _apply_step(core, ev.step, self._cfg)
        new, accepted = _apply_fix(core, ev.time, ev.fix, self._cfg)
        if ev.accepted is not None:  # a re-application: undo the old decision's count
            self._n["fixes_accepted" if ev.accepted else "fixes_rejected_gate"] -= 1
        self._n["fixes_accepted" if accepted else "fixes_rejected_gate"] += 1
        ev.accepted = accepted
        return new

    def _commit(self, ev: _Event) -> bool:
        self._core = self._apply(ev, self._core)
        if self._cfg.delay is DelayHandling.REPLAY:
            self._history.append(ev)
            self._prune()
        return bool(ev.accepted)

    def _prune(self) -> None:
        horizon = self._now - self._cfg.replay_window
        k = 0
        while k < len(self._history) - 1 and self._history[k].time < horizon:
            k += 1
        if k:
            self._pruned_until = self._history[k - 1].time
            del self._history[:k]

    def _replay_fix(self, m: AbsoluteInput) -> bool | None:
        """Insert fix ``m`` at its capture time; None when it is older than the replay window."""
        if m.t < self._now - self._cfg.replay_window:
            return None
        if self._pending and self._make_step(self._pending).t <= m.t:
            self._commit_pending()
        times = [ev.time for ev in self._history]
        idx = bisect.bisect_right(times, m.t)  # after everything at or before the capture time
        base = self._history[idx].before if idx < len(self._history) else self._core
        if base.t > m.t or m.t < self._pruned_until:
            return None
        ev = _Event(m.t, None, m, base)
        core = self._apply(ev, base)
        for later in self._history[idx:]:
            core = self._apply(later, core)
        if idx < len(self._history):
            self._n["fixes_replayed"] += 1
        self._history.insert(idx, ev)
        self._core = core
        self._prune()
        return bool(ev.accepted)


def run_satloc_kf(velocities: Sequence[VelocityInput], absolutes: Sequence[AbsoluteInput], cfg: SatlocKfConfig,
                  t0: float, p0_en: np.ndarray, P0: np.ndarray, out_rate_hz: float = 10.0,
                  t_end: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the filter over recorded inputs, in arrival order, sampling the online estimate.

    Velocity inputs are available at their ``t``, fixes at their ``arrival``; at equal
    times velocities go first. Inputs before ``t0`` are an error.

    Args:
        velocities: Layer 2 / 3 velocity inputs (any order).
        absolutes: Layer 1 fixes (any order).
        cfg: filter options.
        t0: start time [s]; p0_en, P0: initial position [m] and covariance [m^2].
        out_rate_hz: output rate [Hz]; outputs at ``t0 + k / out_rate_hz`` up to ``t_end``.
        t_end: last output time [s] (None: the last input's availability time).

    Returns:
        ``(t (M,), p_en (M, 2), cov (M, 2, 2))``: the estimate after all inputs available
        at each output time.
    """
    rate = _finite(out_rate_hz, "out_rate_hz")
    if rate <= 0.0:
        raise ValueError(f"out_rate_hz must be > 0, got {out_rate_hz!r}")
    events: list[tuple[float, int, int, VelocityInput | AbsoluteInput]] = []
    events += [(m.t, 0, i, m) for i, m in enumerate(velocities)]
    events += [(m.arrival, 1, i, m) for i, m in enumerate(absolutes)]
    events.sort(key=lambda e: e[:3])
    t0 = _finite(t0, "t0")
    if events and events[0][0] < t0:
        raise ValueError(f"an input is available at t={events[0][0]:.6f} s, before t0={t0:.6f} s")
    if t_end is None:
        t_end = events[-1][0] if events else t0
    t_end = _finite(t_end, "t_end")
    n_out = int(math.floor((t_end - t0) * rate + 1e-9)) + 1 if t_end >= t0 else 0
    t_out = t0 + np.arange(n_out) / rate
    kf = SatlocKf(cfg, t0, p0_en, P0)
    p_out = np.empty((n_out, 2))
    c_out = np.empty((n_out, 2, 2))
    j = 0
    for k, tk in enumerate(t_out):
        while j < len(events) and events[j][0] <= tk:
            m = events[j][3]
            if isinstance(m, VelocityInput):
                kf.add_velocity(m)
            else:
                kf.add_absolute(m)
            j += 1
        kf.advance(float(tk))
        p_out[k] = kf.state()
        c_out[k] = kf.cov()
    return t_out, p_out, c_out
