"""Tests of vgnav.estimation.initialize: closed-form tilt, initial pose from fixes or a landmark pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.estimation.factors import GRAVITY
from vgnav.estimation.initialize import InitConfig, pose_from_euler, roll_pitch_from_accel, try_initialize
from vgnav.estimation.measurements import LandmarkPoseFix, PositionFix


def _specific_force(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Accelerometer at rest: world_R_body^T (0, 0, g) (body FLU, world ENU)."""
    R = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    return R.T @ np.array([0.0, 0.0, GRAVITY])


@pytest.mark.parametrize("roll", [-2.8, -1.0, -0.2, 0.0, 0.05, 0.7, 1.6, 3.0])
@pytest.mark.parametrize("pitch", [-1.4, -0.3, 0.0, 0.2, 1.2])
@pytest.mark.parametrize("yaw", [0.0, 2.0])
def test_roll_pitch_from_accel_closed_form(roll, pitch, yaw):
    r, p = roll_pitch_from_accel(_specific_force(roll, pitch, yaw))
    assert r == pytest.approx(roll, abs=1e-12)
    assert p == pytest.approx(pitch, abs=1e-12)


def test_roll_pitch_ignore_the_magnitude():
    f = _specific_force(0.3, -0.2, 0.0)
    assert roll_pitch_from_accel(3.0 * f) == pytest.approx(roll_pitch_from_accel(f), abs=1e-14)


