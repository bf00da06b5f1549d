"""Heading (yaw) measurements: the factor (:func:`vgnav.estimation.factors.heading_factor`) and
Layer 1's heading as one (:func:`vgnav.pipelines.satloc.heading_fix`).

Checked against closed forms and finite differences: the residual is the wrapped yaw
difference, its analytic Jacobian matches central differences through GTSAM's own
retraction at any attitude, it is blind to roll, pitch and translation, and in a small
graph the optimum sits where the sigmas say.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.estimation.factors import heading_factor, heading_residual, unary_factor, wrap_angle
from vgnav.estimation.measurements import HeadingFix
from vgnav.pipelines.satloc import heading_fix

X0 = gtsam.symbol("x", 0)


def _pose(rpy_deg, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def _world_yaw(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def _whitened(m: HeadingFix, T: np.ndarray) -> float:
    v = gtsam.Values()
    v.insert(X0, gtsam.Pose3(T))
    return math.sqrt(2.0 * heading_factor(0, m).error(v))


ATTITUDES = [(0.0, 0.0, 30.0), (4.0, -3.0, -150.0), (170.0, 5.0, 80.0), (20.0, 60.0, 179.5), (-10.0, -75.0, -90.0)]


@pytest.mark.parametrize("rpy", ATTITUDES)
def test_heading_jacobian_matches_finite_differences(rpy) -> None:
    T = gtsam.Pose3(_pose(rpy, [1.0, 2.0, 3.0]))
    z = _world_yaw(T.rotation().matrix()) + 0.1
    _, H = heading_residual(T.rotation().matrix(), z)
    num = np.zeros((1, 6))
    eps = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        rp, _ = heading_residual(T.retract(d).rotation().matrix(), z)
        rm, _ = heading_residual(T.retract(-d).rotation().matrix(), z)
        num[0, k] = (rp - rm) / (2 * eps)
    np.testing.assert_allclose(H, num, atol=1e-7)
    # the custom factor hands GTSAM the same Jacobian
    v = gtsam.Values()
    v.insert(X0, T)
    lin = heading_factor(0, HeadingFix(t=0.0, yaw=z, sigma=1.0)).linearize(v)
    A, _ = lin.jacobian()
    np.testing.assert_allclose(A, H, atol=1e-9)


def test_heading_residual_wraps_and_ignores_roll_pitch_translation() -> None:
    R = _pose((0.0, 0.0, 179.0), [0, 0, 0])[:3, :3]
    r, _ = heading_residual(R, math.radians(-179.0))       # 2 deg apart across the +-pi seam
    assert r == pytest.approx(math.radians(-2.0), abs=1e-12)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    m = HeadingFix(t=0.0, yaw=math.radians(40.0), sigma=math.radians(0.5))
    T = _pose((0.0, 0.0, 40.0), [10.0, -20.0, 150.0])
    assert _whitened(m, T) == pytest.approx(0.0, abs=1e-9)
    for d_deg in (0.5, -1.0):
        Ty = T.copy()
        Ty[:3, :3] = Rotation.from_euler("z", d_deg, degrees=True).as_matrix() @ T[:3, :3]
        assert _whitened(m, Ty) == pytest.approx(abs(d_deg) / 0.5, rel=1e-6)
    for axis in ("x", "y"):                                  # world-horizontal tilts of a level body
        Tr = T.copy()
        Tr[:3, :3] = Rotation.from_euler(axis, 3.0, degrees=True).as_matrix() @ T[:3, :3]
        assert _whitened(m, Tr) < 0.05 * 3.0 / 0.5
    Tt = T.copy()
    Tt[:3, 3] += [30.0, -40.0, 10.0]
    assert _whitened(m, Tt) == pytest.approx(0.0, abs=1e-9)
    assert isinstance(unary_factor(0, m), gtsam.CustomFactor)


@pytest.mark.parametrize("rpy", ATTITUDES[:3])
def test_heading_fix_is_the_predicted_yaw_minus_the_error(rpy) -> None:
    pred = _pose(rpy, [10.0, -20.0, 150.0])
    m = heading_fix(3.0, pred, heading_error_deg=2.0, sigma_deg=0.5, arrival=3.5, robust=False)
    assert isinstance(m, HeadingFix) and m.t == 3.0 and m.arrival == 3.5 and not m.robust
    # true heading = predicted heading rotated by -2 deg about world up
    true_R = Rotation.from_euler("z", -2.0, degrees=True).as_matrix() @ pred[:3, :3]
    assert wrap_angle(m.yaw - _world_yaw(true_R)) == pytest.approx(0.0, abs=1e-12)
    assert m.sigma == pytest.approx(math.radians(0.5))


def test_heading_fix_pulls_a_yaw_estimate() -> None:
    """A prior pose 3 deg off in yaw plus the heading: the optimum sits where the sigmas say."""
    truth = _pose((1.0, -2.0, 40.0), [0.0, 0.0, 120.0])
    pred = truth.copy()
    pred[:3, :3] = Rotation.from_euler("z", 3.0, degrees=True).as_matrix() @ truth[:3, :3]
    m = heading_fix(0.0, pred, heading_error_deg=3.0, sigma_deg=0.2, robust=False)
    g = gtsam.NonlinearFactorGraph()
    # the prediction as a prior: 1 deg per rotation axis, 1 m per translation axis (world yaw sigma 1 deg)
    g.add(gtsam.PriorFactorPose3(X0, gtsam.Pose3(pred),
                                 gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, math.radians(1.0)), np.ones(3)])))
    g.add(heading_factor(0, m))
    v = gtsam.Values()
    v.insert(X0, gtsam.Pose3(pred))
    est = gtsam.LevenbergMarquardtOptimizer(g, v).optimize().atPose3(X0).matrix()
    yaw_err = math.degrees(_world_yaw(est[:3, :3]) - _world_yaw(truth[:3, :3]))
    # information-weighted mean of 3 deg (sigma 1) and 0 deg (sigma 0.2): 3 * 0.04 / 1.04
    assert yaw_err == pytest.approx(3.0 * 0.04 / 1.04, abs=0.02)
    np.testing.assert_allclose(est[:3, 3], pred[:3, 3], atol=1e-3)


def test_heading_fix_rejects_bad_values() -> None:
    for bad in (dict(yaw=float("nan"), sigma=0.1), dict(yaw=0.0, sigma=0.0), dict(yaw=0.0, sigma=float("inf"))):
        with pytest.raises(ValueError):
            HeadingFix(t=0.0, **bad)
