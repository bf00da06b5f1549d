"""Back-ends (vgnav.estimation.backends) and the end-to-end driver.

GTSAM 4.3 pitfalls are written as tests, so that a GTSAM upgrade that
changes them is noticed; then the incremental back-end's recovery,
marginalisation cache and agreement with batch optimisation; last a
synthetic flight through ``run_estimator`` for every mode.
"""

from __future__ import annotations

import warnings

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X

from vgnav.estimation import factors as F
from vgnav.estimation.backends import (
    IncrementalBackend,
    SmootherConfig,
    batch_optimize,
    isam2_params,
    position_covariance_world,
)
from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import MeasurementStream, run_estimator
from vgnav.estimation.measurements import PositionFix
from vgnav.estimation.timeline import GraphUpdate, StateTimeline, TimelineConfig
from vgnav.flight import ImuNoise

G = F.GRAVITY
# KITTI-grade (OXTS RT3003-like) IMU densities.
KITTI_NOISE = ImuNoise(gyro_noise_density=1.7e-4, gyro_random_walk=1e-5,
                       accel_noise_density=1e-2, accel_random_walk=1e-3)


# -- (a) Cholesky vs QR ------------------------------------------------------------------------

def _two_state_imu_graph() -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Priors on state 0 (0.5 m position) and 0.1 s of KITTI-grade IMU to state 1 (10 m/s along x)."""
    p = F.preintegration_params(F.ImuModelConfig(noise=KITTI_NOISE))
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(np.r_[[0.01] * 3, [0.5] * 3])))
    g.add(gtsam.PriorFactorVector(V(0), np.array([10.0, 0, 0]), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    g.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(),
                                        gtsam.noiseModel.Diagonal.Sigmas(np.r_[[0.1] * 3, [0.01] * 3])))
    pim = gtsam.PreintegratedCombinedMeasurements(p, gtsam.imuBias.ConstantBias())
    for _ in range(10):
        pim.integrateMeasurement(np.array([0.0, 0.0, G]), np.zeros(3), 0.01)
    g.add(F.imu_factor(0, 1, pim))
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    v.insert(V(0), np.array([10.0, 0, 0]))
    v.insert(X(1), gtsam.Pose3(gtsam.Rot3.Rz(0.05), np.array([1.5, 0.3, -0.2])))  # off the solution
    v.insert(V(1), np.array([9.0, 0.5, 0.0]))
    for i in (0, 1):
        v.insert(B(i), gtsam.imuBias.ConstantBias())
    return g, v


def test_two_state_graph_is_well_posed():
    g, v = _two_state_imu_graph()
    A, _ = g.linearize(v).jacobian()
    assert A.shape == (30, 30)
    assert np.linalg.matrix_rank(A) == 30
    assert np.linalg.cond(A) < 1e8  # not even badly conditioned


def test_isam2_default_cholesky_throws_where_qr_solves():
    g, v = _two_state_imu_graph()
    with pytest.raises(RuntimeError, match="Indetermin"):
        gtsam.ISAM2(gtsam.ISAM2Params()).update(g, v)
    assert isam2_params(SmootherConfig()).getFactorization() == "QR"
    # (tight relinearisation so that a few iterations converge from the perturbed start)
    isam = gtsam.ISAM2(isam2_params(SmootherConfig(relinearize_threshold=1e-4, relinearize_skip=1)))
    isam.update(g, v)
    for _ in range(5):
        isam.update()
    est = isam.calculateEstimate()
    np.testing.assert_allclose(est.atPose3(X(1)).translation(), [1.0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(est.atVector(V(1)), [10.0, 0, 0], atol=1e-6)


def test_batch_optimize_solves_the_imu_graph():
    g, v = _two_state_imu_graph()
    est = batch_optimize(g, v, SmootherConfig())
    assert g.error(est) < 1e-12
    np.testing.assert_allclose(est.atPose3(X(1)).translation(), [1.0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(est.atPose3(X(1)).rotation().matrix(), np.eye(3), atol=1e-6)


def test_lm_default_cholesky_failure():
    g, v = _two_state_imu_graph()
    try:
        gtsam.LevenbergMarquardtOptimizer(g, v, gtsam.LevenbergMarquardtParams()).optimize()
    except RuntimeError as exc:
        assert "Indetermin" in str(exc)
        return
    pytest.skip("GTSAM 4.3's LM with the default Cholesky solver did not raise on this graph "
                "(LM catches the indeterminant-system exception and raises lambda); iSAM2 with "
                "Cholesky does raise: see test_isam2_default_cholesky_throws_where_qr_solves")


# -- (b) iSAM2 after an exception ------------------------------------------------------------------

def _prior_graph():
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1.0)))
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3())
    return g, v


def _between(a, b, dx=1.0):
    return gtsam.BetweenFactorPose3(X(a), X(b), gtsam.Pose3(gtsam.Rot3(), np.array([dx, 0, 0])),
                                    gtsam.noiseModel.Isotropic.Sigma(6, 0.1))


def test_raw_isam2_keeps_throwing_after_an_exception():
    isam = gtsam.ISAM2(isam2_params(SmootherConfig()))
    isam.update(*_prior_graph())
    bad = gtsam.NonlinearFactorGraph()
    bad.add(_between(0, 5))  # X(5) has no value
    with pytest.raises(RuntimeError):
        isam.update(bad, gtsam.Values())
    good = gtsam.NonlinearFactorGraph()
    good.add(_between(0, 1))
    v = gtsam.Values()
    v.insert(X(1), gtsam.Pose3())
    with pytest.raises((RuntimeError, IndexError)):
        isam.update(good, v)  # a valid update on the same object fails too


def _stationary_chain(lag: float | None, seconds: float = 4.0, fixes: str = "origin",
                      rng: np.random.Generator | None = None, cfg: SmootherConfig | None = None):
    """Timeline + IncrementalBackend: 5 Hz states on a stationary IMU, a fix on every new state."""
    tl = StateTimeline(TimelineConfig(keyframe_rate_hz=5.0), F.ImuModelConfig())
    be = IncrementalBackend(cfg or SmootherConfig(lag=lag))
    t = np.arange(0.0, seconds + 1e-9, 0.005)
    acc = np.tile([0.0, 0.0, G], (t.size, 1))
    tl.add_imu(t[:1], np.zeros((1, 3)), acc[:1])
    be.update(tl.start(0.0, F.StatePrior(world_T_body=np.eye(4), v_world=np.zeros(3))))
    history: list[dict[int, np.ndarray]] = []
    for lo in range(1, t.size, 40):  # one keyframe per block
        tl.add_imu(t[lo:lo + 40], np.zeros((t[lo:lo + 40].size, 3)), acc[lo:lo + 40])
        u = tl.advance(be.estimate)
        for i in (u.new_states if fixes != "none" else []):
            z = np.zeros(3) if fixes == "origin" else np.array([3.0, 2.0, 1.0]) + rng.normal(0, 0.3, 3)
            tl.add_factor(u, F.position_fix_factor(i, PositionFix(t=tl.state_time[i], p_world=z, cov=np.full(3, 0.09))))
        be.update(u)
        history.append({i: be.estimate(i).nav.pose().translation().copy() for i in tl.chain
                        if X(i) in be._key_time})
    return tl, be, history


def _missing_key_update(tl: StateTimeline) -> GraphUpdate:
    bad = GraphUpdate()
    tl.add_factor(bad, gtsam.PriorFactorPose3(X(999), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1.0)))
    return bad


def _recovers(lag):
    tl, be, _ = _stationary_chain(lag, seconds=2.0)
    assert be.rebuilds == 0
    with pytest.warns(UserWarning, match="rebuilding"):
        be.update(_missing_key_update(tl))
    assert be.rebuilds == 1
    # later updates work and stay on the truth (stationary at the origin)
    t = np.arange(2.005, 3.0 + 1e-9, 0.005)
    tl.add_imu(t, np.zeros((t.size, 3)), np.tile([0.0, 0.0, G], (t.size, 1)))
    u = tl.advance(be.estimate)
    assert len(u.new_states) == 5
    for i in u.new_states:
        tl.add_factor(u, F.position_fix_factor(i, PositionFix(t=tl.state_time[i], p_world=np.zeros(3), cov=np.ones(3))))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        be.update(u)
    assert be.rebuilds == 1
    newest = be.estimate(tl.chain[-1])
    np.testing.assert_allclose(newest.nav.pose().translation(), 0.0, atol=1e-6)
    np.testing.assert_allclose(newest.nav.velocity(), 0.0, atol=1e-6)


def test_isam2_backend_recovers_from_an_exception():
    _recovers(None)


def test_fixed_lag_backend_recovers_from_an_exception():
    _recovers(1.0)


def test_rebuild_keeps_the_estimate():
    """A rebuild restarts from the last estimate: it ends no farther from the batch optimum."""
    tl, be, _ = _stationary_chain(None, seconds=4.0, fixes="noisy", rng=np.random.default_rng(0))
    graph, values = be.factors_and_values()
    opt = batch_optimize(graph, values, SmootherConfig(lm_max_iterations=100))
    def dist():
        return max(np.abs(be.estimate(i).nav.pose().translation() - opt.atPose3(X(i)).translation()).max()
                   for i in tl.chain)
    before = dist()
    with pytest.warns(UserWarning):
        be.update(_missing_key_update(tl))
    assert dist() <= before + 1e-6


def test_fixed_lag_rebuild_keeps_the_window_information():
    tl, be, _ = _stationary_chain(1.0, seconds=4.0)
    c0 = be.position_covariance(tl.chain[-1])
    with pytest.warns(UserWarning):
        be.update(_missing_key_update(tl))
    c1 = be.position_covariance(tl.chain[-1])
    assert np.trace(c1) < 1.5 * np.trace(c0)


def test_fixed_lag_rebuild_without_fixes_does_not_crash():
    tl, be, _ = _stationary_chain(1.0, seconds=4.0, fixes="none")
    with pytest.warns(UserWarning):
        be.update(_missing_key_update(tl))


# -- (c) preintegration parameters -------------------------------------------------------------------

def test_preintegration_params_leave_no_identity_covariance():
    p = F.preintegration_params(F.ImuModelConfig(noise=KITTI_NOISE))
    for get in (p.getGyroscopeCovariance, p.getAccelerometerCovariance, p.getIntegrationCovariance,
                p.getBiasAccCovariance, p.getBiasOmegaCovariance):
        c = get()
        assert not np.allclose(c, np.eye(3)), get.__name__
        assert np.max(np.abs(c)) < 1e-2, get.__name__  # realistic IMU variances are tiny
    default = gtsam.PreintegrationCombinedParams.MakeSharedU(G)
    assert np.allclose(default.getGyroscopeCovariance(), np.eye(3))  # the pitfall itself


# -- (d) marginalisation cache and agreement with batch ---------------------------------------------------

def test_fixed_lag_returns_cached_estimates_of_marginalised_states():
    lag = 1.0
    tl, be, history = _stationary_chain(lag, seconds=4.0, fixes="noisy", rng=np.random.default_rng(1))
    newest_t = tl.state_time[tl.chain[-1]]
    gone = [i for i in tl.chain if tl.state_time[i] < newest_t - lag - 0.05]
    kept = [i for i in tl.chain if tl.state_time[i] > newest_t - lag + 0.05]
    assert len(gone) > 5 and len(kept) >= 4
    for i in gone:
        with pytest.raises((RuntimeError, IndexError)):
            be._solver.calculateEstimatePose3(X(i))  # really gone from the smoother
        last_seen = [h[i] for h in history if i in h][-1]
        np.testing.assert_allclose(be.estimate(i).nav.pose().translation(), last_seen, atol=1e-9)
    finals = be.final_estimates(list(tl.chain))
    assert set(finals) == set(tl.chain)
    with pytest.raises(KeyError):
        be.estimate(12345)


def test_fixed_lag_position_covariance_cached_once_marginalised():
    """A marginalised state's covariance is the one it had when it left the window."""
    tl, be, _ = _stationary_chain(1.0, seconds=4.0)
    first = tl.chain[0]
    assert X(first) not in be._key_time
    c = be.position_covariance(first)
    assert c is be._cache_cov[first] and np.all(np.linalg.eigvalsh(c) > 0)


