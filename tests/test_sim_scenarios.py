"""Scenario geometry: the landing approach onto the AFRC helipad and the survey envelope."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.flight import ns_to_s
from vgnav.geo import LocalFrame
from vgnav.landmarks import afrc_helipad_centre, landmarks_enu
from vgnav.sim import Scenario, SimConfig, build_truth, simulate
from vgnav.sim.scenarios import LANDING


@pytest.fixture(scope="module")
def landing():
    return simulate(SimConfig(Scenario.LANDING, seed=2, noise_free=True))


@pytest.fixture(scope="module")
def survey():
    return simulate(SimConfig(Scenario.SURVEY, seed=2, noise_free=True))


def _t(flight):
    return ns_to_s(flight.groundtruth.stamps_ns, flight.t0_ns)


def test_landing_timing_origin_and_landmarks(landing):
    t = _t(landing)
    assert t[-1] == pytest.approx(160.0)
    origin = afrc_helipad_centre()
    assert landing.origin == origin
    assert len(landing.landmarks.names) == 20 and "LIC_1" in landing.landmarks.names


def test_landing_starts_hovering_about_400_m_out_along_the_lead_in_cones(landing):
    gt = landing.groundtruth
    start = gt.p[0]
    assert np.hypot(start[0], start[1]) == pytest.approx(400.0, abs=5.0)
    np.testing.assert_allclose(gt.v[0], 0.0, atol=1e-9)
    # The approach ground track runs along the line of the five lead-in cones.
    enu = landmarks_enu(landing.landmarks, LocalFrame.from_origin(landing.origin))
    cones = enu[[landing.landmarks.names.index(f"LIC_{i}") for i in range(1, 6)], :2]
    direction = start[:2] / np.linalg.norm(start[:2])
    lateral = cones[:, 0] * direction[1] - cones[:, 1] * direction[0]
    assert np.abs(lateral).max() < 1.0  # every cone within 1 m of the track
    along = cones @ direction
    assert np.all(along > 0)  # on the approach side of the pad
    # Yaw points at the pad the whole time.
    R = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    nose = R[:, :2, 0] / np.linalg.norm(R[:, :2, 0], axis=1, keepdims=True)
    assert np.all(nose @ -direction > 0.9999)


def test_landing_follows_a_9_degree_glideslope(landing):
    p, v = landing.groundtruth.p, landing.groundtruth.v
    d = np.hypot(p[:, 0], p[:, 1])
    far = d > 40.0
    elevation = np.degrees(np.arctan2(p[far, 2] - LANDING.rest_height, d[far]))  # from the pad centre at gear height
    np.testing.assert_allclose(elevation, 9.0, atol=0.05)
    speed_h = np.hypot(v[:, 0], v[:, 1])
    moving = far & (speed_h > 0.5)
    path_angle = np.degrees(np.arctan2(-v[moving, 2], speed_h[moving]))
    np.testing.assert_allclose(path_angle, 9.0, atol=0.05)
    assert np.all(v[:, 2] < 1e-4)  # never climbs (spline ringing aside)


def test_landing_ends_at_rest_on_the_pad(landing):
    t = _t(landing)
    gt = landing.groundtruth
    rest = t >= 159.0
    np.testing.assert_allclose(gt.p[rest], np.tile([0.0, 0.0, LANDING.rest_height], (int(rest.sum()), 1)), atol=1e-6)
    np.testing.assert_allclose(gt.v[rest], 0.0, atol=1e-6)
    assert gt.p[:, 2].min() > LANDING.rest_height - 1e-6  # never below standing height
    # The final part is a hover and a vertical descent: no horizontal motion in the last 6 s.
    final = t >= 154.0
    assert np.abs(gt.p[final, :2]).max() < 1e-6
    assert gt.p[final, 2].max() > 1.0


def test_pad_leaves_a_forward_camera_view_about_10_s_before_the_end(landing):
    """Forward camera pitched 5 deg down, 44 deg vertical field of view."""
    gt = landing.groundtruth
    t = _t(landing)
    R = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    pitch = np.radians(-5.0)
    axis = np.array([np.cos(pitch), 0.0, np.sin(pitch)])  # optical axis in body FLU
    down = np.cross(axis, [0.0, 1.0, 0.0])  # image "down" in body (perpendicular, below)
    to_pad_B = np.einsum("nji,nj->ni", R, -gt.p)  # pad centre in body axes
    fwd = to_pad_B @ axis
    below = to_pad_B @ down
    in_view = (fwd > 0) & (np.abs(np.degrees(np.arctan2(below, fwd))) < 22.0)
    assert in_view[: len(t) // 2].all()
    last = t[np.nonzero(in_view)[0][-1]]
    assert 8.0 <= t[-1] - last <= 15.0
    assert not in_view[t > last].any()


def test_landing_duration_cut_or_extended():
    short = build_truth(Scenario.LANDING, 60.0)
    full = build_truth(Scenario.LANDING, 160.0)
    long_ = build_truth(Scenario.LANDING, 200.0)
    tq = np.linspace(0.0, 60.0, 121)
    np.testing.assert_allclose(short.sample(tq).p_W, full.sample(tq).p_W, atol=1e-9)
    end = long_.sample(np.linspace(159.0, 200.0, 50))
    np.testing.assert_allclose(end.p_W - [0.0, 0.0, LANDING.rest_height], 0.0, atol=1e-6)


def test_survey_envelope(survey):
    t = _t(survey)
    assert t[-1] == pytest.approx(360.0)
    p, v = survey.groundtruth.p, survey.groundtruth.v
    assert 100.0 <= p[:, 2].min() and p[:, 2].max() <= 300.0  # flat ground at z = 0
    assert p[:, 2].max() - p[:, 2].min() > 80.0  # it does vary
    speed = np.linalg.norm(v, axis=1)
    assert 5.0 <= speed.min() and speed.max() <= 15.0
    assert np.abs(survey.groundtruth.p[:, :2]).max() < 600.0  # stays near the origin
    assert survey.landmarks is None


def test_survey_has_straight_legs_and_turns(survey):
    """Yaw = velocity heading; four east/west legs joined by 180 deg turns."""
    gt = survey.groundtruth
    R = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    nose = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    track = np.arctan2(gt.v[:, 1], gt.v[:, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (nose - track))), 0.0, atol=1e-3)
    heading_e = np.cos(track)
    legs = np.abs(heading_e) > 0.9999  # flying straight east or west
    starts = np.flatnonzero(np.diff(legs.astype(int)) == 1)
    assert 3 <= starts.size + 1 <= 5
    # Leg directions alternate and legs are parallel (constant north while straight).
    signs = [np.sign(heading_e[s + 10]) for s in starts]
    assert all(a != b for a, b in zip(signs, signs[1:]))
    segments = np.split(np.arange(len(legs)), np.flatnonzero(np.diff(legs.astype(int))) + 1)
    for seg in segments:
        if legs[seg[0]] and seg.size > 200:
            assert np.ptp(gt.p[seg, 1]) < 1.0
    # Turns bank the vehicle: the specific force tilts while the heading changes.
    rate = np.abs(survey.imu.gyro[:, 2])
    assert rate.max() > 0.09


def test_survey_duration():
    short = simulate(SimConfig(Scenario.SURVEY, duration=60.0, noise_free=True))
    assert ns_to_s(short.imu.stamps_ns[-1:], short.t0_ns)[0] == pytest.approx(60.0)
    assert short.imu.stamps_ns.size == 60 * 200 + 1
