"""State timeline: when states exist, and the graph changes that follow.

The timeline owns the IMU buffer and the list of states (index, time). It
creates a state at every keyframe time (fixed rate) and wherever a
measurement needs one (a camera frame, a delayed fix captured between two
states), and it emits :class:`GraphUpdate` objects — new factors with
handles, initial values, timestamps, handles of factors to remove — that any
backend applies. Two ways to put a state between existing states a < t < b:

* ``split`` (smoothers): remove the IMU factor a->b and add a->t, t->b. Exact.
* ghost (filter, whose past is already absorbed): add only a->t, so the new
  state is a leaf predicted from a. This ignores the small correlation of the
  shared IMU samples in [a, t] with b; with keyframes 0.2 s apart it is negligible.

Initial values of new states are IMU predictions from the backend's current
estimate of the preceding state (the ``estimate`` callback).

IMU gaps: consecutive buffered samples further apart than
:func:`vgnav.estimation.imu_quality.gap_threshold` (5 median intervals, at least
0.05 s) bound a gap. No keyframe state is created inside it; states are put at
its two samples instead, and the IMU factor between them integrates the
zero-order hold of the sample before the gap in sub-steps with the loosened
noise densities of :class:`TimelineConfig` (any factor overlapping a gap does;
across a gap longer than the horizon the factor starts at the newest state before it),
so the chain across the gap stays well-posed but says only "roughly constant
velocity" there. A measurement captured inside a gap gets its own state (a split
of the gap factor) while the state before the gap is within the horizon; inside
a longer gap it is rejected as too old. See docs/estimation.md, "IMU data quality".
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field, replace
from typing import Callable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from vgnav.estimation import factors as F
from vgnav.estimation.imu_noise import scale_at, scaled_noise
from vgnav.estimation.imu_quality import GAP_FACTOR, GAP_MIN_S, gap_threshold
from vgnav.sensors.base import StateBlock


@dataclass(frozen=True)
class TimelineConfig:
    """Options of the state timeline.

    Attributes:
        keyframe_rate_hz: rate of the fixed keyframe schedule [Hz].
        attach_tolerance: a measurement within this of a state attaches to it [s].
        split: insert states by splitting IMU factors (smoothers) or as ghosts (filter).
        horizon: measurements captured earlier than newest_state_time - horizon are rejected [s].
        blocks: nuisance-state blocks carried by every state (prior on the first state,
            random walk between consecutive states), e.g. the barometer bias.
        gap_factor, gap_min: two consecutive IMU samples further apart than
            ``max(gap_factor x median sample interval, gap_min)`` [-, s] bound a gap
            (the rule of :mod:`vgnav.estimation.imu_quality`).
        loosen_gaps: integrate an IMU factor that overlaps a gap with the noise densities
            below (each at least the IMU's own); False: with the IMU's own noise (the
            plain zero-order hold, overconfident across a long gap).
        gap_accel_density: accelerometer noise density across a gap [m/s^2/sqrt(Hz)],
            i.e. a velocity random walk [m/s/sqrt(s)]: 10 s of gap give sigma_v ~ 9.5 m/s,
            sigma_p ~ 55 m (before the attitude's share).
        gap_gyro_density: gyroscope noise density across a gap about the body's x and y
            axes (roll, pitch) [rad/s/sqrt(Hz)] (10 s: ~0.03 rad): small, because the hold keeps
            the attitude level and a tilt uncertainty would turn gravity into position error
            that a filter, linearising once, wrongly corrects as tilt after the gap.
        gap_yaw_density: the same about the body's up axis (yaw) [rad/s/sqrt(Hz)]: a
            vehicle may turn during a gap (10 s: ~0.95 rad).
        gap_step: the zero-order hold over a gap is integrated in steps of at most this [s].
        gap_level_hold: across a gap hold only the last sample's rate about the world
            vertical (from the attitude estimate at the gap): a turn goes on, roll and pitch
            rates are not held; False: the whole sample.
        noise_schedule: causal IMU white-noise scales ((t_from [s], gyro scale, accel scale), ...),
            increasing t_from (:attr:`vgnav.estimation.imu_noise.ImuNoiseEstimate.schedule`): an
            IMU factor starting at ta integrates with the densities times the entry in force at
            ta; () = the densities as given.
    """

    keyframe_rate_hz: float = 5.0
    attach_tolerance: float = 2e-3
    split: bool = True
    horizon: float = 5.0
    blocks: tuple[StateBlock, ...] = ()
    gap_factor: float = GAP_FACTOR
    gap_min: float = GAP_MIN_S
    loosen_gaps: bool = True
    gap_accel_density: float = 3.0
    gap_gyro_density: float = 0.01
    gap_yaw_density: float = 0.3
    gap_step: float = 0.01
    gap_level_hold: bool = True
    noise_schedule: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        for name in ("gap_factor", "gap_min", "gap_accel_density", "gap_gyro_density", "gap_yaw_density", "gap_step"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"TimelineConfig.{name} must be a positive number, got {v!r}")


@dataclass
class GraphUpdate:
    """One batch of graph changes for a backend.

    Attributes:
        factors: (handle, factor) pairs to add.
        values: initial values of new keys.
        timestamps: key -> time [s] of every new key (fixed-lag bookkeeping).
        removed: handles of factors to remove.
        new_states: indices of the states created by this update.
    """

    factors: list[tuple[int, gtsam.NonlinearFactor]] = field(default_factory=list)
    values: gtsam.Values = field(default_factory=gtsam.Values)
    timestamps: dict[int, float] = field(default_factory=dict)
    removed: list[int] = field(default_factory=list)
    new_states: list[int] = field(default_factory=list)

    def empty(self) -> bool:
        return not (self.factors or self.removed or self.timestamps)

    def merge(self, other: "GraphUpdate") -> None:
        """Append ``other``; a removal of a factor still pending here cancels it."""
        gone = set(other.removed)
        mine = {h for h, _ in self.factors}
        self.factors = [(h, f) for h, f in self.factors if h not in gone] + other.factors
        self.values.insert(other.values)
        self.timestamps.update(other.timestamps)
        self.removed += [h for h in other.removed if h not in mine]
        self.new_states += other.new_states


@dataclass(frozen=True)
class StateEstimate:
    """Estimate of one state: NavState (pose + world velocity), IMU bias, nuisance blocks.

    ``nuisance`` maps a block letter to its value (float or vector); a block absent
    from it takes the block's prior mean.
    """

    nav: gtsam.NavState
    bias: gtsam.imuBias.ConstantBias
    nuisance: dict = field(default_factory=dict)

    def block_value(self, block: StateBlock):
        """This state's value of ``block`` (its prior mean when unknown)."""
        v = self.nuisance.get(block.letter)
        return block.zero_value() if v is None else v


#: Callback giving the backend's current estimate of a state index.
EstimateFn = Callable[[int], StateEstimate]


class StateTimeline:
    """IMU buffer + chain of states; produces :class:`GraphUpdate` s."""

    def __init__(self, cfg: TimelineConfig, imu: F.ImuModelConfig) -> None:
        self.cfg = cfg
        self.params = F.preintegration_params(imu)
        self._imu_model = imu
        self._scheduled: dict[int, gtsam.PreintegrationCombinedParams] = {}  # noise_schedule entry -> params
        self._R_bs = np.eye(3) if imu.body_T_imu is None else np.asarray(imu.body_T_imu, float)[:3, :3]
        self.gap_params = self.params
        if cfg.loosen_gaps:
            self.gap_params = F.preintegration_params(imu)
            k, n = imu.noise_inflation, imu.noise
            acc = max(k * n.accel_noise_density, cfg.gap_accel_density)
            own = k * n.gyro_noise_density
            body_cov = np.diag([max(own, cfg.gap_gyro_density)] * 2 + [max(own, cfg.gap_yaw_density)]) ** 2
            self.gap_params.setAccelerometerCovariance(np.eye(3) * acc ** 2)
            self.gap_params.setGyroscopeCovariance(self._R_bs.T @ body_cov @ self._R_bs)  # body (FLU) -> IMU frame
        self.gaps: list[tuple[float, float]] = []  # IMU gaps (t_a, t_b) in the buffer, sorted
        self._gap_thr = np.inf
        self._gap_thr_n = 0  # buffer size when the gap threshold was last measured
        self._imu_t = np.empty(0)
        self._imu_g = np.empty((0, 3))
        self._imu_a = np.empty((0, 3))
        self.times: list[float] = []      # chain state times, sorted
        self.chain: list[int] = []        # chain state indices, in time order
        self.state_time: dict[int, float] = {}
        self.ghosts: dict[int, float] = {}
        self._next_index = 0
        self._next_handle = 0
        self._imu_handle: dict[tuple[int, int], list[int]] = {}  # (a, b) -> handles of IMU (+ block) factors
        self.next_keyframe: float | None = None
        self._t_start = 0.0
        self._n_keyframe = 0  # keyframe k is at t_start + k / rate (no accumulated rounding)
        self.rejected_old = 0

    # -- IMU ----------------------------------------------------------------
    @property
    def imu_end(self) -> float:
        """Time of the newest IMU sample [s] (-inf before any)."""
        return float(self._imu_t[-1]) if self._imu_t.size else -np.inf

    def reset_imu(self, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Replace the IMU buffer (before :meth:`start`)."""
        self._imu_t = np.asarray(t, float).reshape(-1).copy()
        self._imu_g = np.asarray(gyro, float).reshape(-1, 3).copy()
        self._imu_a = np.asarray(accel, float).reshape(-1, 3).copy()
        self.gaps = []
        self._gap_thr_n = 0
        self._find_gaps(0)

    def add_imu(self, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Append IMU samples (times strictly after the buffered ones)."""
        t = np.asarray(t, float).reshape(-1)
        if t.size == 0:
            return
        if self._imu_t.size and t[0] <= self._imu_t[-1]:
            raise ValueError("IMU samples must arrive in increasing time")
        first_new = max(self._imu_t.size - 1, 0)  # the interval joining old and new samples counts
        self._imu_t = np.concatenate([self._imu_t, t])
        self._imu_g = np.vstack([self._imu_g, np.asarray(gyro, float).reshape(-1, 3)])
        self._imu_a = np.vstack([self._imu_a, np.asarray(accel, float).reshape(-1, 3)])
        self._find_gaps(first_new)
        self._trim_imu()

    def _find_gaps(self, k0: int) -> None:
        """Record the gaps among the buffered sample intervals from sample ``k0`` on."""
        ts = self._imu_t
        if ts.size < 2:
            return
        # the median interval is re-measured while the buffer is short and then whenever it
        # has grown by a tenth (a median over the whole buffer at every call was 6 % of a
        # batch run's driver time)
        n_seen = self._gap_thr_n
        if ts.size < 200 or ts.size > 1.1 * n_seen or ts.size < 0.5 * n_seen:
            self._gap_thr = gap_threshold(float(np.median(np.diff(ts))), self.cfg.gap_factor, self.cfg.gap_min)
            self._gap_thr_n = ts.size
        d = np.diff(ts[k0:])
        for k in np.flatnonzero(d > self._gap_thr):
            self.gaps.append((float(ts[k0 + k]), float(ts[k0 + k + 1])))

    def _trim_imu(self) -> None:
        keep_from = (self.times[-1] if self.times else self.imu_end) - self.cfg.horizon - 2.0
        k = int(np.searchsorted(self._imu_t, keep_from)) - 1
        if k > 1000:
            self._imu_t, self._imu_g, self._imu_a = self._imu_t[k:], self._imu_g[k:], self._imu_a[k:]
            t_first = self._imu_t[0]
            self.gaps = [g for g in self.gaps if g[1] > t_first]

    def overlaps_gap(self, ta: float, tb: float) -> bool:
        """True when [ta, tb] overlaps an IMU gap of the buffer."""
        return any(ga < tb - 1e-9 and gb > ta + 1e-9 for ga, gb in self.gaps)

    def _gap_bounds(self, after: float, before: float, limit: float = np.inf) -> list[float]:
        """Times of the gap samples to put states at, in order: gaps starting before ``before``
        and ending after the state at ``after``; boundary times in (after + tol, limit).

        The sample before a gap gets a state only when the gap is shorter than the
        horizon: a state older than the back-end's window when it is created would be
        marginalised before its estimate could be read. Across a longer gap the factor
        starts at the newest state before it.
        """
        tol = self.cfg.attach_tolerance
        out: list[float] = []
        for ga, gb in self.gaps:
            if gb <= after + tol or ga >= before:
                continue
            for tg in ((ga, gb) if gb - ga < self.cfg.horizon else (gb,)):
                if after + tol < tg < limit:
                    out.append(tg)
                    after = tg
        return out

    def preintegrate(self, ta: float, tb: float, bias: gtsam.imuBias.ConstantBias,
                     world_R_a: np.ndarray | None = None) -> gtsam.PreintegratedCombinedMeasurements:
        """Preintegrate the buffered IMU over [ta, tb] (zero-order hold per sample).

        An interval overlapping an IMU gap is integrated with :attr:`gap_params` (the
        loosened noise), the hold across the gap in steps of at most ``gap_step``;
        ``world_R_a`` (the attitude at ``ta``, 3x3) gives the world vertical for the
        level hold (default: the body's z axis).
        """
        gap = self.overlaps_gap(ta, tb)
        starts = {ga for ga, _ in self.gaps} if gap else set()
        pim = gtsam.PreintegratedCombinedMeasurements(self.gap_params if gap else self.params_at(ta), bias)
        ts = self._imu_t
        if ts.size == 0 or ta < ts[0] - 1e-9 or tb > ts[-1] + 1e-9:
            raise ValueError(f"IMU buffer [{ts[0] if ts.size else None}, {self.imu_end}] "
                             f"does not cover [{ta}, {tb}]")
        k0 = max(int(np.searchsorted(ts, ta, side="right")) - 1, 0)
        k1 = int(np.searchsorted(ts, tb, side="left"))
        for k in range(k0, max(k1, k0 + 1)):
            lo = max(ts[k], ta)
            hi = min(ts[k + 1], tb) if k + 1 < ts.size else tb
            dt = hi - lo
            if dt <= 1e-12:
                continue
            if gap and k + 1 < ts.size and float(ts[k]) in starts:  # the hold across a gap
                n = int(np.ceil(dt / self.cfg.gap_step))
                up = None
                if world_R_a is not None:
                    up = (np.asarray(world_R_a, float) @ pim.deltaRij().matrix())[2, :]  # world z in the body
                w = self._gap_gyro(self._imu_g[k], up)
                for _ in range(n):
                    pim.integrateMeasurement(self._imu_a[k], w, dt / n)
            else:
                pim.integrateMeasurement(self._imu_a[k], self._imu_g[k], dt)
        return pim

    def params_at(self, ta: float) -> gtsam.PreintegrationCombinedParams:
        """Preintegration parameters of a factor starting at ``ta`` [s] (``noise_schedule``)."""
        if not self.cfg.noise_schedule:
            return self.params
        k, sg, sa = scale_at(self.cfg.noise_schedule, ta)
        if k not in self._scheduled:
            imu = replace(self._imu_model, noise=scaled_noise(self._imu_model.noise, sg, sa))
            self._scheduled[k] = F.preintegration_params(imu)
        return self._scheduled[k]

    def _gap_gyro(self, w: np.ndarray, up_body: np.ndarray | None) -> np.ndarray:
        """The rate held across a gap (``gap_level_hold``): the sample's component about
        the world vertical only (a turn goes on, the attitude is otherwise held: a
        transient roll or pitch rate held for seconds would tilt the prediction without
        bound). ``up_body``: the world vertical in the body frame (None: body z)."""
        if not self.cfg.gap_level_hold:
            return w
        u = np.array([0.0, 0.0, 1.0]) if up_body is None else np.asarray(up_body, float)
        u_s = self._R_bs.T @ (u / np.linalg.norm(u))  # in the IMU frame
        return float(np.dot(w, u_s)) * u_s

    # -- states -------------------------------------------------------------
    def _new_index(self) -> int:
        i = self._next_index
        self._next_index += 1
        return i

    def _handle(self) -> int:
        h = self._next_handle
        self._next_handle += 1
        return h

    def add_factor(self, upd: GraphUpdate, factor: gtsam.NonlinearFactor) -> int:
        """Add a factor to ``upd`` and return its handle."""
        h = self._handle()
        upd.factors.append((h, factor))
        return h

    def _link(self, upd: GraphUpdate, a: int, b: int, est_a: StateEstimate,
              nav_a: gtsam.NavState | None = None) -> gtsam.NavState:
        """IMU (+ nuisance random-walk) factors a->b; returns the IMU prediction of b.

        ``nav_a``: the estimate of a's pose (default ``est_a.nav``; its attitude sets the
        level hold across a gap)."""
        ta, tb = self.state_time[a], self.state_time[b]
        nav_a = est_a.nav if nav_a is None else nav_a
        pim = self.preintegrate(ta, tb, est_a.bias, nav_a.attitude().matrix())
        hs = [self.add_factor(upd, F.imu_factor(a, b, pim))]
        for blk in self.cfg.blocks:
            hs.append(self.add_factor(upd, blk.between_factor(a, b, tb - ta)))
        self._imu_handle[(a, b)] = hs
        return pim.predict(nav_a, est_a.bias)

    def _insert_values(self, upd: GraphUpdate, i: int, nav: gtsam.NavState, est: StateEstimate) -> None:
        t = self.state_time[i]
        upd.values.insert(X(i), nav.pose())
        upd.values.insert(V(i), nav.velocity())
        upd.values.insert(B(i), est.bias)
        keys = [X(i), V(i), B(i)]
        for blk in self.cfg.blocks:
            upd.values.insert(blk.key(i), blk.to_gtsam(est.block_value(blk)))
            keys.append(blk.key(i))
        for k in keys:
            upd.timestamps[k] = t
        upd.new_states.append(i)

    def start(self, t: float, prior: F.StatePrior) -> GraphUpdate:
        """Create the first state at ``t`` with its priors."""
        if self.chain:
            raise RuntimeError("timeline already started")
        upd = GraphUpdate()
        i = self._new_index()
        self.state_time[i] = t
        self.times.append(t)
        self.chain.append(i)
        for f in prior_graph_factors(i, prior, self.cfg.blocks):
            self.add_factor(upd, f)
        nav = gtsam.NavState(gtsam.Pose3(prior.world_T_body), np.asarray(prior.v_world, float))
        self._insert_values(upd, i, nav, StateEstimate(nav, gtsam.imuBias.ConstantBias(),
                                                       dict(prior.block_means)))
        dt = 1.0 / self.cfg.keyframe_rate_hz
        self._t_start, self._n_keyframe = t, 1
        self.next_keyframe = t + dt
        return upd

    def _append_many(self, ts: list[float], estimate: EstimateFn) -> GraphUpdate:
        """Append states at ``ts`` (increasing), each predicted from the one before."""
        upd = GraphUpdate()
        predicted: dict[int, StateEstimate] = {}

        def est(i: int) -> StateEstimate:  # states created in this call are not in the backend yet
            return predicted[i] if i in predicted else estimate(i)

        for t in ts:
            i, u = self._append(t, est)
            predicted[i] = StateEstimate(gtsam.NavState(u.values.atPose3(X(i)), u.values.atVector(V(i))),
                                         u.values.atConstantBias(B(i)),
                                         {blk.letter: blk.read(u.values, i) for blk in self.cfg.blocks})
            upd.merge(u)
        return upd

    def _append(self, t: float, estimate: EstimateFn) -> tuple[int, GraphUpdate]:
        a = self.chain[-1]
        est_a = estimate(a)
        upd = GraphUpdate()
        i = self._new_index()
        self.state_time[i] = t
        self.times.append(t)
        self.chain.append(i)
        nav = self._link(upd, a, i, est_a)
        self._insert_values(upd, i, nav, est_a)
        return i, upd

    def advance(self, estimate: EstimateFn) -> GraphUpdate:
        """Create every keyframe state that the buffered IMU now covers.

        Keyframes inside an IMU gap are skipped; the gap's two samples get states instead.
        """
        if not self.chain:
            return GraphUpdate()
        dt = 1.0 / self.cfg.keyframe_rate_hz
        tol = self.cfg.attach_tolerance
        targets: list[float] = []
        last = self.times[-1]
        while self.next_keyframe is not None and self.next_keyframe <= self.imu_end + 1e-9:
            t = self.next_keyframe
            for tg in self._gap_bounds(last, t + tol):
                targets.append(tg)
                last = tg
            if t > last + tol:
                targets.append(t)
                last = t
            self._n_keyframe += 1
            self.next_keyframe = self._t_start + self._n_keyframe * dt
        return self._append_many(targets, estimate)

    def predict_at(self, t: float, estimate: EstimateFn) -> gtsam.NavState | None:
        """IMU prediction of the body state at ``t`` from the chain state at or before it.

        None when ``t`` precedes the first state or the buffered IMU does not reach it.
        """
        j = bisect.bisect_right(self.times, t) - 1
        if j < 0 or t > self.imu_end + 1e-9:
            return None
        s = self.chain[j]
        est = estimate(s)
        ts = self.state_time[s]
        if t - ts < 1e-9:
            return est.nav
        return self.preintegrate(ts, t, est.bias, est.nav.attitude().matrix()).predict(est.nav, est.bias)

    def state_at(self, t: float, estimate: EstimateFn) -> tuple[int | None, GraphUpdate]:
        """The state at time ``t``, creating it if needed.

        Returns (None, empty) when ``t`` lies before the horizon or the first
        state, or inside an IMU gap whose state before it lies before the horizon
        (both counted in ``rejected_old``), or after the buffered IMU (the caller
        must retry later).
        """
        upd = GraphUpdate()
        if not self.chain or t > self.imu_end + 1e-9:
            return None, upd
        tol = self.cfg.attach_tolerance
        j = bisect.bisect_left(self.times, t)
        for c in (j - 1, j):
            if 0 <= c < len(self.times) and abs(self.times[c] - t) <= tol:
                return self.chain[c], upd
        old = self.times[-1] - self.cfg.horizon
        self.ghosts = {g: tg for g, tg in self.ghosts.items() if tg >= old}  # bounded: recent ghosts only
        for g, tg in self.ghosts.items():
            if abs(tg - t) <= tol:
                return g, upd
        if t < self.times[0] or t < self.times[-1] - self.cfg.horizon:
            self.rejected_old += 1
            return None, upd
        if j == len(self.times):
            bounds = self._gap_bounds(self.times[-1], t, t - tol)  # an IMU gap before t: states at its samples
            if not bounds:
                return self._append(t, estimate)
            upd = self._append_many(bounds + [t], estimate)
            return self.chain[-1], upd
        a, b = self.chain[j - 1], self.chain[j]
        ta = self.state_time[a]
        if ta < self.times[-1] - self.cfg.horizon and self.overlaps_gap(ta, self.state_time[b]):
            # inside a long IMU gap whose first state has left the back-end's window
            self.rejected_old += 1
            return None, upd
        est_a = estimate(a)
        i = self._new_index()
        self.state_time[i] = t
        nav = self._link(upd, a, i, est_a)
        self._insert_values(upd, i, nav, est_a)
        if self.cfg.split:
            upd.removed += self._imu_handle.pop((a, b))
            self._link(upd, i, b, est_a, nav)
            self.times.insert(j, t)
            self.chain.insert(j, i)
        else:
            self.ghosts[i] = t
        return i, upd


def prior_graph_factors(i: int, prior: F.StatePrior, blocks: tuple[StateBlock, ...] = ()
                        ) -> list[gtsam.NonlinearFactor]:
    """The prior factors of the first state as a list."""
    g = F.prior_factors(i, prior, blocks)
    return [g.at(k) for k in range(g.size())]
