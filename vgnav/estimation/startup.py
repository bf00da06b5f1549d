"""Start-up of the estimator without ground truth, heading or a per-flight config.

:class:`Startup` decides when the factor-graph estimator (any mode) starts and with
which prior; the driver offers it every measurement that arrives before the start.

* A landmark pose that determines the pose, a configured ``InitConfig.initial_heading``
  or ``InitConfig.heading = HeadingInit.COURSE``: the start of
  :func:`vgnav.estimation.initialize.try_initialize` (unchanged).
* Otherwise (the default, :attr:`HeadingInit.GSF`): at the first position fix a yaw
  Gaussian-sum filter (:class:`vgnav.estimation.yaw_gsf.YawGsf`) starts with the heading
  unknown and runs on the IMU and the fixes. Its position, velocity and attitude are the
  output from that fix on (recorded every keyframe interval, flagged ``init``). The
  factor-graph estimator starts, at the GSF's current time with the GSF's state and
  uncertainty as its prior, once the GSF's yaw sigma is below
  ``InitConfig.gsf_handover_deg`` (or has stayed below ``gsf_settle_deg`` for
  ``gsf_settle_s``: slow flight), or at once when a magnetometer / compass heading
  (:class:`~vgnav.estimation.measurements.HeadingFix`) has arrived (yaw from the newest
  heading; the later headings become factors). A flight that never lets the heading
  converge keeps the GSF's output and starts the graph at its end.

Conventions: world ENU, body FLU (the IMU samples are turned into the body frame with
``body_R_imu``), yaw about world up counter-clockwise from east, float seconds, SI
units. See docs/yaw-alignment.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from vgnav.estimation.factors import StatePrior
from vgnav.estimation.initialize import (
    HeadingInit,
    InitConfig,
    determines_pose,
    pose_from_euler,
    roll_pitch_from_accel,
    try_initialize,
)
from vgnav.estimation.measurements import HeadingFix, LandmarkPoseFix, PositionFix
from vgnav.estimation.yaw_gsf import YawGsf
from vgnav.estimation.yaw_gsf_types import GsfState, rz, yaw_of

__all__ = ["PreStartState", "StartDecision", "StartKind", "Startup"]


class StartKind(Enum):
    """What started the factor-graph estimator."""

    POSE = "pose"            # a landmark pose fixing every axis
    LEGACY = "legacy"        # try_initialize: known heading or course of the fitted fixes
    GSF = "gsf"              # the yaw Gaussian-sum filter converged
    HEADING = "heading"      # a magnetometer / compass heading, position from the GSF
    TIMEOUT = "timeout"      # InitConfig.gsf_timeout_s after the first fix, heading still wide
    END = "end"              # the stream ended before the heading converged


@dataclass(frozen=True)
class StartDecision:
    """When and how the factor-graph estimator starts.

    Attributes:
        t0: time of its first state [s].
        prior: prior on that state.
        attach_from: measurements that arrived before the start are attached when
            captured at or after this time [s] (earlier ones are in the prior).
        t_newest: capture time of the newest measurement the start used [s].
        kind: what started it.
    """

    t0: float
    prior: StatePrior
    attach_from: float
    t_newest: float
    kind: StartKind


@dataclass(frozen=True)
class PreStartState:
    """One output state from before the graph's start (the GSF's estimate as known then).

    Attributes:
        state: the GSF's mixture state (world ENU, SI units).
        last_aid: capture time of the newest fix applied when it was recorded [s].
    """

    state: GsfState
    last_aid: float


class Startup:
    """Start-up state machine (see the module docstring).

    Args:
        cfg: initialisation options.
        imu_t, gyro, accel: the stream's IMU arrays [s], [rad/s], [m/s^2] (IMU frame).
        body_R_imu: (3, 3) rotation IMU -> body (None: identity).
        output_interval: period of the recorded pre-start states [s] (the keyframe interval).
        attach_tolerance: time tolerance of the timeline [s].
    """

    def __init__(self, cfg: InitConfig, imu_t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                 body_R_imu: np.ndarray | None = None, output_interval: float = 0.2,
                 attach_tolerance: float = 2e-3) -> None:
        self.cfg = cfg
        self.imu_t = np.asarray(imu_t, float)
        R = np.eye(3) if body_R_imu is None else np.asarray(body_R_imu, float)[:3, :3]
        self.gyro_b = np.asarray(gyro, float) @ R.T
        self.accel_b = np.asarray(accel, float) @ R.T
        self.accel_raw = np.asarray(accel, float)
        self.output_interval = float(output_interval)
        self.tol = float(attach_tolerance)
        self.fixes: list[PositionFix] = []
        self.poses: list[LandmarkPoseFix] = []
        self.headings: list[HeadingFix] = []
        self.others: list = []
        self.gsf: YawGsf | None = None
        self.pre: list[PreStartState] = []
        self._k = 0                  # next IMU sample index to integrate into the GSF
        self._next_out = math.inf
        self._last_aid = -math.inf
        self._settled_since: float | None = None
        self.t_first: float | None = None
        """Capture time of the fix the GSF started at (the first output) [s]."""

    @property
    def uses_gsf(self) -> bool:
        """True when the heading comes from the GSF (no known heading, not the course start)."""
        return self.cfg.heading is HeadingInit.GSF and self.cfg.initial_heading is None

    # ------------------------------------------------------------------ offers

    def offer(self, m, fed: int) -> StartDecision | None:
        """Take a measurement that arrived before the start; the start, or None to wait.

        Args:
            m: the measurement (position fixes, landmark poses and headings are kept;
                any other only advances the GSF).
            fed: number of IMU samples available now (``imu_t[:fed]`` has arrived).
        """
        if isinstance(m, PositionFix):
            self.fixes.append(m)
        elif isinstance(m, LandmarkPoseFix):
            self.poses.append(m)
        elif isinstance(m, HeadingFix):
            self.headings.append(m)
        else:
            self.others.append(m)  # plug-in measurements: their blocks' start values (driver)
        if any(determines_pose(p, self.cfg) for p in self.poses) or not self.uses_gsf:
            if not isinstance(m, (PositionFix, LandmarkPoseFix)):
                return None
            return self._legacy()
        if self.gsf is None:
            if not self.fixes:
                return None
            self._start_gsf(self.fixes[0], fed)
            for f in self.fixes[1:]:
                self._gsf_fix(f)
        else:
            self._catch_up(fed)
            if isinstance(m, PositionFix):
                self._gsf_fix(m)
        if self.headings:
            return self._decision(StartKind.HEADING, self.headings[-1])
        if self.gsf.converged(self.cfg.gsf_handover_deg):
            return self._decision(StartKind.GSF)
        if self.gsf.converged(self.cfg.gsf_settle_deg):
            if self._settled_since is None:
                self._settled_since = self.gsf.t
            if self.gsf.t - self._settled_since >= self.cfg.gsf_settle_s:
                return self._decision(StartKind.GSF)
        else:
            self._settled_since = None
        if self.gsf.t - self.t_first >= self.cfg.gsf_timeout_s:
            return self._decision(StartKind.TIMEOUT)
        return None

    def at_end(self, fed: int) -> StartDecision | None:
        """The stream ended before a start: start at the GSF's end; without a GSF (the course
        start on a flight too short or too slow for a course), at the first fixes with the
        heading unknown (None without any fix or pose)."""
        if self.gsf is None:
            return self._legacy(at_end=True)
        self._catch_up(fed)
        return self._decision(StartKind.END)

    # ------------------------------------------------------------------ pre-start output

    def pre_states(self, before: float) -> list[PreStartState]:
        """The recorded GSF states captured before ``before`` [s], in time order."""
        return [s for s in self.pre if s.state.t < before - self.tol]

    @staticmethod
    def estimate_of(s: PreStartState):
        """A :class:`~vgnav.estimation.timeline.StateEstimate` of a pre-start state."""
        import gtsam

        from vgnav.estimation.timeline import StateEstimate

        st = s.state
        nav = gtsam.NavState(gtsam.Pose3(gtsam.Rot3(st.world_R_body), np.asarray(st.p_world, float)),
                             np.asarray(st.v_world, float))
        return StateEstimate(nav, gtsam.imuBias.ConstantBias(np.asarray(st.accel_bias, float),
                                                             np.asarray(st.gyro_bias, float)))

    # ------------------------------------------------------------------ internals

    def _legacy(self, at_end: bool = False) -> StartDecision | None:
        if not (self.fixes or self.poses):
            return None
        fixes = self.fixes
        if at_end and fixes:  # start where the fixes start (the whole stream has been seen):
            # the first window of fixes (anchored at its first), or the first fix alone for a
            # start at its window's last fix (the filter's)
            first = fixes[0].t + (self.cfg.window if self.cfg.anchor_first else 0.0)
            fixes = [f for f in fixes if f.t <= first]
        t_last = (fixes or self.poses)[-1].t
        win = (self.imu_t >= t_last - self.cfg.window) & (self.imu_t <= t_last)
        out = try_initialize(fixes, self.poses, self.accel_raw[win], self.cfg,
                             heading_hint=self._heading_hint(t_last, win), force_unknown=at_end)
        if out is None:
            return None
        t0, prior = out
        attach_from = t0 - self.tol if self.cfg.anchor_first else t0 + self.tol
        kind = StartKind.POSE if any(determines_pose(p, self.cfg) for p in self.poses) else StartKind.LEGACY
        return StartDecision(t0=float(t0), prior=prior, attach_from=attach_from, t_newest=float(t_last), kind=kind)

    def _heading_hint(self, t_last: float, win: np.ndarray) -> float | None:
        """Circular mean of the heading hints [rad] of the measurements captured in the window
        ending at ``t_last`` that offer one (``heading_hint(world_R_level)``, e.g. a
        magnetometer sample), with roll and pitch from the window's mean specific force;
        None when none offers one."""
        hinting = [m for m in self.others if hasattr(m, "heading_hint")
                   and t_last - self.cfg.window <= m.t <= t_last]
        if not hinting or not win.any():
            return None
        roll, pitch = roll_pitch_from_accel(self.accel_b[win].mean(axis=0))
        R_level = pose_from_euler(roll, pitch, 0.0, np.zeros(3))[:3, :3]
        yaws = [y for y in (m.heading_hint(R_level) for m in hinting) if y is not None and math.isfinite(y)]
        if not yaws:
            return None
        return float(math.atan2(np.mean(np.sin(yaws)), np.mean(np.cos(yaws))))

    def _start_gsf(self, f: PositionFix, fed: int) -> None:
        t = self.imu_t
        t0 = float(f.t)
        lo = int(np.searchsorted(t, t0 - self.cfg.window, side="left"))
        hi = max(int(np.searchsorted(t, t0 + 0.5, side="right")), lo + 1)
        hi = min(hi, max(fed, lo + 1), t.size)
        roll, pitch = roll_pitch_from_accel(self.accel_b[lo:hi].mean(axis=0))
        R0 = pose_from_euler(roll, pitch, 0.0, np.zeros(3))[:3, :3]
        sig = np.sqrt(np.maximum(np.diag(f.cov), 1e-6))
        self.gsf = YawGsf(self.cfg.gsf, t0, f.p_world, sig, R0, gyro_bias0=None)
        self.t_first = t0
        self._last_aid = t0
        self._k = max(int(np.searchsorted(t, t0, side="right")) - 1, 0)
        self._next_out = t0
        self._record()
        self._catch_up(fed)

    def _gsf_fix(self, f: PositionFix) -> None:
        if f is self.fixes[0] or self.gsf is None:
            return
        sig = np.sqrt(np.maximum(np.diag(f.cov), 1e-6))
        if self.gsf.update_position(f.t, f.p_world, sig):
            self._last_aid = max(self._last_aid, float(f.t))

    def _catch_up(self, fed: int) -> None:
        """Integrate the IMU samples whose interval has ended (``imu_t[k] .. imu_t[k+1]``, k+1 < fed)."""
        g, t = self.gsf, self.imu_t
        while self._k + 1 < min(fed, t.size):
            k = self._k
            dt = t[k + 1] - max(t[k], g.t)
            if dt > 0:
                g.propagate(dt, self.gyro_b[k], self.accel_b[k])
            self._k += 1
            if g.t >= self._next_out - 1e-9:
                self._record()

    def _record(self) -> None:
        self.pre.append(PreStartState(state=self.gsf.state(), last_aid=self._last_aid))
        self._next_out += self.output_interval

    def _decision(self, kind: StartKind, heading: HeadingFix | None = None) -> StartDecision:
        cfg = self.cfg
        st = self.gsf.state()
        R = st.world_R_body
        yaw_sigma = st.yaw_sigma if kind not in (StartKind.END, StartKind.TIMEOUT) else min(st.yaw_sigma, math.pi)
        if heading is not None:
            R = rz(heading.yaw - yaw_of(R)) @ R
            yaw_sigma = max(float(heading.sigma), 0.1)
        yaw_sigma = max(yaw_sigma, math.radians(cfg.gsf_min_yaw_sigma_deg))
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = st.p_world
        sp = np.sqrt(np.maximum(np.diag(st.cov_p), 0.0))
        sv = float(np.sqrt(np.max(np.diag(st.cov_v))))
        prior = StatePrior(world_T_body=T, v_world=np.asarray(st.v_world, float), sigma_rot=(0.05, 0.05, yaw_sigma),
                           sigma_pos=tuple(float(x) for x in np.maximum(sp, 0.3)), sigma_vel=max(sv, 0.1),
                           sigma_accel_bias=cfg.sigma_accel_bias, sigma_gyro_bias=cfg.sigma_gyro_bias)
        return StartDecision(t0=float(st.t), prior=prior, attach_from=float(st.t) + self.tol,
                             t_newest=float(self._last_aid), kind=kind)