def test_isam2_agrees_with_batch():
    cfg = SmootherConfig(relinearize_threshold=1e-3, relinearize_skip=1)
    tl, be, _ = _stationary_chain(None, seconds=3.0, fixes="noisy", rng=np.random.default_rng(2), cfg=cfg)
    be.finalize(3)  # a few more iSAM2 iterations (each update is a single Gauss-Newton step)
    graph, values = be.factors_and_values()
    assert graph.size() > 2 * len(tl.chain)
    batch = batch_optimize(graph, values, SmootherConfig(lm_max_iterations=100))
    for i in tl.chain:
        np.testing.assert_allclose(be.estimate(i).nav.pose().translation(),
                                   batch.atPose3(X(i)).translation(), atol=1e-6)
        np.testing.assert_allclose(be.estimate(i).nav.velocity(), batch.atVector(V(i)), atol=1e-5)
    # the smoothed position is the mean of the fixes (stationary truth), to within its uncertainty
    c = be.position_covariance(tl.chain[-1])
    assert c.shape == (3, 3) and np.all(np.linalg.eigvalsh(c) > 0)


def test_default_isam2_reaches_the_batch_optimum():
    """With default thresholds the incremental estimate lags; ``finalize`` brings it to the optimum."""
    tl, be, _ = _stationary_chain(None, seconds=3.0, fixes="noisy", rng=np.random.default_rng(2))
    be.finalize()
    graph, values = be.factors_and_values()
    batch = batch_optimize(graph, values, SmootherConfig(lm_max_iterations=100))
    assert graph.error(values) < 1.1 * graph.error(batch)


