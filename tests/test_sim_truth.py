"""TruthTrajectory against closed-form motion and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.sim.truth import GRAVITY, TruthTrajectory


def _circle(r: float = 50.0, w: float = 0.2, h: float = 80.0, span: float = 60.0):
    """Level circular flight at constant speed, yaw = velocity heading (CCW)."""
    t = np.arange(0.0, span + 1e-9, 0.05)
    p = np.column_stack([r * np.cos(w * t), r * np.sin(w * t), np.full(t.shape, h)])
    yaw = w * t + np.pi / 2
    return TruthTrajectory.from_samples(t, p, yaw, duration=span - 2.0), r, w


def test_circle_matches_closed_form():
    truth, r, w = _circle()
    t = np.linspace(1.0, 50.0, 400)
    s = truth.sample(t)
    a_exact = -r * w * w * np.column_stack([np.cos(w * t), np.sin(w * t), np.zeros_like(t)])
    np.testing.assert_allclose(s.a_W, a_exact, atol=1e-7)
    # Coordinated turn: thrust magnitude sqrt(g^2 + (r w^2)^2) on body z, nothing else.
    f_mag = np.hypot(GRAVITY, r * w * w)
    np.testing.assert_allclose(s.specific_force_B[:, 2], f_mag, atol=1e-7)
    np.testing.assert_allclose(s.specific_force_B[:, :2], 0.0, atol=1e-7)
    # Bank angle toward the centre: body z tilted by atan(r w^2 / g) from vertical.
    tilt = np.arccos(s.world_R_body[:, 2, 2])
    np.testing.assert_allclose(tilt, np.arctan2(r * w * w, GRAVITY), atol=1e-8)
    # The body turns about world up at w: omega_B = R^T (0, 0, w).
    omega_exact = np.einsum("nji,j->ni", s.world_R_body, np.array([0.0, 0.0, w]))
    np.testing.assert_allclose(s.omega_B, omega_exact, atol=1e-8)


def test_attitude_axes_and_quaternion():
    truth, _, _ = _circle()
    s = truth.sample(np.linspace(0.0, 58.0, 300))
    R = s.world_R_body
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # Banking is perpendicular to the velocity here, so body x is the level heading.
    heading = np.column_stack([np.cos(s.yaw), np.sin(s.yaw), np.zeros_like(s.yaw)])
    np.testing.assert_allclose(R[:, :, 0], heading, atol=1e-10)
    # q_wxyz (scalar first) is the same rotation.
    q = s.q_wxyz
    R_q = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(R_q, R, atol=1e-12)
    assert np.all(q[:, 0] >= 0.0)


def test_omega_and_velocity_match_finite_differences():
    t = np.arange(0.0, 40.0 + 1e-9, 0.05)
    # A wiggly 3-D path with varying yaw.
    p = np.column_stack([10 * np.sin(0.3 * t) + 2 * t, 5 * np.cos(0.17 * t),
                         20 + 3 * np.sin(0.5 * t)])
    yaw = 0.4 * np.sin(0.2 * t)
    truth = TruthTrajectory.from_samples(t, p, yaw)
    tq = np.linspace(1.0, 39.0, 200)
    h = 1e-4
    s, s_minus, s_plus = truth.sample(tq), truth.sample(tq - h), truth.sample(tq + h)
    rel = np.einsum("nji,njk->nik", s_minus.world_R_body, s_plus.world_R_body)
    omega_fd = Rotation.from_matrix(rel).as_rotvec() / (2 * h)
    np.testing.assert_allclose(s.omega_B, omega_fd, atol=1e-6)
    np.testing.assert_allclose(s.v_W, (s_plus.p_W - s_minus.p_W) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(s.a_W, (s_plus.v_W - s_minus.v_W) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(s.jerk_W, (s_plus.a_W - s_minus.a_W) / (2 * h), atol=1e-5)
    # Body z along the specific force in the world.
    f_W = s.a_W + np.array([0.0, 0.0, GRAVITY])
    z = s.world_R_body[:, :, 2]
    np.testing.assert_allclose(z, f_W / np.linalg.norm(f_W, axis=1, keepdims=True), atol=1e-12)
    # Body x is the yaw heading projected orthogonally to z: in span(heading, z), forward.
    x = s.world_R_body[:, :, 0]
    heading = np.column_stack([np.cos(s.yaw), np.sin(s.yaw), np.zeros_like(s.yaw)])
    np.testing.assert_allclose(np.einsum("ij,ij->i", x, np.cross(heading, z)), 0.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", x, heading) > 0.9)


def test_rest_reads_plus_g_on_body_z():
    t = np.arange(0.0, 10.0 + 1e-9, 0.05)
    p = np.tile([3.0, -4.0, 1.0], (t.size, 1))
    truth = TruthTrajectory.from_samples(t, p, np.full(t.shape, 0.7))
    s = truth.sample(np.linspace(0.0, 10.0, 50))
    np.testing.assert_allclose(s.specific_force_B, np.tile([0.0, 0.0, GRAVITY], (50, 1)),
                               atol=1e-12)
    np.testing.assert_allclose(s.omega_B, 0.0, atol=1e-9)
    np.testing.assert_allclose(s.yaw, 0.7)


def test_rejects_bad_input():
    t = np.arange(0.0, 5.0, 0.05)
    p = np.zeros((t.size, 3))
    truth = TruthTrajectory.from_samples(t, p, np.zeros(t.size))
    with pytest.raises(ValueError, match="query times"):
        truth.sample(np.array([truth.duration + 0.1]))
    with pytest.raises(ValueError, match="unwrapped"):
        TruthTrajectory.from_samples(t, p, np.where(t > 2.0, 2 * np.pi, 0.0))
    with pytest.raises(ValueError, match="increase"):
        TruthTrajectory.from_samples(t[::-1], p, np.zeros(t.size))
