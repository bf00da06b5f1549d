"""MarginalizingFilter against independent linear-Gaussian references.

The model is a 2-D constant-velocity target, state s = (px, py, vx, vy):
s_{k+1} = F s_k + w, w ~ N(0, Q) and z = H s + n, n ~ N(0, R) (position only).
The filter is fed GraphUpdates holding ``gtsam.CustomFactor`` s on Vector
keys; the references (textbook Kalman filter, stochastic-cloning KF, batch
weighted least squares) are written here in plain numpy.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from vgnav.estimation.filter import FilterConfig, MarginalizingFilter
from vgnav.estimation.timeline import GraphUpdate

DT = 0.1
N_STEPS = 50
F_MAT = np.array([[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 1, 0], [0, 0, 0, 1]], float)
_q = 0.5  # white-acceleration density [m^2/s^3]
Q_MAT = _q * np.block([[DT**3 / 3 * np.eye(2), DT**2 / 2 * np.eye(2)],
                       [DT**2 / 2 * np.eye(2), DT * np.eye(2)]])
H_MAT = np.hstack([np.eye(2), np.zeros((2, 2))])
R_MAT = np.array([[0.8, 0.3], [0.3, 1.5]])
M0 = np.array([10.0, -5.0, 3.0, 1.0])
P0 = np.diag([4.0, 9.0, 1.0, 0.25])
TOL = dict(rtol=1e-9, atol=1e-9)


def S(k: int) -> int:
    """Key of state k (symbol char 's': not a vgnav key type, so dim_of is ours)."""
    return gtsam.symbol("s", k)


def dim_of(_key: int) -> int:
    return 4


# -- factors -------------------------------------------------------------------

def prior_factor(key: int, mean: np.ndarray, cov: np.ndarray) -> gtsam.CustomFactor:
    mean = np.array(mean, float)

    def err(this, values, H):
        if H is not None:
            H[0] = np.eye(4)
        return values.atVector(this.keys()[0]) - mean

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(cov), [key], err)


def dynamics_factor(ka: int, kb: int) -> gtsam.CustomFactor:
    """r = x_b - F x_a with noise Q."""

    def err(this, values, H):
        xa, xb = values.atVector(this.keys()[0]), values.atVector(this.keys()[1])
        if H is not None:
            H[0] = -F_MAT
            H[1] = np.eye(4)
        return xb - F_MAT @ xa

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(Q_MAT), [ka, kb], err)


def measurement_factor(key: int, z: np.ndarray) -> gtsam.CustomFactor:
    """r = H x - z with noise R."""
    z = np.array(z, float)

    def err(this, values, H):
        if H is not None:
            H[0] = H_MAT.copy()
        return H_MAT @ values.atVector(this.keys()[0]) - z

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(R_MAT), [key], err)


# -- simulated data ----------------------------------------------------------------

def simulate(rng: np.random.Generator) -> tuple[np.ndarray, list[list[np.ndarray]]]:
    """True states and per-step measurement lists (0, 1 or 2 fixes per step)."""
    x = rng.multivariate_normal(M0, P0)
    truth, meas = [x], [[]]
    Lq, Lr = np.linalg.cholesky(Q_MAT), np.linalg.cholesky(R_MAT)
    for k in range(1, N_STEPS + 1):
        x = F_MAT @ x + Lq @ rng.standard_normal(4)
        truth.append(x)
        n = 0 if k % 5 == 0 else (2 if k % 7 == 0 else 1)
        meas.append([H_MAT @ x + Lr @ rng.standard_normal(2) for _ in range(n)])
    return np.array(truth), meas


def _upd(factors, values=None, stamps=None) -> GraphUpdate:
    u = GraphUpdate()
    u.factors = [(h, f) for h, f in factors]
    if values is not None:
        u.values = values
    if stamps is not None:
        u.timestamps = stamps
    return u


class _Feeder:
    """Builds the filter's updates (handles are just counters)."""

    def __init__(self, lag: float) -> None:
        self.flt = MarginalizingFilter(FilterConfig(lag=lag), dim_of=dim_of)
        self.h = 0
        self.rng = np.random.default_rng(99)

    def _fs(self, fs):
        out = []
        for f in fs:
            out.append((self.h, f))
            self.h += 1
        return out

    def start(self) -> None:
        v = gtsam.Values()
        v.insert(S(0), M0 + 0.7)   # deliberately not the prior mean: the filter must solve, not copy
        self.flt.update(_upd(self._fs([prior_factor(S(0), M0, P0)]), v, {S(0): 0.0}))

    def predict(self, k: int) -> None:
        v = gtsam.Values()
        v.insert(S(k), self.rng.normal(0, 20, 4))  # arbitrary linearisation point (the model is linear)
        self.flt.update(_upd(self._fs([dynamics_factor(S(k - 1), S(k))]), v, {S(k): k * DT}))

    def measure(self, k: int, zs: list[np.ndarray]) -> None:
        if zs:
            self.flt.update(_upd(self._fs([measurement_factor(S(k), z) for z in zs])))


