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
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Callable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from vgnav.estimation import factors as F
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
    """

    keyframe_rate_hz: float = 5.0
    attach_tolerance: float = 2e-3
    split: bool = True
    horizon: float = 5.0
    blocks: tuple[StateBlock, ...] = ()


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

    def add_imu(self, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Append IMU samples (times strictly after the buffered ones)."""
        t = np.asarray(t, float).reshape(-1)
        if t.size == 0:
            return
        if self._imu_t.size and t[0] <= self._imu_t[-1]:
            raise ValueError("IMU samples must arrive in increasing time")
        self._imu_t = np.concatenate([self._imu_t, t])
        self._imu_g = np.vstack([self._imu_g, np.asarray(gyro, float).reshape(-1, 3)])
        self._imu_a = np.vstack([self._imu_a, np.asarray(accel, float).reshape(-1, 3)])
        self._trim_imu()

    def _trim_imu(self) -> None:
        keep_from = (self.times[-1] if self.times else self.imu_end) - self.cfg.horizon - 2.0
        k = int(np.searchsorted(self._imu_t, keep_from)) - 1
        if k > 1000:
            self._imu_t, self._imu_g, self._imu_a = self._imu_t[k:], self._imu_g[k:], self._imu_a[k:]

    def preintegrate(self, ta: float, tb: float, bias: gtsam.imuBias.ConstantBias
                     ) -> gtsam.PreintegratedCombinedMeasurements:
        """Preintegrate the buffered IMU over [ta, tb] (zero-order hold per sample)."""
        pim = gtsam.PreintegratedCombinedMeasurements(self.params, bias)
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
            if dt > 1e-12:
                pim.integrateMeasurement(self._imu_a[k], self._imu_g[k], dt)
        return pim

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

    def _link(self, upd: GraphUpdate, a: int, b: int, est_a: StateEstimate) -> gtsam.NavState:
        """IMU (+ nuisance random-walk) factors a->b; returns the IMU prediction of b."""
        ta, tb = self.state_time[a], self.state_time[b]
        pim = self.preintegrate(ta, tb, est_a.bias)
        hs = [self.add_factor(upd, F.imu_factor(a, b, pim))]
        for blk in self.cfg.blocks:
            hs.append(self.add_factor(upd, blk.between_factor(a, b, tb - ta)))
        self._imu_handle[(a, b)] = hs
        return pim.predict(est_a.nav, est_a.bias)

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
        self._insert_values(upd, i, nav, StateEstimate(nav, gtsam.imuBias.ConstantBias()))
        dt = 1.0 / self.cfg.keyframe_rate_hz
        self._t_start, self._n_keyframe = t, 1
        self.next_keyframe = t + dt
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
        """Create every keyframe state that the buffered IMU now covers."""
        upd = GraphUpdate()
        if not self.chain:
            return upd
        dt = 1.0 / self.cfg.keyframe_rate_hz
        predicted: dict[int, StateEstimate] = {}

        def est(i: int) -> StateEstimate:  # states created in this call are not in the backend yet
            return predicted[i] if i in predicted else estimate(i)

        while self.next_keyframe is not None and self.next_keyframe <= self.imu_end + 1e-9:
            t = self.next_keyframe
            if t > self.times[-1] + self.cfg.attach_tolerance:
                i, u = self._append(t, est)
                predicted[i] = StateEstimate(gtsam.NavState(u.values.atPose3(X(i)), u.values.atVector(V(i))),
                                             u.values.atConstantBias(B(i)),
                                             {blk.letter: blk.read(u.values, i) for blk in self.cfg.blocks})
                upd.merge(u)
            self._n_keyframe += 1
            self.next_keyframe = self._t_start + self._n_keyframe * dt
        return upd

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
        return self.preintegrate(ts, t, est.bias).predict(est.nav, est.bias)

    def state_at(self, t: float, estimate: EstimateFn) -> tuple[int | None, GraphUpdate]:
        """The state at time ``t``, creating it if needed.

        Returns (None, empty) when ``t`` lies before the horizon or the first
        state, or after the buffered IMU (the caller must retry later).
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
            return self._append(t, estimate)
        a, b = self.chain[j - 1], self.chain[j]
        est_a = estimate(a)
        i = self._new_index()
        self.state_time[i] = t
        nav = self._link(upd, a, i, est_a)
        self._insert_values(upd, i, nav, est_a)
        if self.cfg.split:
            upd.removed += self._imu_handle.pop((a, b))
            self._link(upd, i, b, est_a)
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
