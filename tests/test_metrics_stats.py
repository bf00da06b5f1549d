"""Error statistics against closed forms and independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from vgnav.metrics.stats import (error_stats, integrated_squared_error, nees, nees_values,
                                 per_axis_mean_abs, per_axis_rmse, relative_pose_error,
                                 rpe_pairs, success_rate)


def test_error_stats_closed_form():
    # norms 3, 4, 12 (3-4-0, 0-0-4, 12-0-0 arranged on different axes)
    err = np.array([[3.0, 0, 0], [0, 0, -4.0], [0, 12.0, 0]])
    s = error_stats(err)
    assert s.rmse == pytest.approx(np.sqrt((9 + 16 + 144) / 3))
    assert (s.mean, s.median, s.max) == pytest.approx((19 / 3, 4.0, 12.0))
    np.testing.assert_allclose(per_axis_rmse(err), np.sqrt([9 / 3, 144 / 3, 16 / 3]))
    np.testing.assert_allclose(per_axis_mean_abs(err), [1.0, 4.0, 4 / 3])


def test_success_rate_closed_form():
    # Straight line along x, unit segments of length 1,2,3,4 (total 10).
    x = np.array([0.0, 1.0, 3.0, 6.0, 10.0])
    p = np.column_stack([x, np.zeros(5), np.zeros(5)])
    err = np.array([1.0, 2.0, 30.0, 5.0, 6.0])
    # segments: [0,1] ok (1), [1,3] no (end 30), [3,6] no (start 30), [6,10] ok (4)
    assert success_rate(p, err, 25.0) == pytest.approx(0.5)
    assert success_rate(p, np.full(5, 24.99), 25.0) == 1.0
    assert success_rate(p, np.full(5, 25.0), 25.0) == 0.0  # "below" is strict
    assert np.isnan(success_rate(np.zeros((4, 3)), np.zeros(4)))


def test_success_rate_uses_path_length_not_sample_count():
    # Dense samples in a short bad stretch, sparse over a long good stretch.
    x = np.concatenate([np.linspace(0, 1, 101), [100.0]])
    p = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    err = np.where(x <= 1.0, 100.0, 0.0)
    err[100] = 0.0  # x = 1: good, so the last segment (1 -> 100) is good
    assert success_rate(p, err) == pytest.approx(99.0 / 100.0)


def test_integrated_squared_error_constant_offset():
    n, duration = 51, 12.5
    t = 100.0 + np.linspace(0.0, duration, n)
    d = np.array([2.0, -3.0, 0.5])
    ise = integrated_squared_error(t, np.tile(d, (n, 1)))
    np.testing.assert_allclose(ise, d ** 2 * duration, rtol=1e-12)


def test_integrated_squared_error_excludes_last_sample():
    # Δ_i = a i h on a uniform grid: Σ_{i=0}^{N-2} (a i h)² h = a² h³ (N-2)(N-1)(2N-3)/6
    n, h, a = 40, 0.25, 1.5
    t = np.arange(n) * h
    err = np.zeros((n, 3))
    err[:, 1] = a * t
    err[-1, :] = 1e6  # the last sample only closes the last interval
    expected = a ** 2 * h ** 3 * (n - 2) * (n - 1) * (2 * n - 3) / 6
    ise = integrated_squared_error(t, err)
    assert ise[1] == pytest.approx(expected, rel=1e-12)
    assert ise[0] == 0.0 and ise[2] == 0.0


def test_irregular_steps():
    t = np.array([0.0, 1.0, 1.5, 4.0])
    err = np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [99.0, 0, 0]])
    assert integrated_squared_error(t, err)[0] == pytest.approx(1 * 1 + 4 * 0.5 + 9 * 2.5)


def _identity(n):
    return Rotation.identity(n)


def test_rpe_constant_drift():
    # GT flies along x at 5 m/s; the estimate drifts at a constant velocity c.
    t = np.arange(0.0, 20.0, 0.1)
    p_gt = np.column_stack([5.0 * t, np.zeros_like(t), 50 + np.zeros_like(t)])
    c = np.array([0.3, -0.4, 1.2])  # |c| = 1.3 m/s
    p_est = p_gt + t[:, None] * c
    for delta in (1.0, 2.5):
        res = relative_pose_error(t, p_est, _identity(t.size), p_gt, _identity(t.size), delta)
        assert res.trans_rmse == pytest.approx(1.3 * delta, rel=1e-9)
        assert res.rot_rmse_deg == pytest.approx(0.0, abs=1e-9)
        assert res.n_pairs == np.sum(t + delta <= t[-1] + 1e-9)


def test_rpe_rotational_drift_and_body_frame():
    t = np.arange(0.0, 10.0, 0.05)
    omega = np.radians(2.0)  # estimate yaw drifts 2 deg/s, position still
    r_est = Rotation.from_euler("z", omega * t[:, None])
    p = np.tile([10.0, 20.0, 30.0], (t.size, 1))
    res = relative_pose_error(t, p, r_est, p, _identity(t.size), delta=2.0)
    assert res.rot_rmse_deg == pytest.approx(4.0, rel=1e-9)
    assert res.trans_rmse == pytest.approx(0.0, abs=1e-12)
    # Relative translation is expressed in body frame i: GT yawed +90 deg moving
    # along world y is "forward"; an estimate with zero yaw moving along y is "left".
    r_gt = Rotation.from_euler("z", np.full((t.size, 1), 90.0), degrees=True)
    p_move = np.column_stack([np.zeros_like(t), t, np.zeros_like(t)])
    res2 = relative_pose_error(t, p_move, _identity(t.size), p_move, r_gt, delta=1.0)
    # gt rel t = (1, 0, 0), est rel t = (0, 1, 0): error sqrt(2); both relative
    # rotations are the identity
    assert res2.trans_rmse == pytest.approx(np.sqrt(2.0), rel=1e-9)
    assert res2.rot_rmse_deg == pytest.approx(0.0, abs=1e-9)


def test_rpe_pairs_skip_gaps_and_short_trajectories():
    t = np.array([0.0, 1.0, 2.0, 10.0, 11.0])
    i, j = rpe_pairs(t, 1.0)
    assert list(zip(i, j)) == [(0, 1), (1, 2), (3, 4)]
    res = relative_pose_error(t[:2], np.zeros((2, 3)), _identity(2), np.zeros((2, 3)),
                              _identity(2), delta=5.0)
    assert res.n_pairs == 0 and np.isnan(res.trans_rmse)


def test_nees_closed_form():
    err = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 2.0]])
    cov = np.array([np.diag([1.0, 4.0, 9.0]), [[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 4.0]]])
    np.testing.assert_allclose(nees_values(err, cov), [3.0, 1.0])
    # correlated case: e = (1, 1, 0), P = [[2,1],[1,2]] (+ z) -> e^T P^-1 e = 2/3
    assert nees_values(np.array([[1.0, 1.0, 0.0]]), cov[1:])[0] == pytest.approx(2.0 / 3.0)
    res = nees(err, cov)
    assert res.mean == pytest.approx(2.0)
    assert res.bounds == pytest.approx((chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)))
    assert res.share_in_bounds == 1.0
    assert res.mean_bounds == pytest.approx((chi2.ppf(0.025, 6) / 2, chi2.ppf(0.975, 6) / 2))


def test_nees_statistics_of_consistent_samples():
    rng = np.random.default_rng(12345)
    n = 4000
    a = rng.normal(size=(n, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2) + 0.05 * np.eye(3)
    chol = np.linalg.cholesky(cov)
    err = np.einsum("nij,nj->ni", chol, rng.normal(size=(n, 3)))
    res = nees(err, cov)
    # mean NEES of 4000 chi²(3) draws has std sqrt(6/4000) ≈ 0.039
    assert 2.8 < res.mean < 3.2
    assert res.mean_bounds[0] < 3.0 < res.mean_bounds[1]
    assert 0.93 < res.share_in_bounds < 0.97
    # overconfident covariances are detected
    assert nees(err, cov / 4.0).mean > 10.0
