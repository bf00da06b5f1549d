"""The robustness trajectory families: each simulates, its truth is self-consistent, and
each does what its name says (figure-8 closes, hover-then-go hovers, side-flight crabs,
aggressive-turns pulls 2 g, the slow approach stays slow, the lawn-mower stops)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.flight import ns_to_s
from vgnav.landmarks import afrc_helipad_centre
from vgnav.sim import GRAVITY, Scenario, SimConfig, build_truth, default_duration, simulate
from vgnav.sim.families import FIGURE8, HOVER_THEN_GO, SIDE_FLIGHT, SLOW_APPROACH
from vgnav.sim.scenarios import SURVEY_ORIGIN

FAMILIES = (Scenario.FIGURE8, Scenario.LAWNMOWER, Scenario.HOVER_THEN_GO, Scenario.SLOW_APPROACH,
            Scenario.SIDE_FLIGHT, Scenario.AGGRESSIVE_TURNS)
G_W = np.array([0.0, 0.0, -GRAVITY])


@pytest.fixture(scope="module", params=FAMILIES, ids=lambda s: s.value)
def flight(request):
    return simulate(SimConfig(request.param, seed=4, noise_free=True))


def _t(flight):
    return ns_to_s(flight.groundtruth.stamps_ns, flight.t0_ns)


def _yaw_course(gt):
    R = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    nose = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    course = np.arctan2(gt.v[:, 1], gt.v[:, 0])
    return nose, course, np.hypot(gt.v[:, 0], gt.v[:, 1])


def test_family_simulates_with_the_default_duration_and_origin(flight):
    sc = Scenario(flight.extra["simulator"]["scenario"])
    assert _t(flight)[-1] == pytest.approx(default_duration(sc), abs=0.006)
    for arr in (flight.imu.gyro, flight.imu.accel, flight.groundtruth.p, flight.groundtruth.v):
        assert np.all(np.isfinite(arr))
    expected = afrc_helipad_centre() if sc is Scenario.SLOW_APPROACH else SURVEY_ORIGIN
    assert flight.origin == expected
    assert (flight.landmarks is not None) == (sc is Scenario.SLOW_APPROACH)
    assert flight.groundtruth.p[:, 2].min() > 0.4  # above the ground (z = 0) throughout
    # A noisy flight simulates too (default sensors).
    noisy = simulate(SimConfig(sc, seed=1, duration=20.0))
    assert noisy.imu.stamps_ns.size == 20 * 200 + 1 and noisy.fix.position.shape[0] > 10


def test_family_truth_is_self_consistent(flight):
    """Velocity = d(position)/dt, body z along the specific force, the noise-free IMU
    = the finite-difference specific force and rotation increments."""
    gt, imu = flight.groundtruth, flight.imu
    dt = 1.0 / imu.rate_hz
    # Fourth-order central differences (the aggressive turns' jerk changes fast).
    v_fd = (gt.p[:-4] - 8 * gt.p[1:-3] + 8 * gt.p[3:-1] - gt.p[4:]) / (12 * dt)
    np.testing.assert_allclose(gt.v[2:-2], v_fd, atol=1e-5)
    a_fd = (-gt.p[:-4] + 16 * gt.p[1:-3] - 30 * gt.p[2:-2] + 16 * gt.p[3:-1] - gt.p[4:]) / (12 * dt ** 2)
    R = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    f_W = a_fd - G_W
    cos = np.einsum("ij,ij->i", R[2:-2, :, 2], f_W) / np.linalg.norm(f_W, axis=1)
    assert np.arccos(np.clip(cos, -1, 1)).max() < 1e-5
    np.testing.assert_allclose(imu.accel[2:-2], np.einsum("nji,nj->ni", R[2:-2], f_W), atol=1e-4)
    # Gyro: the mean of two samples = the rotation increment / dt, up to the trapezoid rule
    # (large only in the 8 rad/s rolls of the aggressive turns, checked finer below).
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", R[:-1], R[1:])).as_rotvec() / dt
    err = np.linalg.norm(0.5 * (imu.gyro[:-1] + imu.gyro[1:]) - rel, axis=1)
    assert np.median(err) < 1e-4
    # The truth's body rate against rotation increments over 20 microseconds.
    truth = build_truth(Scenario(flight.extra["simulator"]["scenario"]), flight.extra["simulator"]["duration_s"])
    tq = np.linspace(0.5, truth.duration - 0.5, 3000)
    h = 1e-5
    Rm, Rp = truth.sample(tq - h).world_R_body, truth.sample(tq + h).world_R_body
    omega_fd = Rotation.from_matrix(np.einsum("nji,njk->nik", Rm, Rp)).as_rotvec() / (2 * h)
    np.testing.assert_allclose(truth.sample(tq).omega_B, omega_fd, atol=1e-5)
    np.testing.assert_array_equal(imu.gyro, truth.sample(_t(flight)).omega_B)


def test_family_truth_has_continuous_derivatives():
    """Position, velocity, acceleration and jerk are continuous: no jumps between samples
    on a fine grid (the spline is C^4; the designs are C^3)."""
    for sc in FAMILIES:
        truth = build_truth(sc, default_duration(sc))
        s = truth.sample(np.arange(0.0, truth.duration, 0.001))
        for name, x, bound in (("v", s.v_W, 0.05), ("a", s.a_W, 0.2), ("jerk", s.jerk_W, 2.0)):
            assert np.abs(np.diff(x, axis=0)).max() < bound, (sc.value, name)


def test_figure8_hovers_then_flies_15_m_s_and_closes():
    truth = build_truth(Scenario.FIGURE8, 400.0)
    s = truth.sample(np.arange(0.0, 400.0, 0.05))
    speed = np.linalg.norm(s.v_W, axis=1)
    hover = s.t < FIGURE8.hover_time
    assert speed[hover].max() < 1e-6
    np.testing.assert_allclose(speed[s.t > 20.0], 15.0, atol=0.01)
    # Crossing point revisited once per loop (1200 m at 15 m/s = 80 s), lobes left and right.
    t_go = FIGURE8.hover_time + 0.5 * FIGURE8.accel_time  # ideal step time of the speed ramp
    loops = t_go + 80.0 * np.arange(1, 4)
    at = truth.sample(loops).p_W
    np.testing.assert_allclose(at[:, :2], np.zeros((3, 2)), atol=0.05)
    rate = s.omega_B[:, 2] * s.world_R_body[:, 2, 2]
    assert rate.max() > 0.15 and rate.min() < -0.15


def test_hover_then_go_hovers_20_s_then_8_m_s():
    truth = build_truth(Scenario.HOVER_THEN_GO, default_duration(Scenario.HOVER_THEN_GO))
    s = truth.sample(np.arange(0.0, truth.duration, 0.05))
    speed = np.linalg.norm(s.v_W, axis=1)
    assert speed[s.t < HOVER_THEN_GO.hover_time].max() < 1e-6
    np.testing.assert_allclose(s.specific_force_B[s.t < 19.9], np.tile([0, 0, GRAVITY], (int(np.sum(s.t < 19.9)), 1)),
                               atol=1e-6)
    np.testing.assert_allclose(speed[s.t > HOVER_THEN_GO.hover_time + HOVER_THEN_GO.accel_time], 8.0, atol=0.01)


def test_slow_approach_flies_0_5_to_2_m_s_descending_onto_the_pad():
    geo = SLOW_APPROACH
    truth = build_truth(Scenario.SLOW_APPROACH, 140.0)
    s = truth.sample(np.arange(0.0, 140.0, 0.05))
    speed = np.linalg.norm(s.v_W, axis=1)
    assert speed.max() < 2.0 + 1e-3
    t_slow, t_stop_ramp, t_stop, t_desc = geo.phase_times
    cruise = (s.t > geo.t_hover_start + geo.speed_ramp) & (s.t < t_slow)
    np.testing.assert_allclose(speed[cruise], 2.0, atol=1e-3)
    slow = (s.t > t_slow + geo.speed_ramp) & (s.t < t_stop_ramp)
    np.testing.assert_allclose(speed[slow], 0.5, atol=1e-3)
    assert np.all(s.v_W[:, 2] < 1e-4)  # never climbs
    assert np.all(s.v_W[cruise, 2] < -0.5)  # descending
    rest = s.t > geo.nominal_duration
    np.testing.assert_allclose(s.p_W[rest], np.tile([0, 0, geo.rest_height], (int(rest.sum()), 1)), atol=1e-6)


def test_side_flight_crabs_with_yaw_off_the_course_and_spins():
    truth = build_truth(Scenario.SIDE_FLIGHT, default_duration(Scenario.SIDE_FLIGHT))
    s = truth.sample(np.arange(0.0, truth.duration, 0.05))
    course = np.arctan2(s.v_W[:, 1], s.v_W[:, 0])
    moving = np.hypot(s.v_W[:, 0], s.v_W[:, 1]) > 1.0
    off = np.angle(np.exp(1j * (s.yaw - course)))
    assert np.mean(np.abs(off[moving]) >= np.radians(30.0)) > 0.8
    # First lap: the nose 90 deg left of the course; then a steady spin at 4 deg/s.
    lap = moving & (s.t < SIDE_FLIGHT.spin_start)
    np.testing.assert_allclose(off[lap], np.pi / 2, atol=1e-6)
    spin = s.t > SIDE_FLIGHT.spin_start + SIDE_FLIGHT.spin_ramp
    np.testing.assert_allclose(truth.yaw_spline(s.t[spin], 1), np.radians(4.0), atol=1e-6)
    # The attitude follows: body x (projected) turns through full circles against the course.
    nose = np.arctan2(s.world_R_body[:, 1, 0], s.world_R_body[:, 0, 0])
    rel = np.unwrap(np.angle(np.exp(1j * (nose - course)))[moving & spin])
    assert np.ptp(rel) > np.pi


def test_aggressive_turns_reach_2_g_horizontal():
    truth = build_truth(Scenario.AGGRESSIVE_TURNS, default_duration(Scenario.AGGRESSIVE_TURNS))
    s = truth.sample(np.arange(0.0, truth.duration, 0.005))
    a_h = np.linalg.norm(s.a_W[:, :2], axis=1) / GRAVITY
    assert 2.0 <= a_h.max() <= 3.0
    assert np.sum(a_h > 2.0) * 0.005 > 5.0  # several bursts, not one sample
    # Rates stay inside a 2000 deg/s gyro and the specific force inside 16 g.
    assert np.abs(s.omega_B).max() < np.radians(2000.0)
    assert np.linalg.norm(s.specific_force_B, axis=1).max() < 16 * GRAVITY


def test_lawnmower_stops_and_turns_on_the_spot():
    flight = simulate(SimConfig(Scenario.LAWNMOWER, seed=1, noise_free=True))
    nose, course, speed = _yaw_course(flight.groundtruth)
    gyro_z = flight.imu.gyro[:, 2]
    stopped = speed < 1e-3
    assert stopped.mean() > 0.1
    assert np.abs(gyro_z[stopped]).max() > 0.5  # the nose turns while hovering
    moving = speed > 1.0
    np.testing.assert_allclose(np.angle(np.exp(1j * (nose[moving] - course[moving]))), 0.0, atol=1e-3)
    # Legs east and west joined by northward steps, with a full stop at every corner.
    starts = np.flatnonzero(np.diff(stopped.astype(int)) == 1)
    assert starts.size >= 6
    e_course = np.cos(course[moving])
    assert np.any(e_course > 0.9999) and np.any(e_course < -0.9999) and np.any(np.sin(course[moving]) > 0.9999)


def test_existing_scenarios_are_unchanged_members():
    assert Scenario("landing") is Scenario.LANDING and Scenario("survey") is Scenario.SURVEY
    assert [s.value for s in Scenario][:2] == ["landing", "survey"]