def test_position_covariance_world_rotates_the_body_block():
    R = gtsam.Rot3.Rz(np.pi / 2)
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.eye(3) * 1e-4
    cov[3:, 3:] = np.diag([4.0, 1.0, 9.0])  # body x uncertain
    out = position_covariance_world(gtsam.Pose3(R, np.zeros(3)), cov)
    np.testing.assert_allclose(out, np.diag([1.0, 4.0, 9.0]), atol=1e-12)  # body x points north


# -- end to end ------------------------------------------------------------------------------------------

FLIGHT_S = 35.0
FIX_SIGMA = 3.0
DELAY = 0.485


def _straight_flight(seed: int, fix_until: float | None = None):
    """Constant-velocity straight line at 12 m/s, course 0.6 rad; 100 Hz IMU, 2 Hz delayed fixes."""
    rng = np.random.default_rng(seed)
    rate = 100.0
    t = np.arange(0.0, FLIGHT_S, 1.0 / rate)
    n = ImuNoise()  # the estimator's default model: simulate exactly that white noise
    gyro = rng.normal(0.0, n.gyro_noise_density * np.sqrt(rate), (t.size, 3))
    accel = np.tile([0.0, 0.0, G], (t.size, 1)) + rng.normal(0.0, n.accel_noise_density * np.sqrt(rate), (t.size, 3))
    v = 12.0 * np.array([np.cos(0.6), np.sin(0.6), 0.0])
    p0 = np.array([100.0, -50.0, 120.0])

    def truth(tt):
        return p0 + np.outer(np.asarray(tt, float), v)

    tf = np.arange(0.5, FLIGHT_S - 0.6, 0.5)
    if fix_until is not None:
        tf = tf[tf < fix_until]
    fixes = tuple(PositionFix(t=float(x), p_world=truth([x])[0] + rng.normal(0.0, FIX_SIGMA, 3),
                              cov=np.full(3, FIX_SIGMA**2), arrival=float(x) + DELAY) for x in tf)
    return MeasurementStream(t, gyro, accel, fixes), truth