# -- references ----------------------------------------------------------------------

def kf_predict(x, P):
    return F_MAT @ x, F_MAT @ P @ F_MAT.T + Q_MAT


def kf_update(x, P, zs):
    if not zs:
        return x, P
    Hs = np.vstack([H_MAT] * len(zs))
    Rs = np.kron(np.eye(len(zs)), R_MAT)
    z = np.concatenate(zs)
    Sx = Hs @ P @ Hs.T + Rs
    K = P @ Hs.T @ np.linalg.inv(Sx)
    I_KH = np.eye(4) - K @ Hs
    return x + K @ (z - Hs @ x), I_KH @ P @ I_KH.T + K @ Rs @ K.T


class CloneKF:
    """Kalman filter on the stacked window [s_{k-w+1}, ..., s_k] (stochastic cloning)."""

    def __init__(self, window: int) -> None:
        self.w = window
        self.idx = [0]
        self.x = M0.copy()
        self.P = P0.copy()

    def predict(self, k: int) -> None:
        n = self.x.size
        G = np.zeros((n + 4, n))
        G[:n] = np.eye(n)
        G[n:, n - 4:] = F_MAT
        self.x = G @ self.x
        self.P = G @ self.P @ G.T
        self.P[n:, n:] += Q_MAT
        self.idx.append(k)
        if len(self.idx) > self.w:  # marginalise the oldest clone: drop its rows/cols
            self.idx.pop(0)
            self.x, self.P = self.x[4:], self.P[4:, 4:]

    def update(self, k: int, zs: list[np.ndarray]) -> None:
        if not zs:
            return
        c = self.idx.index(k)
        Hk = np.zeros((2, self.x.size))
        Hk[:, 4 * c:4 * c + 4] = H_MAT
        Hs = np.vstack([Hk] * len(zs))
        Rs = np.kron(np.eye(len(zs)), R_MAT)
        Sx = Hs @ self.P @ Hs.T + Rs
        K = self.P @ Hs.T @ np.linalg.inv(Sx)
        self.x = self.x + K @ (np.concatenate(zs) - Hs @ self.x)
        I_KH = np.eye(self.x.size) - K @ Hs
        self.P = I_KH @ self.P @ I_KH.T + K @ Rs @ K.T


