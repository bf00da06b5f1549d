"""Smoother back-ends that apply :class:`GraphUpdate` s: iSAM2, fixed-lag, batch.

All of them take the same factors from the timeline. GTSAM 4.3 pitfalls
handled here (see docs/estimation.md):

* the default Cholesky factorisation throws "Indeterminant linear system" on
  solvable IMU graphs: iSAM2 uses QR, batch LM uses MULTIFRONTAL_QR;
* after an exception an ISAM2 object keeps throwing: it is rebuilt from the
  last good estimate and the retained factors.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from vgnav.estimation.timeline import GraphUpdate, StateEstimate
from vgnav.sensors.base import StateBlock


@dataclass(frozen=True)
class SmootherConfig:
    """Options shared by the smoothers.

    Attributes:
        lag: fixed-lag window [s] (None: full iSAM2, keeps every state).
        relinearize_threshold: iSAM2 relinearisation threshold (tangent units).
        relinearize_skip: iSAM2 relinearisation period in updates.
        lm_max_iterations: batch Levenberg-Marquardt iterations.
        cache_covariances: fixed-lag: store each state's position covariance as it
            leaves the window (one marginalCovariance per state, ~1 ms).
        max_speed: a new state faster than this [m/s] (or with a non-finite or
            beyond-1e7-m estimate) means the incremental solution has diverged (a
            Gauss-Newton step from a poor linearisation point, e.g. in long dead
            reckoning): the back-end is reset from a damped Levenberg-Marquardt solve
            of its retained factors and the reset is logged. 340 m/s (speed of sound)
            is above any vehicle vgnav targets.
    """

    lag: float | None = None
    relinearize_threshold: float = 0.1
    relinearize_skip: int = 10
    lm_max_iterations: int = 50
    cache_covariances: bool = True
    max_speed: float = 340.0


def isam2_params(cfg: SmootherConfig, blocks: tuple[StateBlock, ...] = ()) -> gtsam.ISAM2Params:
    """ISAM2 parameters with QR factorisation and per-type relinearisation thresholds.

    Nuisance blocks bring their own thresholds, scaled like the core's
    (``relinearize_threshold / 0.1``: the default leaves them as declared).
    """
    p = gtsam.ISAM2Params()
    p.setFactorization("QR")
    p.relinearizeSkip = cfg.relinearize_skip
    thr = gtsam.ISAM2ThresholdMap()
    k = cfg.relinearize_threshold  # [m] and [m/s]; rotations 1/10 of it [rad]
    thr.insert(("x", np.r_[np.full(3, 0.1 * k), np.full(3, k)]))
    thr.insert(("v", np.full(3, k)))
    thr.insert(("b", np.full(6, k * 1e-2)))  # biases move little: own, tighter threshold
    for blk in blocks:
        thr.insert((blk.letter, np.full(blk.dim, blk.relinearize_threshold * k / 0.1)))
    p.setRelinearizeThreshold(thr)
    return p


def read_state(values: gtsam.Values, i: int, blocks: tuple[StateBlock, ...] = ()) -> StateEstimate:
    """StateEstimate of index i from a Values (with each of ``blocks`` present there)."""
    nuisance = {b.letter: b.read(values, i) for b in blocks if values.exists(b.key(i))}
    return StateEstimate(gtsam.NavState(values.atPose3(X(i)), values.atVector(V(i))),
                         values.atConstantBias(B(i)), nuisance)


def position_covariance_world(pose: gtsam.Pose3, pose_cov: np.ndarray) -> np.ndarray:
    """World-frame position covariance from a Pose3 marginal ([rot, trans] body tangent)."""
    R = pose.rotation().matrix()
    return R @ pose_cov[3:, 3:] @ R.T


def yaw_sigma_world(pose: gtsam.Pose3, pose_cov: np.ndarray) -> float:
    """Standard deviation of the rotation about world up [rad] from a Pose3 marginal.

    The body-tangent rotation covariance maps to world axes as ``R C R^T`` (a right
    perturbation ``R Exp(w)`` equals ``Exp(R w) R``); its (up, up) entry is the yaw variance.
    """
    R = pose.rotation().matrix()
    c = R @ np.asarray(pose_cov)[:3, :3] @ R.T
    return float(np.sqrt(c[2, 2])) if c[2, 2] >= 0 else float("nan")


class IncrementalBackend:
    """iSAM2 (full history) or GTSAM's IncrementalFixedLagSmoother (``cfg.lag``)."""

    def __init__(self, cfg: SmootherConfig, blocks: tuple[StateBlock, ...] = ()) -> None:
        self.cfg = cfg
        self.blocks = tuple(blocks)
        self._handle_index: dict[int, int] = {}
        self._handle_factor: dict[int, gtsam.NonlinearFactor] = {}
        self._cache: dict[int, StateEstimate] = {}   # estimates of marginalised states
        self._cache_cov: dict[int, np.ndarray] = {}  # their world position covariances
        self._key_time: dict[int, float] = {}
        self._newest = -np.inf
        self._updates_since_prune = 0
        self._values = gtsam.Values()                 # last good estimate (for rebuilds)
        self._live_cache: dict[int, StateEstimate] = {}  # estimates read since the last solver change
        self._live_marginals: dict[int, np.ndarray] = {}  # pose marginals read since then
        self.rebuilds = 0
        self.reset_times: list[float] = []            # newest state time of each divergence reset [s]
        self._make()

    def _make(self) -> None:
        if self.cfg.lag is None:
            self._solver = gtsam.ISAM2(isam2_params(self.cfg, self.blocks))
        else:
            self._solver = gtsam.IncrementalFixedLagSmoother(self.cfg.lag, isam2_params(self.cfg, self.blocks))

    @property
    def _isam(self) -> gtsam.ISAM2:
        return self._solver if self.cfg.lag is None else self._solver.getISAM2()

    def _solver_changed(self) -> None:
        """Forget the estimates and marginals read from the solver's previous state."""
        self._live_cache.clear()
        self._live_marginals.clear()

    def _expiring(self, newest: float) -> list[int]:
        if self.cfg.lag is None:
            return []
        return [k for k, t in self._key_time.items() if t < newest - self.cfg.lag]

    def update(self, upd: GraphUpdate) -> None:
        """Apply one update (new factors/values, removals)."""
        if upd.empty():
            return
        self._solver_changed()
        self._newest = max([self._newest, *upd.timestamps.values()])
        newest = self._newest
        # Cache estimates of states about to leave the fixed-lag window.
        for k in self._expiring(newest):
            sym = gtsam.Symbol(k)
            if chr(sym.chr()) == "x":
                i = sym.index()
                keys = [X(i), V(i), B(i)] + [b.key(i) for b in self.blocks if b.key(i) in self._key_time]
                self._cache[i] = read_state(self._estimate_keys(keys), i, self.blocks)
                if self.cfg.cache_covariances:
                    cov = self.position_covariance(i)
                    if cov is not None:
                        self._cache_cov[i] = cov
        graph = gtsam.NonlinearFactorGraph()
        for _, f in upd.factors:
            graph.add(f)
        remove = [self._handle_index.pop(h) for h in upd.removed if h in self._handle_index]
        for h in upd.removed:
            self._handle_factor.pop(h, None)
        try:
            if self.cfg.lag is None:
                res = self._solver.update(graph, upd.values, remove)
            else:
                stamps = {k: float(t) for k, t in upd.timestamps.items()}
                self._solver.update(graph, upd.values, stamps, remove)
                res = self._solver.getISAM2Result()
        except (RuntimeError, IndexError) as exc:  # GTSAM's exceptions arrive as these
            warnings.warn(f"iSAM2 update failed ({exc}); rebuilding from the last good estimate")
            self._rebuild(upd)
            return
        self._solver_changed()  # the expiring states' reads above saw the solver before this update
        for (h, f), idx in zip(upd.factors, res.getNewFactorsIndices()):
            self._handle_index[h] = int(idx)
            self._handle_factor[h] = f
        self._key_time.update(upd.timestamps)
        if self.cfg.lag is not None:
            for k in self._expiring(newest):
                del self._key_time[k]
            self._updates_since_prune += 1
            if self._updates_since_prune >= 100:
                self._prune()
                self._updates_since_prune = 0
        self._remember(upd)
        if upd.new_states and not self._plausible(upd.new_states):
            self._reset_diverged(newest)

    def _plausible(self, states: list[int]) -> bool:
        """Whether the new states' velocity estimates are finite and below ``max_speed``
        (a diverging Gauss-Newton solution shows there first; one key read per state)."""
        for i in states:
            try:
                v = np.asarray(self._solver.calculateEstimateVector(V(i)))
            except (RuntimeError, IndexError):
                continue
            if not np.all(np.isfinite(v)) or np.linalg.norm(v) > self.cfg.max_speed:
                return False
        return True

    def _marginal_factors(self, values: gtsam.Values) -> list[gtsam.NonlinearFactor]:
        """Fixed-lag: GTSAM's marginal factors on the window's oldest states (not ours)."""
        out: list[gtsam.NonlinearFactor] = []
        if self.cfg.lag is None:
            return out
        ours = set(self._handle_index.values())
        old = self._isam.getFactorsUnsafe()
        for idx in range(old.size()):
            if idx not in ours and old.exists(idx):
                f = old.at(idx)
                if all(values.exists(k) and k in self._key_time for k in f.keys()):
                    out.append(f)
        return out

    def _reset_diverged(self, newest: float) -> None:
        """Replace a diverged incremental solution by a damped LM solve of the same factors.

        The LM start is the solver's current estimate, or the keys' initial values (IMU
        predictions made when each state was created) when that is not finite; the
        solution that explains the factors better (lower graph error) is kept.
        """
        try:
            current = self._solver.calculateEstimate()
        except (RuntimeError, IndexError):
            current = gtsam.Values(self._values)
        marginal = self._marginal_factors(current)
        factors = dict(self._handle_factor)
        live = set(self._key_time) if self.cfg.lag is not None else None
        graph = gtsam.NonlinearFactorGraph()
        for h in sorted(factors):
            if all(current.exists(k) and (live is None or k in live) for k in factors[h].keys()):
                graph.add(factors[h])
        for f in marginal:
            graph.add(f)
        keys = {k for idx in range(graph.size()) for k in graph.at(idx).keys()}
        best, best_err = None, np.inf
        for start in (current, self._values):
            init = gtsam.Values()
            try:
                for k in keys:
                    init.insert(single_value(start if start.exists(k) else current, k, self.blocks))
                sol = batch_optimize(graph, init, self.cfg)
                err = graph.error(sol)
            except (RuntimeError, IndexError):
                continue
            if np.isfinite(err) and err < best_err:
                best, best_err = sol, err
        if best is None:
            warnings.warn("incremental solution diverged and the reset solve failed; continuing")
            return
        full = gtsam.Values()
        for k in current.keys():
            full.insert(single_value(best if best.exists(k) else current, k, self.blocks))
        self._rebuild_from(factors, marginal, full, dict(self._key_time))
        self.rebuilds += 1
        self.reset_times.append(float(newest))
        warnings.warn(f"the incremental solution diverged at t = {newest:.2f} s (a state beyond "
                      f"{self.cfg.max_speed:g} m/s or not finite); reset from a Levenberg-Marquardt solve "
                      "of its factors (health flag 'reset')")

    def _remember(self, upd: GraphUpdate) -> None:
        """Keep initial values of new keys: the fallback start of a rebuild if even the
        old solver's estimate cannot be read (normally ``calculateEstimate`` is used)."""
        for k in upd.timestamps:
            if upd.values.exists(k) and not self._values.exists(k):
                self._values.insert(single_value(upd.values, k, self.blocks))
        if self.cfg.lag is not None and self._updates_since_prune == 0:
            for k in list(self._values.keys()):
                if k not in self._key_time:
                    self._values.erase(k)

    def _rebuild(self, upd: GraphUpdate) -> None:
        """Fresh solver after a failed update (GTSAM's ISAM2 is unusable after an exception).

        Starts from the old solver's last estimate (``_values`` if even that
        fails), re-adds the retained factors plus, in fixed-lag mode, GTSAM's
        marginal factors on the window's oldest states, then the failed
        update. If the update itself is the problem, it is retried without
        its new factors (they are dropped with a warning).
        """
        self.rebuilds += 1
        try:
            values = self._solver.calculateEstimate()
        except (RuntimeError, IndexError):
            values = gtsam.Values(self._values)
        marginal = self._marginal_factors(values)  # (the failed update's may be among them too)
        for h in upd.removed:
            self._handle_factor.pop(h, None)
        for k in upd.values.keys():
            if not values.exists(k):
                values.insert(single_value(upd.values, k, self.blocks))
        key_time = {**self._key_time, **upd.timestamps}
        for with_new in (True, False):
            factors = dict(self._handle_factor)
            if with_new:
                factors.update(dict(upd.factors))
            try:
                self._rebuild_from(factors, marginal, values, key_time)
            except (RuntimeError, IndexError) as exc:
                if not with_new:
                    raise
                warnings.warn(f"rebuild with the new factors failed ({exc}); dropping them")
                continue
            break
        self._key_time = key_time
        self._remember(upd)

    def _rebuild_from(self, factors: dict[int, gtsam.NonlinearFactor], marginal: list[gtsam.NonlinearFactor],
                      values: gtsam.Values, key_time: dict[int, float]) -> None:
        self._solver_changed()
        self._make()
        live = set(key_time) if self.cfg.lag is not None else None
        graph = gtsam.NonlinearFactorGraph()
        usable = [h for h in sorted(factors)
                  if all(values.exists(k) and (live is None or k in live) for k in factors[h].keys())]
        for h in usable:
            graph.add(factors[h])
        for f in marginal:
            graph.add(f)
        used = {k for h in usable for k in factors[h].keys()} | {k for f in marginal for k in f.keys()}
        keep = gtsam.Values()
        for k in values.keys():
            if k in used:
                keep.insert(single_value(values, k, self.blocks))
        if self.cfg.lag is None:
            res = self._solver.update(graph, keep)
        else:
            self._solver.update(graph, keep, {k: key_time[k] for k in used if k in key_time})
            res = self._solver.getISAM2Result()
        self._handle_factor = {h: factors[h] for h in usable}
        self._handle_index = {h: int(i) for h, i in zip(usable, list(res.getNewFactorsIndices())[:len(usable)])}

    def _prune(self) -> None:
        """Forget factors that touch marginalised keys (bounded memory in fixed-lag mode)."""
        live = self._key_time
        dead = [h for h, f in self._handle_factor.items() if any(k not in live for k in f.keys())]
        for h in dead:
            self._handle_factor.pop(h, None)
            self._handle_index.pop(h, None)

    def _estimate_keys(self, keys: list[int]) -> gtsam.Values:
        out = gtsam.Values()
        for k in keys:
            out.insert(_estimate_one(self._solver, k, self.blocks))
        return out

    def estimate(self, i: int) -> StateEstimate:
        """Current estimate of state i (cached value once marginalised).

        A live state's estimate is read from the solver once per solver change (the
        driver asks for the same states many times between two updates)."""
        hit = self._live_cache.get(i)
        if hit is not None:
            return hit
        if X(i) in self._key_time or (self.cfg.lag is None and self._isam.valueExists(X(i))):
            keys = [X(i), V(i), B(i)] + [b.key(i) for b in self.blocks if self._isam.valueExists(b.key(i))]
            est = self._live_cache[i] = read_state(self._estimate_keys(keys), i, self.blocks)
            return est
        if i in self._cache:
            return self._cache[i]
        raise KeyError(f"state {i} is unknown to the smoother")

    def position_covariance(self, i: int) -> np.ndarray | None:
        """World-frame position covariance of state i (as cached when it was marginalised)."""
        if i in self._cache_cov:
            return self._cache_cov[i]
        if self.cfg.lag is not None and X(i) not in self._key_time:
            return None
        try:
            cov = self.pose_covariance(i)
        except KeyError:
            return None
        return position_covariance_world(self.estimate(i).nav.pose(), cov)

    def nav_uncertainty(self, i: int) -> tuple[np.ndarray | None, float | None]:
        """(world position covariance, yaw sigma [rad]) of a live state i from one marginal."""
        if self.cfg.lag is not None and X(i) not in self._key_time:
            return self.position_covariance(i), None
        try:
            cov = self.pose_covariance(i)
        except KeyError:
            return None, None
        pose = self.estimate(i).nav.pose()
        return position_covariance_world(pose, cov), yaw_sigma_world(pose, cov)

    def pose_covariance(self, i: int) -> np.ndarray:
        """Marginal covariance of the live state i's pose (6x6, GTSAM's body-frame tangent
        [rotation, translation]), computed once per solver state (the driver, the filter's
        start-up check and the gates ask for the newest state's several times between two
        updates). Raises KeyError for a state the solver does not hold."""
        hit = self._live_marginals.get(i)
        if hit is not None:
            return hit
        try:
            cov = self._live_marginals[i] = np.asarray(self._solver.marginalCovariance(X(i)))
        except (RuntimeError, IndexError) as exc:
            raise KeyError(f"state {i} is not live in the smoother") from exc
        return cov

    def window(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, dict[int, float]]:
        """The solver's factors (fixed-lag: with the marginal factors of the states that left
        its window), its current estimate, and the time of every key it holds [s]."""
        graph = gtsam.NonlinearFactorGraph()
        factors = self._isam.getFactorsUnsafe()
        for j in range(factors.size()):
            f = factors.at(j)
            if f is not None:
                graph.add(f)
        values = self._solver.calculateEstimate()
        return graph, values, {k: t for k, t in self._key_time.items() if values.exists(k)}

    def finalize(self, iterations: int = 3) -> None:
        """Extra relinearising iterations at the end (full iSAM2 only).

        Each iSAM2 update is one Gauss-Newton step with lazy relinearisation;
        forcing a few relinearised steps brings the final smoothed estimate to
        the batch optimum. Fixed-lag estimates of marginalised states are final already.
        """
        if self.cfg.lag is not None:
            return
        self._solver_changed()
        for _ in range(iterations):
            try:
                self._solver.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
            except (RuntimeError, IndexError) as exc:
                warnings.warn(f"final iSAM2 iterations failed ({exc}); keeping the incremental estimate")
                self._rebuild(GraphUpdate())
                return

    def final_estimates(self, indices: list[int]) -> dict[int, StateEstimate]:
        """Estimates of the given states at the end of the run (one full back-substitution)."""
        current = self._solver.calculateEstimate()
        out = {}
        for i in indices:
            if current.exists(X(i)):
                out[i] = read_state(current, i, self.blocks)
            elif i in self._cache:
                out[i] = self._cache[i]
        return out

    def factors_and_values(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """All retained factors and the current estimate (full iSAM2 only)."""
        g = gtsam.NonlinearFactorGraph()
        for h in sorted(self._handle_factor):
            g.add(self._handle_factor[h])
        return g, self._solver.calculateEstimate()


#: GTSAM accessor suffix of each core key type (``Values.at<T>``, ``calculateEstimate<T>``).
_KEY_TYPE = {"x": "Pose3", "v": "Vector", "b": "ConstantBias"}


def _key_type(key: int, blocks: tuple[StateBlock, ...] = ()) -> str:
    c = chr(gtsam.Symbol(key).chr())
    if c in _KEY_TYPE:
        return _KEY_TYPE[c]
    for b in blocks:
        if b.letter == c:
            return b.value_type.value
    raise KeyError(f"key type {c!r} is neither a core key nor one of the run's state blocks")


def single_value(values: gtsam.Values, key: int, blocks: tuple[StateBlock, ...] = ()) -> gtsam.Values:
    """A Values holding only ``key`` copied from ``values``."""
    out = gtsam.Values()
    out.insert(key, getattr(values, "at" + _key_type(key, blocks))(key))
    return out


def _estimate_one(solver, key: int, blocks: tuple[StateBlock, ...] = ()) -> gtsam.Values:
    """A Values holding the solver's current estimate of ``key``."""
    out = gtsam.Values()
    out.insert(key, getattr(solver, "calculateEstimate" + _key_type(key, blocks))(key))
    return out


def batch_optimize(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                   cfg: SmootherConfig) -> gtsam.Values:
    """Levenberg-Marquardt over a whole graph with MULTIFRONTAL_QR."""
    p = gtsam.LevenbergMarquardtParams()
    p.setLinearSolverType("MULTIFRONTAL_QR")
    p.setMaxIterations(cfg.lm_max_iterations)
    p.setRelativeErrorTol(1e-6)
    return gtsam.LevenbergMarquardtOptimizer(graph, initial, p).optimize()