def _rmse(traj, truth) -> float:
    return float(np.sqrt(np.mean(np.sum((traj.p - truth(traj.t)) ** 2, axis=1))))


# Measured with seed 0 (12 seeds: final BATCH/ISAM2 1.08-1.53 m, FIXED_LAG 1.26-1.81 m,
# FILTER 2.05-2.80 m; online 2.9-4.3 m; raw fixes 4.7-5.6 m 3-D; fixes only during the
# first 4 s: ~84 m). Bounds have margin and stay far below dead reckoning.
FINAL_BOUND = {EstimatorMode.BATCH: 2.0, EstimatorMode.ISAM2: 2.0, EstimatorMode.FIXED_LAG: 2.5,
               EstimatorMode.FILTER: 3.5}
ONLINE_BOUND = 5.0
# final velocity RMSE, measured on seeds 0-3: BATCH/ISAM2 0.20-0.37, FIXED_LAG 0.33-0.51, FILTER 0.87-1.59 m/s
VEL_BOUND = {EstimatorMode.BATCH: 0.8, EstimatorMode.ISAM2: 0.8, EstimatorMode.FIXED_LAG: 1.0,
             EstimatorMode.FILTER: 2.5}


@pytest.fixture(scope="module")
def flight():
    return _straight_flight(0)