def batch_marginal(k_newest: int, meas: list[tuple[int, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares over states 0..k_newest with the given (state, z) fixes.

    Returns the mean and marginal covariance of the newest state.
    """
    n = 4 * (k_newest + 1)
    rows, rhs = [], []

    def add(J, r, cov):
        W = np.linalg.cholesky(np.linalg.inv(cov)).T  # W^T W = cov^-1
        rows.append(W @ J)
        rhs.append(W @ r)

    J = np.zeros((4, n)); J[:, :4] = np.eye(4)
    add(J, M0, P0)
    for k in range(1, k_newest + 1):
        J = np.zeros((4, n))
        J[:, 4 * (k - 1):4 * k] = -F_MAT
        J[:, 4 * k:4 * k + 4] = np.eye(4)
        add(J, np.zeros(4), Q_MAT)
    for k, z in meas:
        J = np.zeros((2, n)); J[:, 4 * k:4 * k + 4] = H_MAT
        add(J, z, R_MAT)
    A, b = np.vstack(rows), np.concatenate(rhs)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    cov = np.linalg.inv(A.T @ A)
    return x[-4:], cov[-4:, -4:]


# -- tests -------------------------------------------------------------------------------

def test_lag_zero_equals_textbook_kalman_filter():
    truth, meas = simulate(np.random.default_rng(1))
    fd = _Feeder(lag=0.0)
    fd.start()
    x, P = M0.copy(), P0.copy()
    np.testing.assert_allclose(fd.flt.values.atVector(S(0)), x, **TOL)
    np.testing.assert_allclose(fd.flt.covariance([S(0)]), P, **TOL)
    n_two = n_none = 0
    for k in range(1, N_STEPS + 1):
        fd.predict(k)
        x, P = kf_predict(x, P)
        # lag 0: only the newest state is kept
        assert fd.flt.keys == [S(k)]
        np.testing.assert_allclose(fd.flt.values.atVector(S(k)), x, **TOL)
        np.testing.assert_allclose(fd.flt.covariance([S(k)]), P, **TOL)
        fd.measure(k, meas[k])
        x, P = kf_update(x, P, meas[k])
        n_two += len(meas[k]) == 2
        n_none += len(meas[k]) == 0
        np.testing.assert_allclose(fd.flt.values.atVector(S(k)), x, **TOL)
        np.testing.assert_allclose(fd.flt.covariance([S(k)]), P, **TOL)
    assert n_two >= 3 and n_none >= 5
    # and the estimate is meaningful: closer to the truth than the prior spread
    assert np.linalg.norm(x[:2] - truth[-1][:2]) < 3.0


def test_prediction_and_update_in_one_update_equal_kf():
    """Dynamics and measurement factors delivered together (one linearisation) give the same result."""
    _, meas = simulate(np.random.default_rng(2))
    fd = _Feeder(lag=0.0)
    fd.start()
    x, P = M0.copy(), P0.copy()
    for k in range(1, 20):
        v = gtsam.Values()
        v.insert(S(k), np.zeros(4))
        fs = [dynamics_factor(S(k - 1), S(k))] + [measurement_factor(S(k), z) for z in meas[k]]
        fd.flt.update(_upd(fd._fs(fs), v, {S(k): k * DT}))
        x, P = kf_update(*kf_predict(x, P), meas[k])
        np.testing.assert_allclose(fd.flt.values.atVector(S(k)), x, **TOL)
        np.testing.assert_allclose(fd.flt.covariance([S(k)]), P, **TOL)


def _delayed_schedule(meas):
    """Fix of step k is delivered at step k + 2 (delay of two keyframes) for every 4th step."""
    deliver: dict[int, list[tuple[int, np.ndarray]]] = {}
    for k, zs in enumerate(meas):
        for z in zs:
            at = k + 2 if (k % 4 == 1 and k + 2 <= N_STEPS) else k
            deliver.setdefault(at, []).append((k, z))
    return deliver


@pytest.mark.parametrize("delayed", [False, True])
def test_lag_window_equals_clone_kf_and_batch(delayed: bool):
    _, meas = simulate(np.random.default_rng(3))
    window = 3
    fd = _Feeder(lag=(window - 1) * DT + 0.5 * DT)  # keeps 3 states
    fd.start()
    ckf = CloneKF(window)
    deliver = _delayed_schedule(meas) if delayed else {k: [(k, z) for z in zs] for k, zs in enumerate(meas)}
    used: list[tuple[int, np.ndarray]] = []
    n_delayed = 0
    for k in range(1, N_STEPS + 1):
        fd.predict(k)
        ckf.predict(k)
        by_state: dict[int, list[np.ndarray]] = {}
        for ks, z in deliver.get(k, []):
            by_state.setdefault(ks, []).append(z)
        for ks, zs in sorted(by_state.items()):
            n_delayed += ks != k
            fd.measure(ks, zs)
            ckf.update(ks, zs)
            used += [(ks, z) for z in zs]
        win = [S(i) for i in ckf.idx]
        assert fd.flt.keys == win
        mean = np.concatenate([fd.flt.values.atVector(key) for key in win])
        np.testing.assert_allclose(mean, ckf.x, **TOL)
        np.testing.assert_allclose(fd.flt.covariance(win), ckf.P, **TOL)
        # newest-state marginal equals the batch solution of the whole linear problem
        if k % 3 == 0 or k == N_STEPS:
            xb, Pb = batch_marginal(k, used)
            np.testing.assert_allclose(fd.flt.values.atVector(S(k)), xb, rtol=1e-8, atol=1e-8)
            np.testing.assert_allclose(fd.flt.covariance([S(k)]), Pb, rtol=1e-8, atol=1e-8)
    assert (n_delayed > 5) == delayed


def test_lag_window_newest_marginal_equals_plain_kf():
    """Without delayed data the window is just bookkeeping: the newest marginal is the KF's."""
    _, meas = simulate(np.random.default_rng(4))
    fd = _Feeder(lag=2.5 * DT)
    fd.start()
    x, P = M0.copy(), P0.copy()
    for k in range(1, N_STEPS + 1):
        fd.predict(k)
        fd.measure(k, meas[k])
        x, P = kf_update(*kf_predict(x, P), meas[k])
        assert len(fd.flt.keys) == min(k + 1, 3)
        np.testing.assert_allclose(fd.flt.values.atVector(S(k)), x, **TOL)
        np.testing.assert_allclose(fd.flt.covariance([S(k)]), P, **TOL)


def test_delayed_fix_changes_the_newest_state():
    """A delayed fix on a past window state must move the newest estimate (the references agree)."""
    _, meas = simulate(np.random.default_rng(5))
    fd = _Feeder(lag=2.5 * DT)
    fd.start()
    for k in range(1, 4):
        fd.predict(k)
    before = fd.flt.values.atVector(S(3)).copy()
    cov_before = fd.flt.covariance([S(3)])
    fd.measure(1, [np.array([M0[0] + 5.0, M0[1] - 5.0])])  # 5 m off the prediction: informative
    after = fd.flt.values.atVector(S(3))
    assert np.linalg.norm(after - before) > 0.5
    assert np.trace(fd.flt.covariance([S(3)])) < np.trace(cov_before)


def test_removal_is_refused():
    fd = _Feeder(lag=0.0)
    u = GraphUpdate()
    u.removed = [0]
    with pytest.raises(ValueError, match="cannot remove"):
        fd.flt.update(u)


def _underdetermined(fd: _Feeder) -> None:
    v = gtsam.Values()
    v.insert(S(0), np.zeros(4))
    v.insert(S(1), np.zeros(4))
    fd.flt.update(_upd(fd._fs([dynamics_factor(S(0), S(1))]), v, {S(0): 0.0, S(1): DT}))


def test_missing_prior_is_an_error():
    fd = _Feeder(lag=0.0)
    with pytest.raises(np.linalg.LinAlgError):
        _underdetermined(fd)


def test_failed_update_leaves_filter_unchanged():
    fd = _Feeder(lag=0.0)
    with pytest.raises(np.linalg.LinAlgError):
        _underdetermined(fd)
    assert fd.flt.key_time == {} and fd.flt.keys == []
    fd.start()  # a proper first update must still work
    np.testing.assert_allclose(fd.flt.values.atVector(S(0)), M0, **TOL)