def test_pose_from_euler():
    T = pose_from_euler(0.1, -0.2, 1.3, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(T[:3, :3], Rotation.from_euler("ZYX", [1.3, -0.2, 0.1]).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    # yaw 0 = body x east; yaw pi/2 = body x north
    np.testing.assert_allclose(pose_from_euler(0, 0, np.pi / 2, np.zeros(3))[:3, 0], [0, 1, 0], atol=1e-15)


def _fixes(t, p0, v, sigma=1.0, rng=None):
    out = []
    for ti in t:
        p = np.asarray(p0) + np.asarray(v) * ti
        if rng is not None:
            p = p + rng.normal(0.0, sigma, 3)
        out.append(PositionFix(t=float(ti), p_world=p, cov=np.full(3, sigma**2)))
    return out


def _level_accel(n=200):
    return np.tile([0.0, 0.0, GRAVITY], (n, 1))


def _yaw(T):
    return Rotation.from_matrix(T[:3, :3]).as_euler("ZYX")[0]


def test_nothing_yet_returns_none():
    assert try_initialize([], [], _level_accel(), InitConfig()) is None
    assert try_initialize([], [], np.empty((0, 3)), InitConfig(initial_heading=0.5)) is None


def test_no_motion_and_no_heading_waits():
    fixes = _fixes(np.arange(0.0, 3.0, 0.5), [10.0, 20.0, 30.0], [0.0, 0.0, 0.0])
    assert try_initialize(fixes, [], _level_accel(), InitConfig()) is None
    # slow motion (below min_speed) is not enough either
    slow = _fixes(np.arange(0.0, 3.0, 0.5), [10.0, 20.0, 30.0], [1.0, 0.5, 0.0])
    assert try_initialize(slow, [], _level_accel(), InitConfig(min_speed=2.0)) is None


def test_no_motion_with_known_heading():
    fixes = _fixes(np.arange(0.0, 3.0, 0.5), [10.0, 20.0, 30.0], [0.0, 0.0, 0.0])
    out = try_initialize(fixes, [], _level_accel(), InitConfig(initial_heading=-2.0, anchor_first=False))
    assert out is not None
    t0, prior = out
    assert t0 == pytest.approx(2.5)
    assert _yaw(prior.world_T_body) == pytest.approx(-2.0, abs=1e-12)
    np.testing.assert_allclose(prior.world_T_body[:3, 3], [10, 20, 30], atol=1e-9)
    np.testing.assert_allclose(prior.v_world, 0.0, atol=1e-9)


def test_too_few_fixes_waits():
    fixes = _fixes([0.0, 0.5, 1.0], [0.0, 0.0, 0.0], [10.0, 0.0, 0.0])
    assert try_initialize(fixes, [], _level_accel(), InitConfig(min_fixes=4)) is None


@pytest.mark.parametrize("course", [0.0, 0.6, 2.5, -1.2, np.pi])
def test_yaw_is_course_for_fixes_along_a_line(course):
    v = 12.0 * np.array([np.cos(course), np.sin(course), 0.3])
    t = np.arange(0.0, 3.01, 0.5)
    out = try_initialize(_fixes(t, [100.0, -50.0, 120.0], v), [], _level_accel(), InitConfig(anchor_first=False))
    assert out is not None
    t0, prior = out
    assert t0 == pytest.approx(3.0)
    assert np.angle(np.exp(1j * (_yaw(prior.world_T_body) - course))) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(prior.v_world, v, atol=1e-9)
    np.testing.assert_allclose(prior.world_T_body[:3, 3], np.array([100.0, -50.0, 120.0]) + 3.0 * v, atol=1e-9)
    # level accelerometer: level attitude
    np.testing.assert_allclose(Rotation.from_matrix(prior.world_T_body[:3, :3]).as_euler("ZYX")[1:], 0.0,
                               atol=1e-12)


def test_window_ignores_old_fixes_and_noise_gives_sane_sigmas():
    rng = np.random.default_rng(5)
    v = np.array([0.0, -15.0, 0.0])  # flying south: course -pi/2
    t = np.arange(0.0, 6.01, 0.5)
    fixes = _fixes(t, [0.0, 0.0, 50.0], v, sigma=2.0, rng=rng)
    fixes[0] = PositionFix(t=0.0, p_world=np.array([500.0, 500.0, 500.0]), cov=np.full(3, 4.0))  # outside window
    _, prior = try_initialize(fixes, [], _level_accel(), InitConfig(window=3.0, anchor_first=False))
    assert np.angle(np.exp(1j * (_yaw(prior.world_T_body) + np.pi / 2))) == pytest.approx(0.0, abs=0.15)
    np.testing.assert_allclose(prior.v_world, v, atol=3.0)
    np.testing.assert_allclose(prior.world_T_body[:3, 3], [0.0, -90.0, 50.0], atol=5.0)
    assert 0.05 < prior.sigma_rot[2] <= 0.5
    assert prior.sigma_vel > 1.0 and all(s > 1.0 for s in prior.sigma_pos)


@pytest.mark.parametrize("course", [0.0, 2.5, -1.2])
def test_anchor_first_starts_at_the_window_start_with_loose_priors(course):
    v = 12.0 * np.array([np.cos(course), np.sin(course), 0.3])
    t = np.arange(0.0, 3.01, 0.5)
    fixes = _fixes(t, [100.0, -50.0, 120.0], v)
    t0, prior = try_initialize(fixes, [], _level_accel(), InitConfig(anchor_first=True))
    assert t0 == pytest.approx(0.0)
    np.testing.assert_allclose(prior.world_T_body[:3, 3], [100.0, -50.0, 120.0], atol=1e-9)
    np.testing.assert_allclose(prior.v_world, v, atol=1e-9)
    assert np.angle(np.exp(1j * (_yaw(prior.world_T_body) - course))) == pytest.approx(0.0, abs=1e-9)
    # The window's fixes are re-added as factors: the prior must not also carry their information.
    _, tight = try_initialize(fixes, [], _level_accel(), InitConfig(anchor_first=False))
    assert prior.sigma_vel >= 3.0 > tight.sigma_vel
    assert prior.sigma_rot[2] >= 0.5
    assert all(a >= b for a, b in zip(prior.sigma_pos, tight.sigma_pos))


def test_tilt_comes_from_the_accelerometer():
    fixes = _fixes(np.arange(0.0, 3.0, 0.5), [0.0, 0.0, 0.0], [10.0, 0.0, 0.0])
    accel = np.tile(_specific_force(0.1, -0.05, 0.0), (100, 1))
    _, prior = try_initialize(fixes, [], accel, InitConfig())
    yaw, pitch, roll = Rotation.from_matrix(prior.world_T_body[:3, :3]).as_euler("ZYX")
    assert roll == pytest.approx(0.1, abs=1e-9) and pitch == pytest.approx(-0.05, abs=1e-9)
    assert yaw == pytest.approx(0.0, abs=1e-9)


def test_landmark_pose_is_used_when_given():
    T = pose_from_euler(0.02, -0.01, 1.9, np.array([5.0, 6.0, 70.0]))
    cov = np.diag([1e-6, 1e-6, 4e-4, 0.01, 0.01, 4.0])
    pose = LandmarkPoseFix(t=1.25, world_T_body=T, cov=cov)
    # fixes along a line with another course are ignored in favour of the pose
    fixes = _fixes(np.arange(0.0, 3.0, 0.5), [0.0, 0.0, 0.0], [10.0, 0.0, 0.0])
    out = try_initialize(fixes, [pose], _level_accel(), InitConfig())
    assert out is not None
    t0, prior = out
    assert t0 == 1.25
    np.testing.assert_allclose(prior.world_T_body, T, atol=1e-15)
    np.testing.assert_allclose(prior.sigma_rot, [0.02, 0.02, 0.02])      # floored at 0.02 rad
    np.testing.assert_allclose(prior.sigma_pos, [0.5, 0.5, 2.0])         # floored at 0.5 m
    # without any fix at all, the pose still initialises
    assert try_initialize([], [pose], np.empty((0, 3)), InitConfig()) is not None


def test_window_grows_until_the_course_is_known_in_slow_flight():
    """2.9 m/s, 1 Hz fixes with sigma 3 m: 3 s of fixes give a ~60 deg course sigma; wait for more."""
    rng = np.random.default_rng(11)
    course = 0.35
    v = 2.9 * np.array([np.cos(course), np.sin(course), -0.15])
    cfg = InitConfig(max_heading_sigma=0.15)
    t_all = np.arange(0.0, 25.0, 1.0)
    fixes = _fixes(t_all, [400.0, 150.0, 60.0], v, sigma=3.0, rng=rng)
    assert try_initialize(fixes[:4], [], _level_accel(), cfg) is None  # too early
    started = next(k for k in range(4, len(fixes) + 1) if try_initialize(fixes[:k], [], _level_accel(), cfg))
    t0, prior = try_initialize(fixes[:started], [], _level_accel(), cfg)
    span = fixes[started - 1].t - t0
    # Accepted once sqrt(12/n) * sigma / span / speed <= 0.15, i.e. after ~8-12 s of fixes.
    assert 6.0 <= span <= 20.0
    assert abs(np.angle(np.exp(1j * (_yaw(prior.world_T_body) - course)))) < 3 * 0.15


def test_turning_flight_is_not_fitted_as_a_line():
    """Fixes around a tight circle are not a constant-velocity segment: keep waiting."""
    t = np.arange(0.0, 6.01, 0.5)
    w, r = 0.6, 30.0
    fixes = [PositionFix(t=float(k), p_world=np.array([r * np.cos(w * k), r * np.sin(w * k), 100.0]),
                         cov=np.full(3, 1.0)) for k in t]
    assert try_initialize(fixes, [], _level_accel(), InitConfig()) is None


def test_only_a_pose_that_pins_every_axis_starts_the_estimator():
    # A yaw-only pose prior (1 rad about the horizontal axes, 1 km in translation: a compass)
    # must not become the initial state; a landmark pose (cm, mrad) does, and fixes still can.
    T = pose_from_euler(0.0, 0.0, 0.4, np.array([5.0, 6.0, 100.0]))
    loose = np.diag([1.0, 1.0, 0.03 ** 2, 1e6, 1e6, 1e6])
    tight = np.diag([1e-4, 1e-4, 1e-4, 0.04, 0.04, 0.09])
    compass = LandmarkPoseFix(t=1.0, world_T_body=T, cov=loose)
    assert try_initialize([], [compass], _level_accel(), InitConfig()) is None
    t = np.arange(0.0, 4.01, 0.5)
    fixes = _fixes(t, [0.0, 0.0, 100.0], [10.0, 0.0, 0.0])
    t0, prior = try_initialize(fixes, [compass], _level_accel(), InitConfig(anchor_first=False))
    assert t0 == pytest.approx(4.0) and _yaw(prior.world_T_body) == pytest.approx(0.0, abs=1e-6)  # the course
    pose = LandmarkPoseFix(t=2.0, world_T_body=T, cov=tight)
    t0, prior = try_initialize([], [compass, pose], _level_accel(), InitConfig())
    assert t0 == 2.0 and np.allclose(prior.world_T_body, T) and max(prior.sigma_pos) == pytest.approx(0.5)
