"""Layer 1's heading as an estimator measurement (:func:`vgnav.pipelines.satloc.heading_fix`).

Checked on the GTSAM factor the estimator builds from it: the whitened error must respond
to a world-yaw offset with 1/sigma and be blind (to within the loose sigmas) to roll,
pitch and translation offsets, whatever the body attitude.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.estimation.factors import landmark_pose_factor
from vgnav.estimation.measurements import LandmarkPoseFix
from vgnav.pipelines.satloc import heading_fix


def _pose(rpy_deg, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def _whitened_norm(m: LandmarkPoseFix, T: np.ndarray) -> float:
    f = landmark_pose_factor(0, m)
    v = gtsam.Values()
    v.insert(gtsam.symbol("x", 0), gtsam.Pose3(T))
    return math.sqrt(2.0 * f.error(v))


def _world_yaw(R: np.ndarray) -> float:
    return math.atan2(R[1, 0], R[0, 0])


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 30.0), (4.0, -3.0, -150.0), (170.0, 5.0, 80.0)])
def test_heading_fix_corrects_the_yaw_only(rpy) -> None:
    pred = _pose(rpy, [10.0, -20.0, 150.0])
    m = heading_fix(3.0, pred, heading_error_deg=2.0, sigma_deg=0.5, arrival=3.5, robust=False)
    assert m.t == 3.0 and m.arrival == 3.5 and not m.robust
    # measured pose = predicted one rotated by -2 deg about world up (true heading = assumed - error)
    dR = m.world_T_body[:3, :3] @ pred[:3, :3].T
    np.testing.assert_allclose(dR, Rotation.from_euler("z", -2.0, degrees=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(m.world_T_body[:3, 3], pred[:3, 3])
    # the covariance in world axes: sigma about up, loose about east/north
    Rb = m.world_T_body[:3, :3]
    cw = Rb @ m.cov[:3, :3] @ Rb.T
    np.testing.assert_allclose(cw, np.diag([1.0, 1.0, math.radians(0.5) ** 2]), atol=1e-12)
    # on the factor: a world-yaw offset of d costs d / sigma, roll/pitch/translation offsets ~nothing
    T = m.world_T_body
    for d_deg in (0.5, -1.0):
        Ty = T.copy()
        Ty[:3, :3] = Rotation.from_euler("z", d_deg, degrees=True).as_matrix() @ T[:3, :3]
        assert _whitened_norm(m, Ty) == pytest.approx(abs(d_deg) / 0.5, rel=1e-3)
    for axis in ("x", "y"):
        Tr = T.copy()
        Tr[:3, :3] = Rotation.from_euler(axis, 2.0, degrees=True).as_matrix() @ T[:3, :3]
        assert _whitened_norm(m, Tr) < 0.05
    Tt = T.copy()
    Tt[:3, 3] += [30.0, -40.0, 10.0]
    assert _whitened_norm(m, Tt) < 0.06


def test_heading_fix_pulls_a_yaw_estimate() -> None:
    """A prior pose 3 deg off in yaw plus the heading fix: the optimum sits where the sigmas say."""
    truth = _pose((1.0, -2.0, 40.0), [0.0, 0.0, 120.0])
    pred = truth.copy()
    pred[:3, :3] = Rotation.from_euler("z", 3.0, degrees=True).as_matrix() @ truth[:3, :3]
    m = heading_fix(0.0, pred, heading_error_deg=3.0, sigma_deg=0.2, robust=False)
    g = gtsam.NonlinearFactorGraph()
    key = gtsam.symbol("x", 0)
    # the prediction as a prior: 1 deg per rotation axis, 1 m per translation axis (world yaw sigma 1 deg)
    g.add(gtsam.PriorFactorPose3(key, gtsam.Pose3(pred),
                                 gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, math.radians(1.0)), np.ones(3)])))
    g.add(landmark_pose_factor(0, m))
    v = gtsam.Values()
    v.insert(key, gtsam.Pose3(pred))
    est = gtsam.LevenbergMarquardtOptimizer(g, v).optimize().atPose3(key).matrix()
    yaw_err = math.degrees(_world_yaw(est[:3, :3]) - _world_yaw(truth[:3, :3]))
    # information-weighted mean of 3 deg (sigma 1) and 0 deg (sigma 0.2): 3 * 0.04 / 1.04
    assert yaw_err == pytest.approx(3.0 * 0.04 / 1.04, abs=0.02)
    np.testing.assert_allclose(est[:3, 3], pred[:3, 3], atol=1e-3)