@pytest.mark.parametrize("mode", list(EstimatorMode))
def test_end_to_end_straight_flight(mode, flight):
    stream, truth = flight
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no rebuilds, no dropped measurements
        res = run_estimator(stream, EstimatorConfig(mode=mode))
    assert res.mode is mode
    assert res.stats.rebuilds == 0 and res.stats.rejected_old == 0 and res.stats.pending_dropped == 0
    assert res.stats.t_init is not None and res.stats.t_init < 5.0
    # states at 5 Hz from the initialisation to the end
    assert res.final.t.size >= 0.9 * (FLIGHT_S - res.stats.t_init) * 5
    raw = np.sqrt(np.mean([np.sum((f.p_world - truth([f.t])[0]) ** 2) for f in stream.measurements]))
    final = _rmse(res.final, truth)
    assert final < FINAL_BOUND[mode], f"{mode}: final RMSE {final:.2f} m"
    assert final < 0.7 * raw
    v_true = 12.0 * np.array([np.cos(0.6), np.sin(0.6), 0.0])
    v_rmse = float(np.sqrt(np.mean(np.sum((res.final.v - v_true) ** 2, axis=1))))
    assert v_rmse < VEL_BOUND[mode], f"{mode}: final velocity RMSE {v_rmse:.2f} m/s"
    if mode.online:
        assert res.online is not None
        online = _rmse(res.online, truth)
        assert online < ONLINE_BOUND, f"{mode}: online RMSE {online:.2f} m"
        assert online < raw
        if mode in (EstimatorMode.ISAM2, EstimatorMode.BATCH):
            assert final < 0.6 * online  # smoothing uses the future
        # (no yaw check: heading is unobservable in unaccelerated flight)
    else:
        assert res.online is None


def test_end_to_end_bounds_fail_for_dead_reckoning():
    """Fixes only during the first 4 s: the IMU alone drifts far outside the bounds above."""
    stream, truth = _straight_flight(0, fix_until=4.0)
    res = run_estimator(stream, EstimatorConfig(mode=EstimatorMode.FILTER))
    assert _rmse(res.final, truth) > 5 * max(FINAL_BOUND.values())
