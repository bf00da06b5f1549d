"""Trajectory families beyond the survey and the landing: figure-8, multirotor lawn-mower,
hover-then-go, slow approach, sideways (crabbing) flight and aggressive turns.

Every family is a kinematic design in the time domain on the simulator's fine grid,
built like the survey and the landing (:mod:`vgnav.sim.scenarios`) from C^3-smooth
pieces: septic *smootherstep* ramps of speed, course, yaw and height, integrated
with the trapezoid rule. :func:`vgnav.sim.scenarios.build_truth` samples the design
every 0.05 s and interpolates it by quintic splines, so the truth has the
continuous position, velocity, acceleration and jerk the exact IMU needs.

Attitude follows the multirotor rule of :class:`~vgnav.sim.truth.TruthTrajectory`:
body z along the required specific force ``a_W - g_W`` (thrust), body x toward the
yaw heading. Yaw is its own profile: it equals the course (velocity heading) except
where a family says otherwise (``side-flight`` crabs and spins; the lawn-mower and
the approach turn or hold yaw while hovering).

Each ``*_design(geo, t)`` returns ``(p (M, 3), yaw (M,))`` at the fine-grid times
``t`` (from 0, uniform). Geometry and timing: docs/simulator.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vgnav.sim.scenarios import _cumtrapz, _ramp

__all__ = [
    "AGGRESSIVE_TURNS", "FIGURE8", "HOVER_THEN_GO", "LAWNMOWER", "SIDE_FLIGHT", "SLOW_APPROACH",
    "AggressiveTurnsGeometry", "Figure8Geometry", "HoverThenGoGeometry", "LawnmowerGeometry",
    "SideFlightGeometry", "SlowApproachGeometry",
    "aggressive_turns_design", "figure8_design", "hover_then_go_design", "lawnmower_design",
    "side_flight_design", "slow_approach_design",
]

_J0_ZERO = 2.4048255576957724
"""First zero of the Bessel function J0: the figure-8's course amplitude [rad] (closes the loop)."""


def _ramp_rate(t: np.ndarray, start: float, width: float) -> np.ndarray:
    """d/dt of ``_ramp(t, start, width)``: ``140 x^3 (1 - x)^3 / width``."""
    x = np.clip((np.asarray(t, dtype=float) - start) / width, 0.0, 1.0)
    return 140.0 * x ** 3 * (1.0 - x) ** 3 / width


def _pulse(t: np.ndarray, start: float, plateau: float, width: float) -> np.ndarray:
    """A smooth 0 -> 1 -> 0 pulse: up over ``[start, start + width]``, down from
    ``start + plateau``; its integral is exactly ``plateau`` (the ramps' centres are
    ``plateau`` apart)."""
    return _ramp(t, start, width) - _ramp(t, start + plateau, width)


def _planar(t: np.ndarray, speed: np.ndarray, course: np.ndarray, start: tuple[float, float]
            ) -> tuple[np.ndarray, np.ndarray]:
    """East, north of a vehicle flying ``speed`` along ``course`` from ``start``."""
    dt = t[1] - t[0]
    east = start[0] + _cumtrapz(speed * np.cos(course), dt)
    north = start[1] + _cumtrapz(speed * np.sin(course), dt)
    return east, north


# --------------------------------------------------------------------------- figure-8


@dataclass(frozen=True)
class Figure8Geometry:
    """A survey figure-8 at cruise speed after a hover (airborne at ``altitude``).

    The course is a sinusoid of the path length s, ``psi(s) = mean_course +
    A cos(2 pi s / loop_length)`` with A = 2.405 rad (137.8 deg, the first zero of
    J0): the path closes exactly after every ``loop_length`` metres, its two lobes
    turn left and right, the straight crossing (zero curvature) is at s = 0 and the
    tightest curvature ``A 2 pi / loop_length`` at the lobe tips.

    Attributes:
        start: (east, north) of the crossing point, where the vehicle hovers first [m].
        altitude: height above the ground (constant) [m].
        hover_time: hover at rest before moving [s]. accel_time: speed-up ramp [s].
        speed: cruise speed [m/s].
        loop_length: path length of one figure-8 [m] (peak lateral acceleration
            ``speed^2 A 2 pi / loop_length``: 2.8 m/s^2 at the defaults, bank 16 deg).
        mean_course_deg: course at the lobe tips [deg ENU]; the crossing is flown
            at ``mean_course +- 137.8 deg``.
        nominal_duration: default flight length [s] (hover, ramp and 3 loops).
    """

    start: tuple[float, float] = (0.0, 0.0)
    altitude: float = 100.0
    hover_time: float = 10.0
    accel_time: float = 8.0
    speed: float = 15.0
    loop_length: float = 1200.0
    mean_course_deg: float = 0.0
    nominal_duration: float = 250.0


