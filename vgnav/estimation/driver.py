"""One driver runs any estimator over a measurement stream in arrival order.

The stream is IMU arrays plus a list of other measurements. The driver feeds
the IMU up to each measurement's arrival time (keyframe states appear as the
IMU passes them), attaches the measurement according to the delay policy,
and records the *online* estimate of every state: the newest state's
estimate as known when it was the newest state, before any later data.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
import time
import warnings
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np

from vgnav.estimation import factors as F
from vgnav.estimation.backends import IncrementalBackend, read_state
from vgnav.estimation.batch import BatchReport, solve_run_graph
from vgnav.estimation.config import DelayPolicy, EstimatorConfig, EstimatorMode
from vgnav.estimation.filter_bootstrap import BootstrappedFilter
from vgnav.estimation.frontend import FrameFrontend, NavPrediction
from vgnav.estimation.fix_clock import check_run_fix_clock
from vgnav.estimation.faults import ResetMonitor, drop_duplicate_fixes, split_fixes_outside
from vgnav.estimation.health import FaultEvent, HealthTrack, Innovation, covariance_ok, health_track
from vgnav.estimation.imu_noise import ImuNoiseEstimate, apply_imu_noise
from vgnav.estimation.measurements import (
    LandmarkPoseFix,
    PositionFix,
    arrival_time,
)
from vgnav.estimation.startup import StartDecision, Startup
from vgnav.estimation.timeline import GraphUpdate, StateEstimate, StateTimeline
from vgnav.sensors.base import Attach, MonitorContext, StateBlock, blocks_of, is_binary
from vgnav.trajectory import Trajectory, xyzw_to_wxyz


@dataclass(frozen=True)
class MeasurementStream:
    """Input of a run: IMU arrays and the other measurements (any order).

    Attributes:
        imu_t: (N,) IMU times [s]. imu_gyro, imu_accel: (N, 3) in the IMU frame.
        measurements: every non-IMU measurement.
        faults: faults found in the data before estimation (IMU gaps, clipping, dropped
            samples, duplicate fixes, ...): they become ``fault_<kind>`` health flags.
    """

    imu_t: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray
    measurements: tuple = ()
    faults: tuple[FaultEvent, ...] = ()


@dataclass
class RunStats:
    """Counts and timings of one run."""

    states: int = 0
    updates: int = 0
    rejected_old: int = 0
    pending_dropped: int = 0
    rebuilds: int = 0
    resets: int = 0
    update_times: list[float] = field(default_factory=list)
    wall_time: float = 0.0
    t_init: float | None = None          # time of the first state [s]
    t_online_start: float | None = None  # capture time of the newest measurement used to initialise [s]
    batch: BatchReport | None = None     # batch mode: how its Levenberg-Marquardt solve ended
    filter_handover_s: float | None = None  # filter: when its start-up smoother handed over to the EKF [s]


@dataclass(frozen=True)
class RunResult:
    """Output of one run.

    Attributes:
        mode: the back-end used.
        final: estimate of every state at the end (smoothed for smoothers).
        online: the newest state's estimate as known at its time (None for batch).
        stats: counts and per-update timings.
        final_bias: (N, 6) IMU biases of ``final``'s states, [accel (m/s^2), gyro (rad/s)].
        health_final, health_online: health flags of ``final`` / ``online`` (no ground truth used).
        innovations: the absolute measurements' innovations against the online prediction.
        faults: every fault event (the stream's and those found while estimating).
        imu_noise: the IMU white-noise scale used (:mod:`vgnav.estimation.imu_noise`).
    """

    mode: EstimatorMode
    final: Trajectory
    online: Trajectory | None
    stats: RunStats
    final_bias: np.ndarray | None = None
    health_final: HealthTrack | None = None
    health_online: HealthTrack | None = None
    innovations: tuple[Innovation, ...] = ()
    faults: tuple[FaultEvent, ...] = ()
    imu_noise: ImuNoiseEstimate | None = None


def _to_trajectory(times: list[float], ests: list[StateEstimate], covs: list[np.ndarray | None] | None
                   ) -> Trajectory:
    order = np.argsort(times)
    t = np.asarray(times)[order]
    p = np.array([ests[k].nav.pose().translation() for k in order]).reshape(-1, 3)
    q = np.array([xyzw_to_wxyz(_quat_xyzw(ests[k].nav.pose())) for k in order]).reshape(-1, 4)
    v = np.array([ests[k].nav.velocity() for k in order]).reshape(-1, 3)
    cov = None
    if covs is not None and all(c is not None for c in covs):
        cov = np.array([covs[k] for k in order]).reshape(-1, 3, 3)
    return Trajectory(t=t, p=p, q_wxyz=q, v=v, cov_p=cov)


def _quat_xyzw(pose: gtsam.Pose3) -> np.ndarray:
    q = pose.rotation().toQuaternion()  # gtsam Quaternion: w(), x(), y(), z()
    return np.array([q.x(), q.y(), q.z(), q.w()])


class _Run:
    """State of one run (kept small: the logic lives in the methods)."""

    def __init__(self, cfg: EstimatorConfig, blocks: tuple[StateBlock, ...]) -> None:
        self.cfg = cfg
        mode = cfg.mode
        tl = cfg.timeline
        self.blocks = blocks
        if mode is EstimatorMode.FILTER:
            lag = cfg.filter_lag
            tl = replace(tl, split=False, horizon=min(tl.horizon, max(lag - 0.05, 0.0)), blocks=blocks)
            self.backend = BootstrappedFilter(replace(cfg.filter, lag=lag, keep_marginal_covariances=cfg.final_covariance),
                                              cfg.smoother, blocks=blocks, dead_reckoning=self.dead_reckoning)
        else:
            lag = None if mode is EstimatorMode.ISAM2 else cfg.fixed_lag
            horizon = tl.horizon if lag is None else min(tl.horizon, lag - 0.5)
            if horizon <= 0:
                raise ValueError("fixed lag must exceed 0.5 s plus the largest measurement delay")
            tl = replace(tl, split=True, horizon=horizon, blocks=blocks)
            # batch: the pre-pass only builds the graph and LM's start; the final
            # covariances come from the LM solution, so it caches none
            cache = cfg.final_covariance and mode is not EstimatorMode.BATCH
            self.backend = IncrementalBackend(replace(cfg.smoother, lag=lag, cache_covariances=cache),
                                              blocks)
        self.timeline = StateTimeline(tl, cfg.imu)
        self.batch_factors: dict[int, gtsam.NonlinearFactor] | None = {} if mode is EstimatorMode.BATCH else None
        self.stats = RunStats()
        self.online_t: list[float] = []
        self.online_est: list[StateEstimate] = []
        self.online_cov: list[np.ndarray | None] = []
        self._recorded_newest: int | None = None
        self.pending: list = []
        self._queued = GraphUpdate()
        # health inputs (no ground truth): absolute aiding, fix innovations, yaw sigma online
        self.aid_times: list[float] = []
        self.last_aid = -np.inf
        self.innovations: list[Innovation] = []
        self.online_yaw_sigma: list[float] = []
        self.online_last_aid: list[float] = []
        self.faults: list[FaultEvent] = []  # detected while estimating (gated streams, ...)
        self.reset_times: list[float] = []  # resets made by the driver (e.g. to the fixes)
        self._sigma_cache: dict = {}
        self._checked: dict = {}  # id -> (measurement, monitor verdict) of pending monitored ones
        self.monitors: dict = {}  # per measurement class: its sensor's fault monitor (MeasurementMonitor)
        self.monitor = (ResetMonitor(gate_quantile=cfg.fix_gate_quantile, reset_after_s=cfg.fix_reset_after)
                        if cfg.fix_gate else None)

    def dead_reckoning(self) -> bool:
        """True when no absolute measurement arrived for three of their usual intervals
        (at least 2 s) before the newest state."""
        tl = self.timeline
        if not tl.times or not np.isfinite(self.last_aid):
            return False
        iv = np.diff(np.unique(self.aid_times[-20:]))
        usual = float(np.median(iv)) if iv.size else 0.0
        return tl.times[-1] - self.last_aid > max(2.0, 3.0 * usual)

    # -- plumbing -----------------------------------------------------------
    def apply(self, upd: GraphUpdate) -> None:
        """Queue graph changes; they reach the back-end at the next :meth:`flush`."""
        if upd.empty():
            return
        if self.batch_factors is not None:
            for h in upd.removed:
                self.batch_factors.pop(h, None)
            for h, f in upd.factors:
                self.batch_factors[h] = f
        self._queued.merge(upd)

    def flush(self) -> None:
        """Send queued changes to the back-end as one update (one per keyframe, typically)."""
        if self._queued.empty():
            return
        upd, self._queued = self._queued, GraphUpdate()
        t0 = time.perf_counter()
        self.backend.update(upd)
        self.stats.update_times.append(time.perf_counter() - t0)
        self.stats.updates += 1

    def estimate(self, i: int) -> StateEstimate:
        self.flush()
        return self.backend.estimate(i)

    def record_online(self) -> None:
        """Record the newest state's estimate once, before later data touch it."""
        if not self.cfg.mode.online or not self.timeline.chain:
            return
        newest = self.timeline.chain[-1]
        if newest == self._recorded_newest:
            return
        self._recorded_newest = newest
        self.flush()
        self.online_t.append(self.timeline.state_time[newest])
        self.online_est.append(self.estimate(newest))
        if self.cfg.online_covariance:
            cov, yaw_sigma = self.backend.nav_uncertainty(newest)
        else:
            cov, yaw_sigma = None, None
        self.online_cov.append(cov)
        self.online_yaw_sigma.append(np.nan if yaw_sigma is None else yaw_sigma)
        self.online_last_aid.append(self.last_aid)

    # -- measurements -------------------------------------------------------
    def attach(self, m) -> bool:
        """Try to add m; False if it must wait for more IMU."""
        tl = self.timeline
        if is_binary(m):
            i, u1 = tl.state_at(m.t_from, self.estimate)
            if i is None:
                return self._not_yet(m.t_from)
            self.apply(u1)
            j, u2 = tl.state_at(m.t_to, self.estimate)
            if j is None:
                return self._not_yet(m.t_to)
            upd = u2
            tl.add_factor(upd, F.binary_factor(i, j, m))
            self.apply(upd)
            return True
        mon_cls = getattr(type(m), "monitor", None)
        if mon_cls is not None:
            # once per measurement, in arrival order (a retry of a pending one reuses the verdict)
            key = id(m)
            if key not in self._checked:
                self._checked[key] = (m, self._monitor(m, mon_cls))
            checked = self._checked[key][1]
            if checked is None:
                del self._checked[key]
                return True                        # withheld by its sensor's fault monitor
            ok = self._attach_unary(checked)
            if ok:
                del self._checked[key]
            return ok
        return self._attach_unary(m)

    def _attach_unary(self, m) -> bool:
        """Attach a single-state measurement (delay policy, gate); False if it must wait."""
        tl = self.timeline
        policy = self.cfg.delay_policy
        t_use = m.t
        if getattr(m, "attach", Attach.CAPTURE) is Attach.NEAREST_KEYFRAME:
            t_use = self._nearest_keyframe(m.t)
        elif policy is not DelayPolicy.CAPTURE and arrival_time(m) > m.t:
            t_use = arrival_time(m)
            if policy is DelayPolicy.SHIFT_FORWARD and isinstance(m, PositionFix):
                shifted = self._shift_forward(m)
                if shifted is None:
                    return self._not_yet(t_use)
                m = shifted
        innovation = self._innovation(m) if isinstance(m, (PositionFix, LandmarkPoseFix)) else None
        i, upd = tl.state_at(t_use, self.estimate)
        if i is None:
            return self._not_yet(t_use)
        if isinstance(m, PositionFix):
            m = self._gate_fix(m, innovation)
            if m is None:                          # rejected: the state it made stays, the fix does not
                self.apply(upd)
                self.innovations.append(replace(innovation, accepted=False))
                return True
        tl.add_factor(upd, F.unary_factor(i, m))
        self.apply(upd)
        if isinstance(m, (PositionFix, LandmarkPoseFix)):
            self.aid_times.append(float(m.t))
            self.last_aid = max(self.last_aid, float(m.t))
            if innovation is not None:
                self.innovations.append(innovation)
        return True

    def prime_monitors(self, seen: list, t0: float) -> None:
        """Show each per-run monitor that has a ``prime(samples, t0)`` the measurements of
        its class that arrived before the start (first state at ``t0``; e.g. the barometer
        finds a jump among them); the fault events it returns are recorded."""
        for cls, ms in _by_class(seen).items():
            mon_cls = getattr(cls, "monitor", None)
            if mon_cls is None or not hasattr(mon_cls, "prime"):
                continue
            for ev in self._monitor_of(mon_cls).prime(ms, t0) or ():
                self.faults.append(ev)
                warnings.warn(ev.detail)

    def _monitor_of(self, mon_cls):
        """This run's instance of a measurement class's fault monitor (made on first use)."""
        mon = self.monitors.get(mon_cls)
        if mon is None:
            mon = self.monitors[mon_cls] = mon_cls()
        return mon

    def _monitor(self, m, mon_cls):
        """Run ``m`` through its class's per-run fault monitor (None: withheld)."""
        mon = self._monitor_of(mon_cls)
        ctx = self._monitor_context(m.t)
        if ctx is None and not getattr(mon, "accepts_no_context", False):
            return m
        out, event = mon.check(m, ctx)
        if event is not None:
            self.faults.append(event)
            warnings.warn(event.detail)
        return out

    def _monitor_context(self, t: float) -> MonitorContext | None:
        """The prediction at ``t`` from the state at or before it (unflushed estimate; its
        position sigma from one marginal per state, 2 m when the back-end has none)."""
        tl = self.timeline
        j = bisect.bisect_right(tl.times, t) - 1
        est = None
        # The newest state the back-end already holds: never flush pending updates here,
        # since the filter's single linearisation depends on how updates are grouped.
        for jj in range(j, max(j - 200, -1), -1):
            s = tl.chain[jj]
            try:
                est = self.backend.estimate(s)
                break
            except (KeyError, RuntimeError, IndexError):
                continue
        if est is None:
            return None
        dt = t - tl.state_time[s]
        p = np.asarray(est.nav.pose().translation()) + np.asarray(est.nav.velocity()) * dt
        sig = self._sigma_cache.get(s)
        if sig is None:
            cov = None
            try:
                cov = self.backend.position_covariance(s)
            except (KeyError, RuntimeError, IndexError):
                pass
            sig = np.full(3, 2.0) if cov is None else np.sqrt(np.maximum(np.diag(cov), 0.0))
            self._sigma_cache = {s: sig}  # one marginal per state that a monitored measurement uses
        return MonitorContext(t=float(t), p_world=p, v_world=np.asarray(est.nav.velocity()), sigma_p=sig,
                              block_values=dict(est.nuisance), seconds_unaided=float(t) - float(self.last_aid))

    def _gate_fix(self, m: PositionFix, innovation: Innovation | None) -> PositionFix | None:
        """The fix to add (None: rejected by the innovation gate).

        Fixes keep their robust kernel in every mode (in the filter, linearised once, a
        Gaussian model changed the heading it carried into a landmark approach enough to
        lose the pad: tests/test_run_vision.py); the chi-square gate removes the gross
        outliers first. On a reset (fixes rejected for ``fix_reset_after`` s while
        arriving: :class:`~vgnav.estimation.faults.ResetMonitor`) the fix is used with a
        Gaussian model and, in the filter, the covariance is first inflated so that the
        fix's NIS becomes plausible (a reset of position and velocity, as PX4 EKF2 does).
        """
        if self.monitor is None or innovation is None:
            return m
        d = self.monitor.update(arrival_time(m), innovation.nis, innovation.dof)
        if not d.accept:
            return None
        if d.reset:
            self.reset_times.append(float(self.timeline.times[-1]))
            if hasattr(self.backend, "inflate"):
                self.backend.inflate(max(1.0, innovation.nis / max(innovation.dof, 1)))
            m = replace(m, robust=False)
        return m

    def _innovation(self, m) -> Innovation | None:
        """The position innovation of an absolute measurement against the current estimate.

        Uses the back-end's estimate as it stands (queued changes not flushed, so the
        run's update pattern is unchanged) and the position covariance of the state at
        or before the capture time (its growth over the short IMU prediction is ignored).
        """
        tl = self.timeline
        j = bisect.bisect_right(tl.times, m.t) - 1
        if j < 0:
            return None
        try:
            nav = tl.predict_at(m.t, self.backend.estimate)
            P = self.backend.position_covariance(tl.chain[j])
        except (KeyError, RuntimeError, IndexError, ValueError):
            return None
        if nav is None or P is None:
            return None
        pose = nav.pose()
        if isinstance(m, PositionFix):
            arm = np.zeros(3) if m.lever_arm_body is None else np.asarray(m.lever_arm_body)
            pred = pose.transformFrom(arm)
            z, R = np.asarray(m.p_world), np.asarray(m.cov)
            sensor = "position_fix"
        else:
            pred = pose.translation()
            Rm = np.asarray(m.world_T_body)[:3, :3]
            z, R = np.asarray(m.world_T_body)[:3, 3], Rm @ np.asarray(m.cov)[3:, 3:] @ Rm.T
            sensor = "landmark_pose"
        nu = z - pred
        S = P + R
        try:
            nis = float(nu @ np.linalg.solve(S, nu))
        except np.linalg.LinAlgError:
            nis = float("inf")
        return Innovation(t=float(m.t), arrival=float(arrival_time(m)), sensor=sensor,
                          norm=float(np.linalg.norm(nu)), nis=nis, dof=3)

    def _not_yet(self, t: float) -> bool:
        # Future (IMU not there yet): wait; past the horizon: dropped (counted by the timeline).
        return not (t > self.timeline.imu_end + 1e-9)

    def _nearest_keyframe(self, t: float) -> float:
        tl = self.timeline
        t0 = tl.times[0] if tl.times else t
        dt = 1.0 / tl.cfg.keyframe_rate_hz
        return t0 + round((t - t0) / dt) * dt

    def _shift_forward(self, m: PositionFix) -> PositionFix | None:
        nav_cap = self.timeline.predict_at(m.t, self.estimate)
        nav_arr = self.timeline.predict_at(arrival_time(m), self.estimate)
        if nav_cap is None or nav_arr is None:
            return None
        shift = nav_arr.pose().translation() - nav_cap.pose().translation()
        return replace(m, p_world=np.asarray(m.p_world) + shift, t=arrival_time(m))

    # -- end ----------------------------------------------------------------
    def finish(self) -> tuple[list[float], list[StateEstimate], list[np.ndarray | None] | None]:
        self.flush()
        tl = self.timeline
        idx = list(tl.chain)
        times = [tl.state_time[i] for i in idx]
        if self.batch_factors is not None:
            initial = gtsam.Values()
            ests = self.backend.final_estimates(list(tl.state_time))
            for i, e in ests.items():
                initial.insert(F.X(i), e.nav.pose())
                initial.insert(F.V(i), e.nav.velocity())
                initial.insert(F.B(i), e.bias)
                for blk in self.blocks:
                    initial.insert(blk.key(i), blk.to_gtsam(e.block_value(blk)))
            result, covs, self.stats.batch = solve_run_graph(
                [self.batch_factors[h] for h in sorted(self.batch_factors)], initial, [F.X(i) for i in idx],
                max_iterations=self.cfg.smoother.lm_max_iterations, gate_quantile=self.cfg.fix_gate_quantile,
                outlier_rounds=self.cfg.batch_outlier_rounds, covariances=self.cfg.final_covariance)
            return times, [read_state(result, i, self.blocks) for i in idx], covs
        if hasattr(self.backend, "finalize"):
            self.backend.finalize()
        final = self.backend.final_estimates(idx)
        keep = [k for k, i in enumerate(idx) if i in final]
        covs = None
        if self.cfg.final_covariance:
            covs = [self.backend.position_covariance(idx[k]) for k in keep]
        return [times[k] for k in keep], [final[idx[k]] for k in keep], covs


def _prediction(run: _Run, t: float, with_cov: bool) -> NavPrediction | None:
    """The IMU prediction at t from the current estimate (None if the IMU does not reach t yet)."""
    tl = run.timeline
    nav = tl.predict_at(t, run.estimate)
    if nav is None:
        return None
    cov = None
    if with_cov:
        j = max(0, min(len(tl.times) - 1, int(np.searchsorted(tl.times, t, side="right")) - 1))
        cov = run.backend.position_covariance(tl.chain[j])
    return NavPrediction(t=float(t), world_T_body=nav.pose().matrix(), v_world=np.asarray(nav.velocity()),
                         cov_p=cov)


def screen_stream(stream: MeasurementStream) -> MeasurementStream:
    """The stream without duplicate fixes and without measurements the IMU cannot reach.

    Duplicate position fixes (same capture time and position: faults case B2) are dropped
    and counted; measurements captured before the first or after the last IMU sample
    (case B9d) are skipped and counted. Each becomes a fault event (docs/faults.md).
    """
    imu_t = np.asarray(stream.imu_t, float)
    if imu_t.size < 2:
        return stream
    fixes = [m for m in stream.measurements if isinstance(m, PositionFix)]
    others = [m for m in stream.measurements if not isinstance(m, PositionFix)]
    events: list[FaultEvent] = []
    kept, ev = drop_duplicate_fixes(fixes)
    if ev is not None:
        events.append(ev)
    kept, ev = split_fixes_outside(kept, float(imu_t[0]), float(imu_t[-1]))
    if ev is not None:
        events.append(ev)
    lo, hi = float(imu_t[0]), float(imu_t[-1])
    inside = [m for m in others if lo <= getattr(m, "t_from", m.t) and m.t <= hi]
    if len(inside) < len(others):
        n = len(others) - len(inside)
        out_t = [m.t for m in others if not (lo <= getattr(m, "t_from", m.t) and m.t <= hi)]
        events.append(FaultEvent(kind="outside_imu", t_start=min(out_t), t_end=max(out_t), count=n,
                                 detail=f"{n} measurement(s) captured outside the IMU span skipped"))
    if not events:
        return stream
    for e in events:
        warnings.warn(e.detail)
    keep = set(map(id, kept)) | set(map(id, inside))
    return replace(stream, measurements=tuple(m for m in stream.measurements if id(m) in keep),
                   faults=tuple(stream.faults) + tuple(events))


def _by_class(measurements: list) -> dict[type, list]:
    """The measurements grouped by their class, each group in the given order."""
    out: dict[type, list] = {}
    for m in measurements:
        out.setdefault(type(m), []).append(m)
    return out


def _with_block_means(prior, blocks, seen: list, t0: float):
    """The start prior with each block's start value from the measurements seen before
    the start (a measurement class's ``block_start_value(block, samples, prior, t0)``;
    None keeps the block's prior mean). Causal: only what arrived before the start."""
    means = dict(prior.block_means)
    by_cls = _by_class(seen)
    for blk in blocks:
        for cls, ms in by_cls.items():
            fn = getattr(cls, "block_start_value", None)
            if fn is not None and blk in getattr(cls, "blocks", ()):
                v = fn(blk, ms, prior, t0)
                if v is not None:
                    means[blk.letter] = v
    return replace(prior, block_means=means) if means != prior.block_means else prior


def run_blocks(stream: MeasurementStream, cfg: EstimatorConfig,
               frontends: tuple[FrameFrontend, ...] = ()) -> tuple[StateBlock, ...]:
    """The nuisance blocks of a run: those its measurements (and front-ends) declare,
    each replaced by ``cfg.blocks``' block of the same letter when there is one."""
    declared = {b.letter: b for b in blocks_of(stream.measurements)}
    for fe in frontends:
        for b in getattr(fe, "blocks", ()):
            declared.setdefault(b.letter, b)
    for b in cfg.blocks:
        if b.letter in declared:
            declared[b.letter] = b
    return tuple(declared[k] for k in sorted(declared))


def run_estimator(stream: MeasurementStream, cfg: EstimatorConfig, *, progress=None,
                  frontends: tuple[FrameFrontend, ...] = ()) -> RunResult:
    """Run one estimator over a stream in arrival order.

    Args:
        stream: IMU arrays and other measurements.
        cfg: estimator options (``cfg.mode`` picks the back-end).
        progress: optional callable(fraction) for progress reporting.
        frontends: image front-ends in the loop: each frame is processed at its
            capture time with the causal prediction, and the measurements it
            returns join the queue at their arrival times.

    Returns:
        RunResult with the final and (online modes) online trajectories.
    """
    wall0 = time.perf_counter()
    if cfg.mode is EstimatorMode.FILTER and cfg.init.anchor_first:
        # An EKF linearises once: the loose priors of anchor_first (yaw 0.5 rad)
        # made it diverge in yaw on some flights (survey seed 4: online 2.3 -> 4.5 m);
        # the filter starts at the window's last fix with the fitted prior instead.
        cfg = replace(cfg, init=replace(cfg.init, anchor_first=False))
    stream = screen_stream(stream)
    cfg, noise_est = apply_imu_noise(cfg, stream)
    run = _Run(cfg, run_blocks(stream, cfg, frontends))
    seq = itertools.count()
    # Queue of (arrival, capture, seq, measurement or (frontend, frame index)).
    queue: list = [(arrival_time(m), m.t, next(seq), m) for m in stream.measurements]
    for fe in frontends:
        queue += [(float(t), float(t), next(seq), (fe, k)) for k, t in enumerate(np.asarray(fe.frame_times, float))]
    heapq.heapify(queue)
    imu_t, gyro, accel = (np.asarray(stream.imu_t, float), np.asarray(stream.imu_gyro, float),
                          np.asarray(stream.imu_accel, float))
    if imu_t.size < 2:
        raise ValueError("the stream needs IMU samples")
    fed = 0
    started = False
    tl = run.timeline
    # start-up (vgnav.estimation.startup): when the graph starts, and the GSF's output before
    startup = Startup(cfg.init, imu_t, gyro, accel, cfg.imu.body_T_imu, 1.0 / tl.cfg.keyframe_rate_hz,
                      tl.cfg.attach_tolerance)

    def feed_until(t_end: float) -> None:
        nonlocal fed
        k = int(np.searchsorted(imu_t, t_end, side="right"))
        while fed < k:
            # Feed up to the first sample at/after the next keyframe, so that each
            # state is recorded online before the next one exists.
            end = k
            if started and tl.next_keyframe is not None:
                end = min(k, max(int(np.searchsorted(imu_t, tl.next_keyframe, side="left")) + 1, fed + 1))
                run.record_online()
            tl.add_imu(imu_t[fed:end], gyro[fed:end], accel[fed:end])
            fed = end
            if started:
                run.apply(tl.advance(run.estimate))
                _retry_pending()

    def _start(dec: StartDecision) -> None:
        nonlocal started
        t0, prior = dec.t0, dec.prior
        # The timeline starts at t0: keep the IMU from the sample covering t0 on.
        k0 = max(int(np.searchsorted(imu_t, t0, side="right")) - 1, 0)
        tl.reset_imu(imu_t[k0:fed], gyro[k0:fed], accel[k0:fed])
        pre = startup.pre_states(t0)  # the GSF's output before the start (heading not known yet)
        if cfg.mode.online:
            for s in pre:
                run.online_t.append(float(s.state.t))
                run.online_est.append(Startup.estimate_of(s))
                run.online_cov.append(s.state.cov_p if cfg.online_covariance else None)
                run.online_yaw_sigma.append(float(s.state.yaw_sigma))
                run.online_last_aid.append(float(s.last_aid))
        prior = _with_block_means(prior, run.blocks, startup.others, t0)
        run.prime_monitors(startup.others, t0)
        run.apply(tl.start(t0, prior))
        run.stats.t_init = float(pre[0].state.t) if pre else t0
        run.stats.t_online_start = float(startup.t_first) if pre else dec.t_newest
        started = True
        # the fixes / poses seen before the start aid the first states (through the prior)
        run.aid_times += [float(f.t) for f in startup.fixes + startup.poses]
        run.last_aid = max(run.last_aid, float(dec.t_newest))
        # Measurements already seen and not in the prior are used now, in capture order and
        # before the keyframes up to "now" exist (so none falls behind the horizon).
        for f in sorted(startup.fixes + startup.poses + startup.headings, key=lambda f: f.t):
            if f.t >= dec.attach_from and not run.attach(f):
                run.pending.append(f)
        run.apply(tl.advance(run.estimate))

    def _retry_pending() -> None:
        if not run.pending:
            return
        still = []
        for m in run.pending:
            if not run.attach(m):
                still.append(m)
        run.pending = still

    n_total = len(queue)
    n = 0
    while queue:
        a, _, _, m = heapq.heappop(queue)
        n += 1
        if started and a > tl.times[-1]:
            run.record_online()
        feed_until(a)
        if isinstance(m, tuple):
            fe, k = m
            k_next = int(np.searchsorted(imu_t, a, side="left"))
            if k_next < imu_t.size:
                feed_until(imu_t[k_next])  # the prediction needs the IMU sample covering the frame
            pred = _prediction(run, a, fe.wants_covariance) if started else None
            if pred is not None and k > 0 and getattr(fe, "wants_previous", False):
                prev = _prediction(run, float(fe.frame_times[k - 1]), False)
                pred = replace(pred, previous=prev)
            for out in fe.process(k, pred):
                heapq.heappush(queue, (max(arrival_time(out), a), out.t, next(seq), out))
            continue
        if not started:
            dec = startup.offer(m, fed)
            if dec is not None:
                _start(dec)
            continue
        if not run.attach(m):
            run.pending.append(m)
        if progress is not None and n % 200 == 0:
            progress(n / max(n_total, 1))
    if not started:
        dec = startup.at_end(fed)  # the heading never converged: the GSF's output, then one graph state
        if dec is None:
            raise ValueError("the estimator could not initialise: no usable position fix or landmark pose "
                             "(with motion, or an initial heading)")
        _start(dec)
    feed_until(imu_t[-1])
    run.record_online()
    run.stats.pending_dropped = len(run.pending)
    run.stats.rejected_old = tl.rejected_old
    if tl.rejected_old:
        warnings.warn(f"{tl.rejected_old} measurement(s) older than the {tl.cfg.horizon:.2f} s horizon were dropped")
    times, ests, covs = run.finish()
    pre = startup.pre_states(min(times) if times else np.inf)  # GSF output before the graph's start
    if pre:
        times = [float(p.state.t) for p in pre] + list(times)
        ests = [Startup.estimate_of(p) for p in pre] + list(ests)
        covs = None if covs is None else [p.state.cov_p for p in pre] + list(covs)
    final = _to_trajectory(times, ests, covs)
    order = np.argsort(times)
    bias = np.array([np.r_[ests[k].bias.accelerometer(), ests[k].bias.gyroscope()] for k in order]).reshape(-1, 6)
    online = None
    innov = tuple(run.innovations)
    cov_ok_final = None if final.cov_p is None else np.array([covariance_ok(c) for c in final.cov_p])
    faults = tuple(stream.faults) + tuple(run.faults) + (run.monitor.events() if run.monitor else ())
    resets = tuple(getattr(run.backend, "reset_times", ())) + tuple(run.reset_times)
    # fault case B8 (docs/faults.md), on the run's own attitude, start-up left out
    clock = check_run_fix_clock([m for m in stream.measurements if isinstance(m, PositionFix)], stream.imu_t,
                                stream.imu_accel, final.t, final.q_wxyz, bias[:, :3],
                                online_t=run.online_t if cfg.mode.online else None,
                                online_yaw_sigma=run.online_yaw_sigma)
    if clock is not None:  # fault case B8: flagged, not re-stamped (docs/faults.md)
        warnings.warn(f"{clock.detail}: the fixes' stamps disagree with the IMU clock (fault_time_offset)")
        faults += (clock,)
    # final: the GSF's pre-start states carry ``init``, the graph's (smoothed) ones do not
    yaw_final = None if not pre else np.r_[np.full(len(pre), np.inf), np.zeros(len(final.t) - len(pre))]
    health_final = health_track(final.t, np.array(run.aid_times), causal=False, cov_ok=cov_ok_final,
                                innovations=innov, faults=faults, resets=resets, yaw_sigma=yaw_final)
    health_online = None
    if cfg.mode.online:
        online = _to_trajectory(run.online_t, run.online_est, run.online_cov)
        order_o = np.argsort(run.online_t)
        yaw_sig = np.asarray(run.online_yaw_sigma, float)[order_o]
        cov_ok_on = None if online.cov_p is None else np.array([covariance_ok(c) for c in online.cov_p])
        last_aid = np.asarray(run.online_last_aid, float)[order_o]
        health_online = health_track(online.t, np.array(run.aid_times), causal=True, yaw_sigma=yaw_sig,
                                     cov_ok=cov_ok_on, innovations=innov, last_aid=last_aid, faults=faults,
                                     resets=resets)
    run.stats.states = len(tl.state_time)
    run.stats.rebuilds = getattr(run.backend, "rebuilds", 0)
    run.stats.filter_handover_s = getattr(run.backend, "handover_time", None)
    run.stats.resets = len(resets)
    run.stats.wall_time = time.perf_counter() - wall0
    return RunResult(mode=cfg.mode, final=final, online=online, stats=run.stats, final_bias=bias,
                     health_final=health_final, health_online=health_online, innovations=innov,
                     faults=faults, imu_noise=noise_est)
