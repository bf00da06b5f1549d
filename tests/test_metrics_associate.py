"""Time association: interpolation, dropping, gap guard."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.errors import VgnavError
from vgnav.metrics.associate import associate
from vgnav.trajectory import Trajectory


def _yaw_traj(t, rate=0.1, speed=(1.0, -2.0, 0.5), p0=(100.0, 200.0, 30.0)):
    t = np.asarray(t, dtype=float)
    p = np.asarray(p0) + t[:, None] * np.asarray(speed)
    q_xyzw = Rotation.from_euler("z", rate * t[:, None]).as_quat()
    return Trajectory(t=t, p=p, q_wxyz=q_xyzw[:, [3, 0, 1, 2]])


def test_linear_ground_truth_is_interpolated_exactly():
    gt = _yaw_traj(np.arange(0.0, 10.01, 0.5))
    t_est = np.array([0.0, 0.25, 3.3, 7.77, 10.0])
    est = _yaw_traj(t_est)  # the exact truth at these times
    a = associate(est, gt, max_gap=1.0)
    assert (a.n_outside, a.n_gap, len(a.est)) == (0, 0, 5)
    np.testing.assert_allclose(a.gt.p, est.p, atol=1e-12)
    # slerp of a constant-rate yaw is exact
    ang = (a.gt.rotations.inv() * est.rotations).magnitude()
    np.testing.assert_allclose(ang, 0.0, atol=1e-12)
    np.testing.assert_array_equal(a.gt.t, est.t)


def test_outside_samples_are_dropped_and_counted():
    gt = _yaw_traj(np.arange(10.0, 20.01, 0.1))
    est = _yaw_traj(np.arange(5.0, 25.0, 1.0))  # 5..24
    a = associate(est, gt)
    assert a.n_outside == 5 + 4  # 5..9 and 21..24
    np.testing.assert_array_equal(a.est.t, np.arange(10.0, 20.01, 1.0))
    np.testing.assert_array_equal(a.index, np.arange(5, 16))
    assert a.n_dropped == 9


def test_gap_guard():
    t_gt = np.concatenate([np.arange(0.0, 5.01, 0.1), np.arange(8.0, 10.01, 0.1)])  # 3 s gap
    gt = _yaw_traj(t_gt)
    est = _yaw_traj(np.array([1.0, 5.0, 6.0, 7.5, 8.0, 9.0]))
    a = associate(est, gt, max_gap=1.0)
    assert a.n_gap == 2 and a.n_outside == 0  # 6.0 and 7.5 lie in the gap
    np.testing.assert_allclose(a.est.t, [1.0, 5.0, 8.0, 9.0])  # gap ends (GT samples) kept
    a_off = associate(est, gt, max_gap=None)
    assert a_off.n_gap == 0 and len(a_off.est) == 6


def test_too_few_matches_is_a_clear_error():
    gt = _yaw_traj(np.arange(0.0, 10.0, 0.1))
    est = _yaw_traj(np.array([1.7e9, 1.7e9 + 1]))
    with pytest.raises(VgnavError, match=r"only 0 of 2 .*same clock"):
        associate(est, gt)


def test_keeps_estimate_covariance():
    gt = _yaw_traj(np.arange(0.0, 10.0, 0.1))
    t = np.array([1.0, 2.0, 30.0])
    base = _yaw_traj(t)
    cov = np.stack([np.eye(3) * k for k in (1.0, 2.0, 3.0)])
    est = Trajectory(t=base.t, p=base.p, q_wxyz=base.q_wxyz, cov_p=cov)
    a = associate(est, gt)
    np.testing.assert_array_equal(a.est.cov_p, cov[:2])


def test_rounding_at_span_ends_is_tolerated():
    gt = _yaw_traj(np.arange(0.0, 2.01, 0.5))
    est = _yaw_traj(np.array([-5e-7, 1.0, 2.0 + 5e-7, 2.01]))
    a = associate(est, gt)
    assert a.n_outside == 1 and len(a.est) == 3
    np.testing.assert_allclose(a.gt.p[[0, 2]], gt.p[[0, -1]], atol=1e-12)
