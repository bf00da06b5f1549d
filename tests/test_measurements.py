"""Validation of the estimator's measurement dataclasses (vgnav.estimation.measurements)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vgnav.estimation.measurements import (
    ImuSample,
    LandmarkPoseFix,
    PositionFix,
    RelativePose,
    WorldDisplacement,
    WorldVelocity,
    arrival_time,
)

from vgnav.sensors.baro import BaroAltitude  # noqa: E402  (a plug-in measurement, same checks)

NAN = float("nan")
NOT_PD = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])   # symmetric, eigenvalue -1
NOT_SYM = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def test_valid_measurements_construct_and_freeze():
    f = PositionFix(t=1.0, p_world=[1, 2, 3], cov=[1.0, 2.0, 3.0], arrival=1.5)
    np.testing.assert_allclose(f.cov, np.diag([1.0, 2.0, 3.0]))  # (3,) means diagonal
    assert f.p_world.dtype == float and not f.p_world.flags.writeable and not f.cov.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.t = 2.0
    assert arrival_time(f) == 1.5
    assert arrival_time(PositionFix(t=1.0, p_world=np.zeros(3), cov=np.ones(3))) == 1.0
    rp = RelativePose(t_from=0.0, t_to=0.2, from_T_to=np.eye(4), cov=np.eye(6))
    assert rp.t == 0.2 and arrival_time(rp) == 0.2
    wd = WorldDisplacement(t_from=0.0, t_to=0.2, d_world=[1.0], cov=[[0.1]], axes=(2,))
    assert wd.d_world.shape == (1,)


# -- NaN / non-finite values -----------------------------------------------------------------

@pytest.mark.parametrize("make", [
    lambda: ImuSample(t=0.0, gyro=[0, NAN, 0], accel=[0, 0, 9.8]),
    lambda: ImuSample(t=0.0, gyro=[0, 0, 0], accel=[0, 0, np.inf]),
    lambda: PositionFix(t=0.0, p_world=[NAN, 0, 0], cov=np.ones(3)),
    lambda: PositionFix(t=NAN, p_world=[0, 0, 0], cov=np.ones(3)),
    lambda: PositionFix(t=0.0, p_world=[0, 0, 0], cov=[1.0, NAN, 1.0]),
    lambda: PositionFix(t=0.0, p_world=[0, 0, 0], cov=np.ones(3), lever_arm_body=[0, NAN, 0]),
    lambda: BaroAltitude(t=0.0, altitude=NAN, sigma=1.0),
    lambda: BaroAltitude(t=0.0, altitude=10.0, sigma=NAN),
    lambda: LandmarkPoseFix(t=0.0, world_T_body=np.full((4, 4), NAN), cov=np.eye(6)),
    lambda: RelativePose(t_from=0.0, t_to=1.0, from_T_to=np.eye(4) * NAN, cov=np.eye(6)),
    lambda: WorldDisplacement(t_from=0.0, t_to=1.0, d_world=[NAN, 0.0], cov=np.eye(2)),
    lambda: WorldVelocity(t=0.0, v_world=[1.0, NAN], cov=np.eye(2)),
])
def test_non_finite_values_raise(make):
    with pytest.raises(ValueError):
        make()


# -- covariances ---------------------------------------------------------------------------

@pytest.mark.parametrize("cov,match", [
    (NOT_PD, "positive definite"),
    (np.zeros((3, 3)), "positive definite"),
    (np.diag([1.0, 0.0, 1.0]), "positive definite"),
    (np.array([1.0, -1.0, 1.0]), "positive definite"),
    (NOT_SYM, "symmetric"),
    (np.eye(2), "3x3"),
    (np.ones(4), "3x3"),
])
def test_bad_position_covariance_raises(cov, match):
    with pytest.raises(ValueError, match=match):
        PositionFix(t=0.0, p_world=np.zeros(3), cov=cov)


def test_bad_pose_covariances_raise():
    bad6 = np.eye(6)
    bad6[5, 5] = -1e-3
    with pytest.raises(ValueError, match="positive definite"):
        LandmarkPoseFix(t=0.0, world_T_body=np.eye(4), cov=bad6)
    with pytest.raises(ValueError, match="positive definite"):
        RelativePose(t_from=0.0, t_to=1.0, from_T_to=np.eye(4), cov=bad6)
    with pytest.raises(ValueError):
        LandmarkPoseFix(t=0.0, world_T_body=np.eye(4), cov=np.eye(3))
    with pytest.raises(ValueError):
        WorldVelocity(t=0.0, v_world=[1.0, 2.0], cov=np.eye(3))  # 2 axes need a 2x2


def test_baro_sigma_must_be_positive():
    for s in (0.0, -1.0):
        with pytest.raises(ValueError):
            BaroAltitude(t=0.0, altitude=10.0, sigma=s)


# -- times ---------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [
    lambda a: PositionFix(t=1.0, p_world=np.zeros(3), cov=np.ones(3), arrival=a),
    lambda a: BaroAltitude(t=1.0, altitude=0.0, sigma=1.0, arrival=a),
    lambda a: LandmarkPoseFix(t=1.0, world_T_body=np.eye(4), cov=np.eye(6), arrival=a),
    lambda a: RelativePose(t_from=0.5, t_to=1.0, from_T_to=np.eye(4), cov=np.eye(6), arrival=a),
    lambda a: WorldDisplacement(t_from=0.5, t_to=1.0, d_world=[0.0, 0.0], cov=np.eye(2), arrival=a),
    lambda a: WorldVelocity(t=1.0, v_world=[0.0, 0.0], cov=np.eye(2), arrival=a),
])
def test_arrival_before_capture_raises(make):
    with pytest.raises(ValueError, match="precedes capture"):
        make(0.9)
    assert arrival_time(make(1.0)) == 1.0  # arrival == capture is fine
    assert arrival_time(make(1.3)) == 1.3


def test_binary_measurements_need_increasing_times():
    for t_from in (1.0, 1.5):
        with pytest.raises(ValueError, match="t_from < t_to"):
            RelativePose(t_from=t_from, t_to=1.0, from_T_to=np.eye(4), cov=np.eye(6))
        with pytest.raises(ValueError, match="t_from < t_to"):
            WorldDisplacement(t_from=t_from, t_to=1.0, d_world=[0.0, 0.0], cov=np.eye(2))


# -- shapes and axes -----------------------------------------------------------------------

def test_wrong_shapes_raise():
    with pytest.raises(ValueError):
        PositionFix(t=0.0, p_world=[1.0, 2.0], cov=np.ones(3))
    with pytest.raises(ValueError):
        ImuSample(t=0.0, gyro=np.zeros(4), accel=np.zeros(3))
    with pytest.raises(ValueError):
        LandmarkPoseFix(t=0.0, world_T_body=np.eye(3), cov=np.eye(6))
    with pytest.raises(ValueError):
        WorldDisplacement(t_from=0.0, t_to=1.0, d_world=[0.0, 0.0, 0.0], cov=np.eye(2))


@pytest.mark.parametrize("axes", [(), (0, 0), (3,), (0, 1, 2, 0), (-1,)])
def test_bad_axes_raise(axes):
    n = max(len(axes), 1)
    with pytest.raises(ValueError, match="axes"):
        WorldVelocity(t=0.0, v_world=np.zeros(n), cov=np.eye(n), axes=axes)
    with pytest.raises(ValueError, match="axes"):
        WorldDisplacement(t_from=0.0, t_to=1.0, d_world=np.zeros(n), cov=np.eye(n), axes=axes)


def test_imu_sample_time_must_be_finite():
    with pytest.raises(ValueError):
        ImuSample(t=NAN, gyro=np.zeros(3), accel=np.zeros(3))


@pytest.mark.parametrize("T", [np.diag([2.0, 2.0, 2.0, 1.0]),                      # scaled
                               np.diag([1.0, 1.0, -1.0, 1.0]),                     # reflection
                               np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]])])  # bad last row
def test_pose_matrices_must_be_rigid(T):
    with pytest.raises(ValueError):
        LandmarkPoseFix(t=0.0, world_T_body=T, cov=np.eye(6))
    with pytest.raises(ValueError):
        RelativePose(t_from=0.0, t_to=1.0, from_T_to=T, cov=np.eye(6))
