"""The filter's start-up smoother and its hand-over to the EKF (vgnav.estimation.filter_bootstrap).

* The hand-over's square-root information is the marginal of the kept keys: checked
  against GTSAM's own ``Marginals`` on a small nonlinear graph (Pose3 + vector keys).
* On turning flights of two families the simulator's default survey never flies (a
  figure-8 at 15 m/s, aggressive 2-3 g turns), fixes every 0.5 s delayed 0.485 s, the
  filter stays locked: online error never above 10 sigma of the fix noise from 20 s after
  its first state (issue 11, section 2). The plain EKF from a course-of-fixes prior ran to
  87 m on the figure-8 (seed 1) while the fixes kept arriving.
"""

from __future__ import annotations

import warnings

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import V, X

from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.filter_bootstrap import attitude_sigmas_world, window_information
from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
from vgnav.runner import estimator_config
from vgnav.sim import FixParams, Scenario, SimConfig, simulate


def _small_graph(rng: np.random.Generator):
    """Three poses and velocities chained by noisy between factors, one prior, two 'fixes'."""
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    poses = [gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.normal(0, 0.3, 3)), rng.normal(0, 5, 3)) for _ in range(3)]
    g.add(gtsam.PriorFactorPose3(X(0), poses[0], gtsam.noiseModel.Diagonal.Sigmas(np.r_[[0.1] * 3, [1.0] * 3])))
    g.add(gtsam.PriorFactorVector(V(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 2.0)))
    for k in range(2):
        d = poses[k].between(poses[k + 1])
        g.add(gtsam.BetweenFactorPose3(X(k), X(k + 1), d, gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[[0.05] * 3, [0.3] * 3])))
        g.add(gtsam.BetweenFactorVector(V(k), V(k + 1), np.ones(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.5)))
    for k in (1, 2):
        g.add(gtsam.GPSFactor(X(k), poses[k].translation() + rng.normal(0, 1, 3), gtsam.noiseModel.Isotropic.Sigma(3, 1.5)))
    for k in range(3):  # the linearisation point: off the truth, as in a real run
        v.insert(X(k), poses[k].retract(rng.normal(0, 0.05, 6)))
        v.insert(V(k), rng.normal(0, 0.5, 3))
    return g, v


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_window_information_is_the_marginal(seed):
    g, v = _small_graph(np.random.default_rng(seed))
    marg, keep = [X(0), V(0), X(1), V(1)], [X(2), V(2)]
    dims = {X(k): 6 for k in range(3)} | {V(k): 3 for k in range(3)}
    R = window_information(g, v, marg, keep, dims)
    assert R is not None and np.allclose(R, np.triu(R))
    cov = np.linalg.inv(R.T @ R)
    ref = gtsam.Marginals(g, v).jointMarginalCovariance(keep).fullMatrix()
    np.testing.assert_allclose(cov, ref, rtol=1e-8, atol=1e-10)


def test_window_information_refuses_an_undetermined_window():
    g, v = _small_graph(np.random.default_rng(3))
    v.insert(X(9), gtsam.Pose3())  # a key no factor constrains
    g.add(gtsam.PriorFactorVector(V(9), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)))
    v.insert(V(9), np.zeros(3))
    dims = {X(k): 6 for k in (0, 1, 2, 9)} | {V(k): 3 for k in (0, 1, 2, 9)}
    # enough rows in all, but X(9)'s columns are empty: a zero pivot
    assert window_information(g, v, [X(0), V(0), X(1), V(1)], [X(2), V(2), X(9), V(9)], dims) is None


def test_attitude_sigmas_world_rotates_the_body_covariance():
    # body frame rolled 90 deg about x: body y points world up, so a body-y rotation
    # sigma is a world-up (yaw) sigma
    pose = gtsam.Pose3(gtsam.Rot3.Rx(np.pi / 2), np.zeros(3))
    cov = np.diag([0.01, 0.04, 0.09, 1, 1, 1]) ** 1.0
    s = attitude_sigmas_world(pose, cov)
    np.testing.assert_allclose(s, [0.1, 0.3, 0.2], atol=1e-12)


@pytest.mark.parametrize("scenario,seed", [(Scenario.FIGURE8, 1), (Scenario.AGGRESSIVE_TURNS, 2)])
def test_filter_stays_locked_on_turning_flights(scenario, seed):
    sigma = 3.0
    fl = simulate(SimConfig(scenario, seed=seed, duration=90.0,
                            fix=FixParams(rate_hz=2.0, delay_s=0.485, sigma_h=sigma, sigma_v=sigma)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stream = flight_stream(fl)
        res = run_estimator(stream, estimator_config(fl, EstimatorMode.FILTER, EstimatorConfig()))
    gt = groundtruth_trajectory(fl)
    on = res.online
    err = np.linalg.norm(on.p - gt.interpolate(on.t).p, axis=1)
    settled = on.t >= on.t[0] + 20.0
    assert settled.sum() > 200
    assert err[settled].max() < 10 * sigma, f"online error up to {err[settled].max():.1f} m while aided"
    assert np.sqrt(np.mean(err ** 2)) < 2.0 * sigma
    # the start-up smoother handed over to the EKF (its estimates are the filter's from then on)
    assert res.stats.filter_handover_s is not None
