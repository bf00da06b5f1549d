"""The simulated flights: kinematic designs turned into :class:`TruthTrajectory` objects.

Each scenario is designed in the time domain on a fine grid from C^3-smooth
building blocks (the septic "smootherstep", whose first three derivatives vanish
at both ends), then sampled every :data:`KNOT_STEP_S` and interpolated by
quintic splines (:meth:`TruthTrajectory.from_samples`). Geometry and timing are
described in docs/simulator.md.

World frame: ENU [m] about the scenario origin; the ground is the plane z = 0
(flat terrain at the origin's ellipsoidal height).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from vgnav.flight import GeodeticOrigin, Landmarks
from vgnav.sim.truth import TruthTrajectory

__all__ = [
    "KNOT_STEP_S", "LANDING", "SURVEY", "SURVEY_ORIGIN", "LandingGeometry", "Scenario", "SurveyGeometry",
    "build_truth", "default_duration", "scenario_landmarks", "scenario_origin", "smootherstep",
]

KNOT_STEP_S = 0.05
"""Spacing of the spline interpolation samples [s]."""

_DESIGN_STEP_S = 0.01  # integration grid of the time-domain designs [s]


class Scenario(enum.Enum):
    """Which flight to simulate (the CLI's ``SCENARIO`` argument is the value).

    ``LANDING`` and ``SURVEY`` are the paper experiments' flights (below); the other
    members are the robustness families of :mod:`vgnav.sim.families`.
    """

    LANDING = "landing"
    SURVEY = "survey"
    FIGURE8 = "figure8"                    # survey figure-8 at 15 m/s after a 10 s hover
    LAWNMOWER = "lawnmower"                # multirotor stop-and-go lawn-mower, yaw turned while hovering
    HOVER_THEN_GO = "hover-then-go"        # 20 s hover, then 8 m/s round a square
    SLOW_APPROACH = "slow-approach"        # descending approach to the AFRC pad at 0.5-2 m/s
    SIDE_FLIGHT = "side-flight"            # crabbing (yaw != course) round a square, then a slow yaw spin
    AGGRESSIVE_TURNS = "aggressive-turns"  # racetrack of 2-3 g turns, slalom and sprints


def smootherstep(x: np.ndarray) -> np.ndarray:
    """C^3 step from 0 (x <= 0) to 1 (x >= 1): ``35x^4 - 84x^5 + 70x^6 - 20x^7``.

    Its first three derivatives vanish at 0 and 1; ``S(x) + S(1 - x) = 1``, so a
    ramp of width w centred anywhere integrates like an ideal step at its centre.
    """
    u = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return u ** 4 * (35.0 + u * (-84.0 + u * (70.0 - 20.0 * u)))


def _ramp(t: np.ndarray, start: float, width: float) -> np.ndarray:
    """``smootherstep((t - start) / width)``."""
    return smootherstep((t - start) / width)


def _cumtrapz(y: np.ndarray, dt: float) -> np.ndarray:
    """Cumulative trapezoidal integral of uniformly sampled ``y`` (starts at 0)."""
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * dt, axis=0)
    return out


# --------------------------------------------------------------------------- landing


@dataclass(frozen=True)
class LandingGeometry:
    """The approach and landing (AFRC Alta8-like), all in the helipad-centred ENU frame.

    The vehicle hovers at rest ``start_distance`` metres out along the approach
    azimuth, on the glideslope; accelerates along the glideslope (which passes
    through the pad centre), cruises at constant speed, flattens out over the last
    ``flare_distance`` metres so it stops ``hover_height`` above the pad centre,
    hovers, descends vertically onto the pad and rests there until the end.

    Attributes:
        approach_azimuth_deg: direction from the pad to the start [deg ENU, from
            east, CCW]: 20 deg, i.e. the vehicle comes in from the east-north-east
            along the lead-in cones' line (LIC_5 -> LIC_1 lies at ~19.9 deg).
            Heading (yaw) is constant, pointing at the pad: azimuth + 180 deg.
        glideslope_deg: descent angle of the path [deg].
        start_distance: horizontal distance of the start from the pad centre [m].
        hover_height: height of the final hover above the pad [m].
        flare_distance: horizontal distance over which the path flattens from the
            glideslope to the hover height [m].
        t_hover_start: initial hover [s]. t_accel: speed-up ramp [s].
        t_decel: slow-down ramp [s] (ends at rest over the pad).
        t_hover_pad: hover over the pad before the vertical descent [s].
        t_descent: vertical descent [s]. t_rest: rest on the pad at the end [s].
        rest_height: height of the body origin (centre of mass) above the pad when
            standing on it [m] (landing gear; the Alta8 camera hangs 0.43 m below the
            CoM, so 0 would put it under the ground). The whole path is raised by it.
        nominal_duration: total of the phases [s]; the cruise fills what is left.
    """

    approach_azimuth_deg: float = 20.0
    glideslope_deg: float = 9.0
    start_distance: float = 400.0
    hover_height: float = 1.5
    flare_distance: float = 30.0
    t_hover_start: float = 5.0
    t_accel: float = 10.0
    t_decel: float = 8.0
    t_hover_pad: float = 1.0
    t_descent: float = 3.5
    t_rest: float = 1.5
    rest_height: float = 0.5
    nominal_duration: float = 160.0

    @property
    def heading(self) -> float:
        """Constant yaw [rad, ENU]: toward the pad."""
        return math.radians(self.approach_azimuth_deg + 180.0)

    @property
    def cruise_time(self) -> float:
        """Duration of the constant-speed glide [s]."""
        fixed = (self.t_hover_start + self.t_accel + self.t_decel + self.t_hover_pad
                 + self.t_descent + self.t_rest)
        return self.nominal_duration - fixed

    @property
    def cruise_ground_speed(self) -> float:
        """Horizontal speed during the glide [m/s] (the ramps cover half their width each)."""
        return self.start_distance / (self.cruise_time + 0.5 * (self.t_accel + self.t_decel))

    @property
    def touchdown_time(self) -> float:
        """When the vertical descent ends on the pad [s]."""
        return self.nominal_duration - self.t_rest


LANDING = LandingGeometry()


def _landing_design(geo: LandingGeometry, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (M, 3) and yaw (M,) of the landing at times ``t`` (from 0)."""
    if geo.cruise_time <= 0:
        raise ValueError("landing phases exceed the nominal duration")
    V = geo.cruise_ground_speed
    t_a = geo.t_hover_start
    t_d = t_a + geo.t_accel + geo.cruise_time          # start of the slow-down
    t_stop = t_d + geo.t_decel                          # at rest over the pad
    t_desc = t_stop + geo.t_hover_pad                   # start of the vertical descent
    dt = t[1] - t[0]
    speed = V * (_ramp(t, t_a, geo.t_accel) - _ramp(t, t_d, geo.t_decel))
    # Horizontal distance from the pad, exactly 0 after the stop.
    travelled = _cumtrapz(speed, dt)
    if t[-1] < t_stop:
        raise ValueError("the landing design grid must extend past the stop over the pad")
    d = geo.start_distance * (1.0 - travelled / travelled[-1])
    d = np.where(t >= t_stop, 0.0, d)
    # Height: glideslope through the pad, flattened to hover_height near the pad
    # (monotone in d as long as hover_height * max(S') / flare_distance <= tan(gamma)),
    # then the vertical descent.
    tan_g = math.tan(math.radians(geo.glideslope_deg))
    height = d * tan_g + geo.hover_height * (1.0 - smootherstep(d / geo.flare_distance))
    height -= geo.hover_height * _ramp(t, t_desc, geo.t_descent)
    height += geo.rest_height
    az = math.radians(geo.approach_azimuth_deg)
    p = np.column_stack([d * math.cos(az), d * math.sin(az), height])
    return p, np.full(t.shape, geo.heading)


# --------------------------------------------------------------------------- survey


@dataclass(frozen=True)
class SurveyGeometry:
    """A SatLoc-like lawn-mower mapping flight (already airborne at t = 0).

    East-west legs joined by alternating 180 deg turns (left, right, ...) so the
    pattern progresses north. On each leg the vehicle flies ``leg_speed``, slows to
    ``turn_speed`` before a turn and speeds up after it; the turn rate ramps
    smoothly up and down. Altitude above ground varies as
    ``alt_mean + sum(amp * sin(2 pi t / period + phase))`` (stays inside 100-300 m).
    Yaw = the horizontal velocity heading.

    Attributes:
        start: (east, north) of the start [m]; heading east at ``leg_speed``.
        leg_time: duration of one straight leg, speed ramps included [s].
        speed_ramp: width of each speed ramp [s].
        turn_time: turn-rate plateau length measured between ramp centres [s]
            (turn rate = pi / turn_time).
        turn_ramp: width of the turn-rate ramps [s].
        leg_speed, turn_speed: [m/s].
        alt_mean, alt_terms: mean altitude [m] and (amplitude [m], period [s], phase [rad]).
        nominal_duration: default flight length [s].
    """

    start: tuple[float, float] = (-350.0, -230.0)
    leg_time: float = 60.0
    speed_ramp: float = 6.0
    turn_time: float = 30.0
    turn_ramp: float = 4.0
    leg_speed: float = 12.0
    turn_speed: float = 8.0
    alt_mean: float = 200.0
    alt_terms: tuple[tuple[float, float, float], ...] = ((50.0, 180.0, 0.0), (20.0, 70.0, 1.0))
    nominal_duration: float = 360.0


SURVEY = SurveyGeometry()


def _survey_design(geo: SurveyGeometry, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (M, 3) and yaw (M,) of the survey at times ``t`` (from 0)."""
    dt = t[1] - t[0]
    cycle = geo.leg_time + geo.turn_time + geo.turn_ramp
    speed = np.full(t.shape, geo.leg_speed)
    rate = np.zeros(t.shape)
    n_turns = int(np.ceil(t[-1] / cycle)) + 1
    dv = geo.leg_speed - geo.turn_speed
    for k in range(n_turns):
        t_turn = k * cycle + geo.leg_time               # turn-rate ramp starts here
        t_turn_end = t_turn + geo.turn_time + geo.turn_ramp
        speed -= dv * (_ramp(t, t_turn - geo.speed_ramp, geo.speed_ramp)
                       - _ramp(t, t_turn_end, geo.speed_ramp))
        sign = 1.0 if k % 2 == 0 else -1.0              # left, right, left, ...
        rate += sign * (math.pi / geo.turn_time) * (
            _ramp(t, t_turn, geo.turn_ramp) - _ramp(t, t_turn + geo.turn_time, geo.turn_ramp))
    yaw = _cumtrapz(rate, dt)
    east = geo.start[0] + _cumtrapz(speed * np.cos(yaw), dt)
    north = geo.start[1] + _cumtrapz(speed * np.sin(yaw), dt)
    up = np.full(t.shape, geo.alt_mean)
    for amp, period, phase in geo.alt_terms:
        up += amp * np.sin(2.0 * np.pi * t / period + phase)
    return np.column_stack([east, north, up]), yaw


# --------------------------------------------------------------------------- public


def _family(scenario: Scenario):
    """(geometry, design function) of a robustness family (:mod:`vgnav.sim.families`)."""
    from vgnav.sim import families as F

    return {
        Scenario.FIGURE8: (F.FIGURE8, F.figure8_design),
        Scenario.LAWNMOWER: (F.LAWNMOWER, F.lawnmower_design),
        Scenario.HOVER_THEN_GO: (F.HOVER_THEN_GO, F.hover_then_go_design),
        Scenario.SLOW_APPROACH: (F.SLOW_APPROACH, F.slow_approach_design),
        Scenario.SIDE_FLIGHT: (F.SIDE_FLIGHT, F.side_flight_design),
        Scenario.AGGRESSIVE_TURNS: (F.AGGRESSIVE_TURNS, F.aggressive_turns_design),
    }[scenario]


def default_duration(scenario: Scenario) -> float:
    """The scenario's nominal length [s] (landing 160 s, survey 360 s; the families' in
    :mod:`vgnav.sim.families`)."""
    if scenario in (Scenario.LANDING, Scenario.SURVEY):
        return LANDING.nominal_duration if scenario is Scenario.LANDING else SURVEY.nominal_duration
    return float(_family(scenario)[0].nominal_duration)


def build_truth(scenario: Scenario, duration: float) -> TruthTrajectory:
    """The ground-truth trajectory of ``scenario`` on ``[0, duration]`` seconds.

    A landing (or slow approach) shorter than its nominal length is cut short (it
    ends mid-approach); a longer one rests longer on the pad. A survey and the other
    families keep flying their patterns.

    Raises:
        ValueError: if ``duration`` is not positive.
    """
    if not duration > 0.0:
        raise ValueError(f"duration must be positive, got {duration}")
    # Design a little beyond the end so the spline's end conditions stay outside.
    span = duration + 2.0
    if scenario is Scenario.LANDING:
        span = max(span, LANDING.nominal_duration + 2.0)
    elif scenario is Scenario.SLOW_APPROACH:
        span = max(span, _family(scenario)[0].nominal_duration + 2.0)
    n_fine = int(round(span / _DESIGN_STEP_S)) + 1
    t_fine = np.arange(n_fine) * _DESIGN_STEP_S
    if scenario is Scenario.LANDING:
        p, yaw = _landing_design(LANDING, t_fine)
    elif scenario is Scenario.SURVEY:
        p, yaw = _survey_design(SURVEY, t_fine)
    else:
        geo, design = _family(scenario)
        p, yaw = design(geo, t_fine)
    stride = int(round(KNOT_STEP_S / _DESIGN_STEP_S))
    return TruthTrajectory.from_samples(t_fine[::stride], p[::stride], yaw[::stride],
                                        duration=duration)


SURVEY_ORIGIN = GeodeticOrigin(lat=34.93, lon=-117.84, alt=660.0)
"""Survey origin: the middle of Rogers Dry Lake (Edwards, California), a flat open
lakebed next to NASA AFRC. WGS84; the ellipsoidal height (~693 m above sea level,
geoid undulation ~ -33 m) is approximate."""


def scenario_origin(scenario: Scenario) -> GeodeticOrigin:
    """The geodetic origin of the world frame: the AFRC helipad centre (landing, slow
    approach) or :data:`SURVEY_ORIGIN` (survey and the other families)."""
    if scenario in (Scenario.LANDING, Scenario.SLOW_APPROACH):
        from vgnav.landmarks import afrc_helipad_centre

        return afrc_helipad_centre()
    return SURVEY_ORIGIN


def scenario_landmarks(scenario: Scenario) -> Landmarks | None:
    """Known landmarks: the AFRC helipad table (landing, slow approach) or none (the others)."""
    if scenario in (Scenario.LANDING, Scenario.SLOW_APPROACH):
        from vgnav.landmarks import afrc_landmarks

        return afrc_landmarks()
    return None
