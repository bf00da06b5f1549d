"""EKF-compatible filter over the same GTSAM factors.

"EKF-compatible" means: the estimator keeps a Gaussian over the newest state
only (plus, optionally, the states of a short lag window so that delayed
measurements can still be applied at their capture time), and every update

1. linearises each new factor **once**, at the current mean of old keys and the
   IMU prediction of new keys (exactly an EKF's linearisation points),
2. solves the resulting linear least-squares problem together with the prior
   (square-root information form, by Householder QR), and
3. marginalises every key older than the window, keeping only the Schur
   complement (the covariance sub-block) — the past is never revisited.

For linear-Gaussian models this is algebraically identical to a textbook
Kalman filter (predict = IMU/dynamics factor, update = measurement factor);
``tests/test_filter_kf.py`` checks it to 1e-9. With ``lag = 0`` it is a plain
EKF; with a lag it is an EKF with stochastic clones of the window states.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.linalg import solve_triangular

from vgnav.estimation.backends import position_covariance_world, read_state, yaw_sigma_world
from vgnav.estimation.factors import key_dim
from vgnav.estimation.timeline import GraphUpdate, StateEstimate
from vgnav.sensors.base import StateBlock
from gtsam.symbol_shorthand import X


@dataclass(frozen=True)
class FilterConfig:
    """Options of the EKF-compatible filter.

    Attributes:
        lag: states younger than newest - lag stay in the joint Gaussian [s]
            (must exceed the largest measurement delay to apply delayed
            measurements at capture time; 0 = plain EKF).
        keep_marginal_covariances: store each state's position covariance as it
            leaves the window (for the final trajectory's covariances).
        handover_deg: the run's filter starts as a fixed-lag smoother and hands over
            to the EKF once the newest state's attitude sigma is below this on every
            world axis [deg] (:mod:`vgnav.estimation.filter_bootstrap`); None: the EKF
            from the first state.
        bootstrap_lag: window of that start-up smoother [s].
    """

    lag: float = 0.0
    keep_marginal_covariances: bool = True
    handover_deg: float | None = 5.0
    bootstrap_lag: float = 5.0

    def __post_init__(self) -> None:
        if self.handover_deg is not None and not (np.isfinite(self.handover_deg) and 0 < self.handover_deg < 90):
            raise ValueError(f"handover_deg must lie in (0, 90) deg or be None, got {self.handover_deg!r}")
        if not (np.isfinite(self.bootstrap_lag) and self.bootstrap_lag > 0):
            raise ValueError(f"bootstrap_lag must be > 0 s, got {self.bootstrap_lag!r}")


MAX_INFLATION = 1e4
"""Largest variance factor of a reset (sigma x 100)."""


class MarginalizingFilter:
    """Square-root-information EKF over arbitrary GTSAM keys.

    ``dim_of(key)`` gives each key's tangent dimension (None: vgnav's keys, the core
    ones plus the run's nuisance ``blocks``). The state is the mean
    (``values``) and an upper-triangular ``R`` with ``R^T R`` = information,
    columns ordered as ``keys``.
    """

    def __init__(self, cfg: FilterConfig = FilterConfig(), dim_of=None,
                 blocks: tuple[StateBlock, ...] = ()) -> None:
        self.cfg = cfg
        self.blocks = tuple(blocks)
        self._vgnav_keys = dim_of is None or dim_of is key_dim
        self.dim_of = (lambda k: key_dim(k, self.blocks)) if self._vgnav_keys else dim_of
        self.keys: list[int] = []
        self.key_time: dict[int, float] = {}
        self.values = gtsam.Values()
        self._dims: dict[int, int] = {}
        self.R = np.zeros((0, 0))
        self._cache: dict[int, StateEstimate] = {}
        self._cache_cov: dict[int, np.ndarray] = {}
        self.updates = 0

    def start_from(self, values: gtsam.Values, keys: list[int], key_time: dict[int, float],
                   R: np.ndarray) -> None:
        """Start (or restart) the filter from a Gaussian over ``keys``: the mean ``values`` and
        an upper-triangular square-root information ``R`` (``R^T R`` = information,
        columns in the order of ``keys``, tangent space at the mean), e.g. the window of a
        start-up smoother (:mod:`vgnav.estimation.filter_bootstrap`)."""
        dims = {k: self.dim_of(k) for k in keys}
        n = sum(dims.values())
        if R.shape != (n, n):
            raise ValueError(f"R must be {n}x{n} for these keys, got {R.shape}")
        self.values, self.keys, self._dims = values, list(keys), dims
        self.key_time = {k: float(key_time[k]) for k in keys}
        self.R = np.asarray(R, float).copy()

    # -- core ---------------------------------------------------------------
    def update(self, upd: GraphUpdate) -> None:
        """Absorb new factors (and new keys) with one linearisation."""
        if upd.removed:
            raise ValueError("the filter cannot remove absorbed factors: use ghost states (split=False)")
        if not upd.factors and not upd.timestamps:
            return
        new_keys = [k for k in upd.values.keys() if k not in self.key_time]
        lin = gtsam.Values(self.values)  # C++ copy: the state changes only once the solve succeeded
        if new_keys:
            lin.insert(upd.values)
        keys = self.keys + new_keys
        dims = dict(self._dims)
        for k in new_keys:
            dims[k] = self.dim_of(k)
        offs, n = {}, 0
        for k in keys:
            offs[k] = n
            n += dims[k]
        blocks_A, blocks_b = [], []
        if self.R.size:
            Rp = np.zeros((self.R.shape[0], n))
            Rp[:, : self.R.shape[1]] = self.R
            blocks_A.append(Rp)
            blocks_b.append(np.zeros(self.R.shape[0]))
        for _, f in upd.factors:
            lf = f.linearize(lin)
            if lf is None:
                continue
            A, b = lf.jacobian()
            row = np.zeros((A.shape[0], n))
            c = 0
            for k in lf.keys():
                d = dims[k]
                row[:, offs[k]:offs[k] + d] = A[:, c:c + d]
                c += d
            blocks_A.append(row)
            blocks_b.append(b)
        A = np.vstack(blocks_A)
        b = np.concatenate(blocks_b)
        # Order: keys to marginalise first, kept keys after.
        key_time = {**self.key_time, **upd.timestamps}
        newest = max(key_time.values())
        marg = [k for k in keys if key_time[k] < newest - self.cfg.lag - 1e-9]
        marg_set = set(marg)
        keep = [k for k in keys if k not in marg_set]
        perm = np.concatenate([np.arange(offs[k], offs[k] + dims[k]) for k in marg + keep]).astype(int)
        Ap = A[:, perm]
        if Ap.shape[0] < n:
            raise np.linalg.LinAlgError("under-determined filter update (missing prior?)")
        Rfull = np.linalg.qr(np.column_stack([Ap, b]), mode="r")[:n]
        Rtri, d = Rfull[:, :n], Rfull[:, n]
        delta_p = solve_triangular(Rtri, d, check_finite=False)
        if not np.all(np.isfinite(delta_p)):
            raise np.linalg.LinAlgError("singular filter update (unobservable new state?)")
        delta = np.empty(n)
        delta[perm] = delta_p
        vv = gtsam.VectorValues()
        for k in keys:
            vv.insert(k, delta[offs[k]:offs[k] + dims[k]])
        post = lin.retract(vv)
        nm = sum(dims[k] for k in marg)
        poffs, c = {}, 0
        for k in marg + keep:
            poffs[k] = c
            c += dims[k]
        for k in marg:
            sym = gtsam.Symbol(k)
            if self._vgnav_keys and chr(sym.chr()) == "x":
                self._cache[sym.index()] = read_state(post, sym.index(), self.blocks)
                if self.cfg.keep_marginal_covariances:
                    o = poffs[k]
                    E = np.zeros((n, 6))
                    E[o:o + 6] = np.eye(6)
                    Y = solve_triangular(Rtri, E, trans="T", check_finite=False)  # R^-T E
                    cov = Y.T @ Y
                    self._cache_cov[sym.index()] = position_covariance_world(post.atPose3(k), cov)
        for k in marg:
            del key_time[k]
            del dims[k]
            post.erase(k)
        # Commit.
        self.R = Rtri[nm:, nm:].copy()
        self.key_time, self._dims, self.values, self.keys = key_time, dims, post, keep
        self.updates += 1

    def covariance(self, keys: list[int]) -> np.ndarray:
        """Joint covariance of ``keys`` (tangent space at the mean).

        Only the needed rows of R^-1 are formed: Y = R^-T E with E selecting
        the keys' columns, and Sigma_kk = Y^T Y.
        """
        offs, n = {}, 0
        for k in self.keys:
            offs[k] = n
            n += self._dims[k]
        idx = np.concatenate([np.arange(offs[k], offs[k] + self._dims[k]) for k in keys])
        E = np.zeros((n, idx.size))
        E[idx, np.arange(idx.size)] = 1.0
        Y = solve_triangular(self.R, E, trans="T", check_finite=False)
        return Y.T @ Y

    # -- backend protocol ---------------------------------------------------
    def estimate(self, i: int) -> StateEstimate:
        """Current mean of state i (its value when it left the window, once marginalised)."""
        if self.values.exists(X(i)):
            return read_state(self.values, i, self.blocks)
        if i in self._cache:
            return self._cache[i]
        raise KeyError(f"state {i} is unknown to the filter")

    def position_covariance(self, i: int) -> np.ndarray | None:
        """World-frame position covariance of state i (as it left the window, once marginalised)."""
        if not self.values.exists(X(i)):
            return self._cache_cov.get(i)
        return position_covariance_world(self.values.atPose3(X(i)), self.covariance([X(i)]))

    def inflate(self, factor: float) -> None:
        """Widen the position and velocity of every state in the window by ``factor`` in
        variance (>= 1, capped at ``MAX_INFLATION``): a reset of position and velocity.

        Attitude, biases and nuisance blocks keep their covariance: widening them with a
        fix's NIS (1e5 after a divergence) let the next update, one linearisation, throw
        the attitude and biases away (a singular update followed). In covariance form
        ``P' = P + (factor - 1) diag(P)`` on the position / velocity dimensions (adding a
        positive semi-definite term keeps it positive definite), then ``R' = chol(P'^-1)``.
        """
        if not (factor > 1.0 and self.R.size):
            return
        f = min(float(factor), MAX_INFLATION)
        n = self.R.shape[0]
        Rinv = solve_triangular(self.R, np.eye(n), check_finite=False)
        P = Rinv @ Rinv.T
        idx, o = [], 0
        for k in self.keys:
            d = self._dims[k]
            c = chr(gtsam.Symbol(k).chr()) if self._vgnav_keys else ""
            if c == "x":
                idx += range(o + 3, o + 6)   # Pose3 tangent [rotation, translation]
            elif c == "v":
                idx += range(o, o + d)
            o += d
        if not idx:
            self.R = self.R / np.sqrt(f)
            return
        idx = np.asarray(idx, int)
        P[idx, idx] += (f - 1.0) * np.diag(P)[idx]
        info = np.linalg.inv(0.5 * (P + P.T))
        L = np.linalg.cholesky(0.5 * (info + info.T))
        self.R = L.T.copy()  # upper triangular, R^T R = P'^-1

    def nav_uncertainty(self, i: int) -> tuple[np.ndarray | None, float | None]:
        """(world position covariance, yaw sigma [rad]) of state i (yaw only while in the window)."""
        if not self.values.exists(X(i)):
            return self._cache_cov.get(i), None
        pose = self.values.atPose3(X(i))
        cov = self.covariance([X(i)])
        return position_covariance_world(pose, cov), yaw_sigma_world(pose, cov)

    def final_estimates(self, indices: list[int]) -> dict[int, StateEstimate]:
        return known_estimates(self.estimate, indices)


def known_estimates(estimate, indices: list[int]) -> dict[int, StateEstimate]:
    """``{i: estimate(i)}`` for the states ``estimate`` knows (it raises KeyError for the others)."""
    out = {}
    for i in indices:
        try:
            out[i] = estimate(i)
        except KeyError:
            pass
    return out

