"""The filter mode's back-end: a short fixed-lag smoother until the attitude is known, then the EKF.

An EKF linearises every factor once. Started from a course-of-fixes prior on a turning
flight (roll / pitch sigma ~25 deg from the banked specific force, yaw sigma ~30 deg,
velocity sigma ~10 m/s), its first updates linearise far from the truth: the figure-8
family (15 m/s turns) lost lock within 10 s and ran to 20-90 m while fixes kept arriving
(NIS mean 11 instead of 3), where iSAM2 on the same factors stayed at 3 m. A
re-linearising solver needs a few seconds of fixes to pull the attitude in; after that
the EKF's single linearisation is accurate.

So the filter starts as GTSAM's incremental fixed-lag smoother over the same factors and
hands over once the newest state's attitude is known to ``FilterConfig.handover_deg``
(every axis, world frame): the smoother's factors are linearised once at its estimate,
ordered (older states first, the filter window's keys last) and factorised by QR; the
trailing block of R is the information of the window's keys with the older states
marginalised out, exactly the square-root information form that
:class:`~vgnav.estimation.filter.MarginalizingFilter` carries on with. From then on every
update is the EKF's. Before the hand-over the online estimate is the fixed-lag
smoother's (causal too). ``handover_deg=None`` gives the plain EKF from the first state
(``tests/test_filter_kf.py`` checks that one against a textbook Kalman filter).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from vgnav.estimation.backends import IncrementalBackend, SmootherConfig, single_value
from vgnav.estimation.factors import key_dim
from vgnav.estimation.filter import FilterConfig, MarginalizingFilter, known_estimates
from vgnav.estimation.timeline import GraphUpdate, StateEstimate
from vgnav.sensors.base import StateBlock


def attitude_sigmas_world(pose: gtsam.Pose3, pose_cov: np.ndarray) -> np.ndarray:
    """Attitude sigmas [rad] about the world E, N, U axes of a Pose3 marginal.

    GTSAM's Pose3 tangent is [rotation, translation] in the body frame: the world-frame
    rotation covariance is ``R S_rr R^T``.
    """
    Rwb = pose.rotation().matrix()
    S = Rwb @ np.asarray(pose_cov)[:3, :3] @ Rwb.T
    return np.sqrt(np.maximum(np.diag(S), 0.0))


class BootstrappedFilter:
    """Fixed-lag smoother until the attitude is known, then :class:`MarginalizingFilter`.

    The hand-over also happens as soon as ``dead_reckoning()`` says absolute aiding has
    stopped: without corrections the EKF's one linearisation is harmless, while GTSAM's
    fixed-lag smoother dead-reckons worse than the EKF on the same factors (a landing
    approach with fixes until 25 s: 214 m after 23 s against the EKF's 13 m).

    Implements the back-end protocol of the driver (``update``, ``estimate``,
    ``position_covariance``, ``nav_uncertainty``, ``inflate``, ``final_estimates``).

    Attributes:
        handover_time: newest state time of the hand-over [s] (None while smoothing).
    """

    def __init__(self, cfg: FilterConfig, smoother: SmootherConfig = SmootherConfig(),
                 blocks: tuple[StateBlock, ...] = (), dead_reckoning: Callable[[], bool] | None = None) -> None:
        self.cfg = cfg
        self._dead_reckoning = dead_reckoning
        self.blocks = tuple(blocks)
        self.filter = MarginalizingFilter(cfg, blocks=self.blocks)
        self.smoother: IncrementalBackend | None = None
        if cfg.handover_deg is not None:
            self.smoother = IncrementalBackend(
                replace(smoother, lag=max(cfg.bootstrap_lag, cfg.lag + 0.5),
                        cache_covariances=cfg.keep_marginal_covariances), self.blocks)
        self.handover_time: float | None = None
        self._smoother_done: IncrementalBackend | None = None  # after the hand-over: its cache
        self._cache: dict[int, StateEstimate] = {}
        self._cache_cov: dict[int, np.ndarray] = {}

    @property
    def reset_times(self) -> list[float]:
        """Divergence resets of the start-up smoother [s]."""
        sm = self.smoother or self._smoother_done
        return [] if sm is None else list(sm.reset_times)

    @property
    def rebuilds(self) -> int:
        """Rebuilds of the start-up smoother."""
        sm = self.smoother or self._smoother_done
        return 0 if sm is None else sm.rebuilds

    # -- back-end protocol ----------------------------------------------------
    def update(self, upd: GraphUpdate) -> None:
        """Apply one update; hand over to the filter once the attitude is known."""
        if self.smoother is None:
            self.filter.update(upd)
            return
        self.smoother.update(upd)
        if upd.new_states and (self._attitude_known(max(upd.new_states))
                               or (self._dead_reckoning is not None and self._dead_reckoning())):
            self._handover()

    def _attitude_known(self, i: int) -> bool:
        try:
            cov = self.smoother.pose_covariance(i)
            pose = self.smoother.estimate(i).nav.pose()
        except (RuntimeError, IndexError, KeyError):
            return False
        return bool(np.all(attitude_sigmas_world(pose, cov) < np.radians(self.cfg.handover_deg)))

    def _handover(self) -> None:
        sm = self.smoother
        graph, values, key_time = sm.window()
        newest = max(key_time.values())
        keep = sorted((k for k, t in key_time.items() if t >= newest - self.cfg.lag - 1e-9),
                      key=lambda k: (key_time[k], k))
        keep_set = set(keep)
        marg = [k for k in values.keys() if k not in keep_set]
        dims = {k: key_dim(k, self.blocks) for k in marg + keep}
        Rk = window_information(graph, values, marg, keep, dims)
        if Rk is None:
            return  # the window is not determined yet: keep smoothing
        # the smoother-window states that leave now: their estimates and covariances
        for k in marg:
            sym = gtsam.Symbol(k)
            if chr(sym.chr()) == "x":
                i = sym.index()
                try:
                    self._cache[i] = sm.estimate(i)
                    cov = sm.position_covariance(i) if self.cfg.keep_marginal_covariances else None
                except (KeyError, RuntimeError, IndexError):
                    continue
                if cov is not None:
                    self._cache_cov[i] = cov
        self.filter.start_from(_subset(values, keep, self.blocks), keep, {k: key_time[k] for k in keep}, Rk)
        self._smoother_done = sm
        self.smoother = None
        self.handover_time = float(newest)

    def estimate(self, i: int) -> StateEstimate:
        """Current mean of state i."""
        if self.smoother is not None:
            return self.smoother.estimate(i)
        try:
            return self.filter.estimate(i)
        except KeyError:
            pass
        if i in self._cache:
            return self._cache[i]
        if self._smoother_done is None:
            raise KeyError(f"state {i} is unknown to the filter")
        return self._smoother_done.estimate(i)

    def position_covariance(self, i: int) -> np.ndarray | None:
        """World-frame position covariance of state i."""
        if self.smoother is not None:
            return self.smoother.position_covariance(i)
        cov = self.filter.position_covariance(i)
        if cov is not None:
            return cov
        if i in self._cache_cov:
            return self._cache_cov[i]
        return None if self._smoother_done is None else self._smoother_done.position_covariance(i)

    def nav_uncertainty(self, i: int) -> tuple[np.ndarray | None, float | None]:
        """(world position covariance, yaw sigma [rad]) of state i."""
        if self.smoother is not None:
            return self.smoother.nav_uncertainty(i)
        if self.filter.values.exists(X(i)):
            return self.filter.nav_uncertainty(i)
        return self.position_covariance(i), None

    def inflate(self, factor: float) -> None:
        """A reset of position and velocity (the filter's; the smoother re-linearises instead)."""
        if self.smoother is None:
            self.filter.inflate(factor)

    def final_estimates(self, indices: list[int]) -> dict[int, StateEstimate]:
        """Each state's estimate as it left the filter (or the smoother before the hand-over)."""
        if self.smoother is not None:
            return self.smoother.final_estimates(indices)
        return known_estimates(self.estimate, indices)


def window_information(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, marg: list[int],
                       keep: list[int], dims: dict[int, int]) -> np.ndarray | None:
    """Square-root information of ``keep`` with ``marg`` marginalised out, at ``values``.

    The graph is linearised once at ``values``, its Jacobian ordered [marg, keep] and
    factorised by QR; the trailing block ``R_kk`` (upper triangular) satisfies
    ``R_kk^T R_kk = (Sigma_keep)^-1``, the marginal covariance's inverse (the Schur
    complement of the marginalised block). None when the keys are not determined (fewer
    rows than unknowns, or a zero pivot).
    """
    order = gtsam.Ordering()
    for k in list(marg) + list(keep):
        order.push_back(k)
    try:
        A, _ = graph.linearize(values).jacobian(order)
    except ValueError:  # GTSAM: a key no factor touches
        return None
    n = sum(dims[k] for k in list(marg) + list(keep))
    nm = sum(dims[k] for k in marg)
    if A.shape[0] < n:
        return None
    R = np.linalg.qr(A, mode="r")[:n]
    Rk = R[nm:, nm:]
    if not np.all(np.isfinite(Rk)) or np.min(np.abs(np.diag(Rk))) <= 1e-12 * max(1.0, np.max(np.abs(np.diag(Rk)))):
        return None
    return Rk.copy()


def _subset(values: gtsam.Values, keys: list[int], blocks: tuple[StateBlock, ...]) -> gtsam.Values:
    out = gtsam.Values()
    for k in keys:
        out.insert(single_value(values, k, blocks))
    return out