FIGURE8 = Figure8Geometry()


def figure8_design(geo: Figure8Geometry, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and yaw (= course) of the figure-8 at times ``t``."""
    speed = geo.speed * _ramp(t, geo.hover_time, geo.accel_time)
    s = _cumtrapz(speed, t[1] - t[0])
    course = math.radians(geo.mean_course_deg) + _J0_ZERO * np.cos(2.0 * np.pi * s / geo.loop_length)
    east, north = _planar(t, speed, course, geo.start)
    return np.column_stack([east, north, np.full(t.shape, geo.altitude)]), course


# --------------------------------------------------------------------------- lawn-mower


@dataclass(frozen=True)
class LawnmowerGeometry:
    """A multirotor lawn-mower: stop-and-go legs with yaw turned while hovering.

    Different from the survey (a fixed-wing-like pattern flown without stopping,
    180 deg banked turns): here the vehicle hovers at every corner, turns its nose
    by 90 deg on the spot, flies the short cross-track step, stops, turns again and
    flies the next leg back. Speed is 0 at every corner, so yaw is unobservable
    from the track there. Pattern: east leg, north step, west leg, north step, ...

    Attributes:
        start: (east, north) of the first corner [m]. altitude: height (constant) [m].
        leg_length, leg_speed, leg_ramp: east-west legs [m], [m/s], speed ramps [s].
        step_length, step_speed, step_ramp: northward cross-track steps.
        dwell: hover at each corner [s]; the nose turns 90 deg during ``yaw_ramp``
            seconds in its middle.
        first_hover: hover before the first leg [s].
        nominal_duration: default flight length [s] (about two cycles).
    """

    start: tuple[float, float] = (-120.0, -60.0)
    altitude: float = 60.0
    leg_length: float = 240.0
    leg_speed: float = 8.0
    leg_ramp: float = 4.0
    step_length: float = 40.0
    step_speed: float = 4.0
    step_ramp: float = 3.0
    dwell: float = 7.0
    yaw_ramp: float = 5.0
    first_hover: float = 3.0
    nominal_duration: float = 250.0


LAWNMOWER = LawnmowerGeometry()


def lawnmower_design(geo: LawnmowerGeometry, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and yaw of the stop-and-go lawn-mower at times ``t``."""
    ve = np.zeros(t.shape)
    vn = np.zeros(t.shape)
    yaw = np.zeros(t.shape)
    # One cycle: (direction east, north, speed, ramp, length) moves and the yaw turn after each.
    moves = ((1.0, 0.0, geo.leg_speed, geo.leg_ramp, geo.leg_length, +0.5 * np.pi),
             (0.0, 1.0, geo.step_speed, geo.step_ramp, geo.step_length, +0.5 * np.pi),
             (-1.0, 0.0, geo.leg_speed, geo.leg_ramp, geo.leg_length, -0.5 * np.pi),
             (0.0, 1.0, geo.step_speed, geo.step_ramp, geo.step_length, -0.5 * np.pi))
    tk = geo.first_hover
    k = 0
    while tk < t[-1]:
        ue, un, v, w, length, dyaw = moves[k % 4]
        pulse = v * _pulse(t, tk, length / v, w)  # covers exactly `length`
        ve += ue * pulse
        vn += un * pulse
        tk += length / v + w                       # at rest from here
        yaw += dyaw * _ramp(t, tk + 0.5 * (geo.dwell - geo.yaw_ramp), geo.yaw_ramp)
        tk += geo.dwell
        k += 1
    dt = t[1] - t[0]
    east = geo.start[0] + _cumtrapz(ve, dt)
    north = geo.start[1] + _cumtrapz(vn, dt)
    return np.column_stack([east, north, np.full(t.shape, geo.altitude)]), yaw


# --------------------------------------------------------------------------- hover, then go


@dataclass(frozen=True)
class HoverThenGoGeometry:
    """A long hover at rest, then a speed-up to cruise and a closed square circuit.

    Attributes:
        start: (east, north) of the hover [m]. altitude: height (constant) [m].
        hover_time: hover at rest [s]. accel_time: speed-up ramp [s] (peak 2.9 m/s^2).
        speed: cruise speed [m/s].
        heading_deg: course of the first leg [deg ENU]; yaw = course throughout.
        leg_time: straight flight between turns [s] (first leg from the end of the ramp).
        turn_time: width of each 90 deg left turn [s] (peak rate 0.23 rad/s).
        nominal_duration: default flight length [s].
    """

    start: tuple[float, float] = (0.0, 0.0)
    altitude: float = 40.0
    hover_time: float = 20.0
    accel_time: float = 6.0
    speed: float = 8.0
    heading_deg: float = 30.0
    leg_time: float = 25.0
    turn_time: float = 15.0
    nominal_duration: float = 180.0


HOVER_THEN_GO = HoverThenGoGeometry()


def hover_then_go_design(geo: HoverThenGoGeometry, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and yaw (= course) of hover-then-go at times ``t``."""
    t_go = geo.hover_time + geo.accel_time
    speed = geo.speed * _ramp(t, geo.hover_time, geo.accel_time)
    course = np.full(t.shape, math.radians(geo.heading_deg))
    tk = t_go + geo.leg_time
    while tk < t[-1]:
        course += 0.5 * np.pi * _ramp(t, tk, geo.turn_time)
        tk += geo.turn_time + geo.leg_time
    east, north = _planar(t, speed, course, geo.start)
    return np.column_stack([east, north, np.full(t.shape, geo.altitude)]), course


# --------------------------------------------------------------------------- slow approach


@dataclass(frozen=True)
class SlowApproachGeometry:
    """A slow descending approach to the AFRC helipad (same frame and azimuth as the landing).

    The vehicle hovers ``start_distance`` out and ``start_height`` up, flies a
    straight descending line at ``cruise_speed`` (along the path), slows to
    ``slow_speed`` for the last ``slow_distance`` metres, stops ``hover_height``
    above the pad, hovers, descends vertically (peak 0.49 m/s) and rests on the pad.
    Yaw is constant, nose toward the pad.

    Attributes:
        approach_azimuth_deg: direction from the pad to the start [deg ENU].
        start_distance, start_height: start [m] (horizontal distance, height above the pad).
        cruise_speed, slow_speed: speeds along the path [m/s].
        slow_distance: path length flown at ``slow_speed`` [m].
        speed_ramp: width of each speed ramp [s].
        hover_height: final hover above the pad [m]. rest_height: body origin above
            the pad when standing on it [m] (the whole path is raised by it).
        t_hover_start, t_hover_pad, t_descent, t_rest: phase lengths [s].
    """

    approach_azimuth_deg: float = 20.0
    start_distance: float = 100.0
    start_height: float = 35.0
    cruise_speed: float = 2.0
    slow_speed: float = 0.5
    slow_distance: float = 12.0
    speed_ramp: float = 6.0
    hover_height: float = 2.0
    rest_height: float = 0.5
    t_hover_start: float = 5.0
    t_hover_pad: float = 3.0
    t_descent: float = 9.0
    t_rest: float = 4.0

    @property
    def path_length(self) -> float:
        """Length of the straight descending path [m]."""
        return math.hypot(self.start_distance, self.start_height - self.hover_height)

    @property
    def phase_times(self) -> tuple[float, float, float, float]:
        """(start of the slow-down to ``slow_speed``, start of the stop ramp, at rest over
        the pad, start of the vertical descent) [s]."""
        t_slow = self.t_hover_start + (self.path_length - self.slow_distance) / self.cruise_speed
        t_stop_ramp = t_slow + self.slow_distance / self.slow_speed
        t_stop = t_stop_ramp + self.speed_ramp
        return t_slow, t_stop_ramp, t_stop, t_stop + self.t_hover_pad

    @property
    def nominal_duration(self) -> float:
        """Until the end of the rest on the pad [s] (about 100 s at the defaults)."""
        return self.phase_times[3] + self.t_descent + self.t_rest

    @property
    def heading(self) -> float:
        """Constant yaw [rad, ENU]: toward the pad."""
        return math.radians(self.approach_azimuth_deg + 180.0)


SLOW_APPROACH = SlowApproachGeometry()


def slow_approach_design(geo: SlowApproachGeometry, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and yaw of the slow approach at times ``t`` (the grid must pass the stop)."""
    t_slow, t_stop_ramp, t_stop, t_desc = geo.phase_times
    if t[-1] < t_stop:
        raise ValueError("the slow-approach design grid must extend past the stop over the pad")
    w = geo.speed_ramp
    speed = (geo.cruise_speed * _ramp(t, geo.t_hover_start, w)
             - (geo.cruise_speed - geo.slow_speed) * _ramp(t, t_slow, w)
             - geo.slow_speed * _ramp(t, t_stop_ramp, w))
    travelled = _cumtrapz(speed, t[1] - t[0])
    frac = np.where(t >= t_stop, 1.0, travelled / travelled[-1])
    az = math.radians(geo.approach_azimuth_deg)
    start = np.array([geo.start_distance * math.cos(az), geo.start_distance * math.sin(az),
                      geo.start_height])
    end = np.array([0.0, 0.0, geo.hover_height])
    p = start + frac[:, None] * (end - start)
    p[:, 2] += geo.rest_height - geo.hover_height * _ramp(t, t_desc, geo.t_descent)
    return p, np.full(t.shape, geo.heading)


# --------------------------------------------------------------------------- sideways flight


@dataclass(frozen=True)
class SideFlightGeometry:
    """A multirotor crabbing round a square: yaw differs from the course.

    After a hover it speeds up sideways (nose ``crab_deg`` left of the course) and
    flies a closed square of right turns. For the first lap the nose turns with the
    course (constant crab angle); from ``spin_start`` on the yaw rate blends to a
    slow steady spin of ``spin_rate_deg_s`` (counter-clockwise) while the course keeps
    turning clockwise, so the vehicle flies sideways, backwards and, briefly, forwards.

    Attributes:
        start: (east, north) of the hover [m]. altitude: height (constant) [m].
        hover_time, accel_time: [s]. speed: [m/s].
        heading_deg: course of the first leg [deg ENU].
        crab_deg: yaw minus course during the first lap [deg].
        leg_time: straight flight between turns [s]. turn_time: width of each
            90 deg right turn [s].
        spin_start, spin_ramp, spin_rate_deg_s: when the spin starts [s], the blend
            width [s] and the steady yaw rate [deg/s].
        nominal_duration: default flight length [s].
    """

    start: tuple[float, float] = (0.0, 0.0)
    altitude: float = 30.0
    hover_time: float = 5.0
    accel_time: float = 6.0
    speed: float = 5.0
    heading_deg: float = 0.0
    crab_deg: float = 90.0
    leg_time: float = 30.0
    turn_time: float = 10.0
    spin_start: float = 170.0
    spin_ramp: float = 5.0
    spin_rate_deg_s: float = 4.0
    nominal_duration: float = 240.0


SIDE_FLIGHT = SideFlightGeometry()


def side_flight_design(geo: SideFlightGeometry, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and yaw (course + crab, then a slow spin) of the sideways flight at times ``t``."""
    t_go = geo.hover_time + geo.accel_time
    speed = geo.speed * _ramp(t, geo.hover_time, geo.accel_time)
    course = np.full(t.shape, math.radians(geo.heading_deg))
    course_rate = np.zeros(t.shape)
    tk = t_go + geo.leg_time
    while tk < t[-1]:
        course -= 0.5 * np.pi * _ramp(t, tk, geo.turn_time)
        course_rate -= 0.5 * np.pi * _ramp_rate(t, tk, geo.turn_time)
        tk += geo.turn_time + geo.leg_time
    g = _ramp(t, geo.spin_start, geo.spin_ramp)
    yaw_rate = (1.0 - g) * course_rate + g * math.radians(geo.spin_rate_deg_s)
    yaw = course[0] + math.radians(geo.crab_deg) + _cumtrapz(yaw_rate, t[1] - t[0])
    east, north = _planar(t, speed, course, geo.start)
    return np.column_stack([east, north, np.full(t.shape, geo.altitude)]), yaw


# --------------------------------------------------------------------------- aggressive turns


@dataclass(frozen=True)
class AggressiveTurnsGeometry:
    """A racetrack of high-rate turns with 2-3 g horizontal acceleration bursts.

    After a hover and a speed-up the vehicle repeats a half-lap: a sprint (speed
    ``speed`` -> ``sprint_speed`` -> ``speed``), a slalom (left, right, left: net heading
    change 0, net sideways offset 0) and a 180 deg left turn; two half-laps close the
    racetrack exactly. Lateral acceleration = speed x turn rate: 2.45 g in the 180 deg
    turns and 2.2 g in the slalom at the defaults (bank up to 68 deg, roll rate up
    to ~6.5 rad/s). Yaw = course.

    Attributes:
        start: (east, north) of the hover [m]. altitude: height (constant) [m].
        hover_time, accel_time: [s]. speed: cruise / turn speed [m/s].
        heading_deg: course after the hover [deg ENU].
        sprint_speed, sprint_ramp, sprint_hold: sprint top speed [m/s], ramp width
            and time between the ramps [s].
        turn_rate: rate of the 180 deg turns [rad/s]. slalom_rate: [rad/s].
        slalom_deg: the first and last slalom swing [deg] (the middle one is twice it).
        rate_ramp: width of the turn-rate ramps [s]. gap: straight flight between manoeuvres [s].
        nominal_duration: default flight length [s].
    """

    start: tuple[float, float] = (0.0, 0.0)
    altitude: float = 30.0
    hover_time: float = 5.0
    accel_time: float = 4.0
    speed: float = 12.0
    heading_deg: float = 0.0
    sprint_speed: float = 20.0
    sprint_ramp: float = 1.5
    sprint_hold: float = 2.0
    turn_rate: float = 2.0
    slalom_rate: float = 1.8
    slalom_deg: float = 60.0
    rate_ramp: float = 0.4
    gap: float = 1.0
    nominal_duration: float = 120.0


AGGRESSIVE_TURNS = AggressiveTurnsGeometry()


def aggressive_turns_design(geo: AggressiveTurnsGeometry, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and yaw (= course) of the aggressive racetrack at times ``t``."""
    speed = geo.speed * _ramp(t, geo.hover_time, geo.accel_time)
    rate = np.zeros(t.shape)
    w = geo.rate_ramp
    swing = math.radians(geo.slalom_deg)
    tk = geo.hover_time + geo.accel_time + geo.gap
    while tk < t[-1]:
        # Sprint: speed up, hold, slow down (speed is back to `speed` at the end).
        dv = geo.sprint_speed - geo.speed
        speed += dv * _pulse(t, tk, geo.sprint_ramp + geo.sprint_hold, geo.sprint_ramp)
        tk += 2.0 * geo.sprint_ramp + geo.sprint_hold + geo.gap
        # Slalom: +swing, -2 swing, +swing (each a rate pulse of area = its angle).
        for sign, angle in ((1.0, swing), (-1.0, 2.0 * swing), (1.0, swing)):
            plateau = angle / geo.slalom_rate
            rate += sign * geo.slalom_rate * _pulse(t, tk, plateau, w)
            tk += plateau + w + 0.3
        tk += geo.gap
        # 180 deg left turn.
        plateau = np.pi / geo.turn_rate
        rate += geo.turn_rate * _pulse(t, tk, plateau, w)
        tk += plateau + w + geo.gap
    course = math.radians(geo.heading_deg) + _cumtrapz(rate, t[1] - t[0])
    east, north = _planar(t, speed, course, geo.start)
    return np.column_stack([east, north, np.full(t.shape, geo.altitude)]), course
