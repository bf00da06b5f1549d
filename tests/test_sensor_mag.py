"""The magnetometer plug-in (vgnav.sensors.mag, vgnav.sensors.wmm): files, Earth field, factor, simulator,
and heading at start-up on a hovering simulated flight.

Units: microtesla [uT]; samples in body FLU; the Earth field in world ENU.
Pose3 perturbations are ``Pose3.retract(xi)`` (right-multiplied, tangent [rot, trans]),
the chart the factor's Jacobians are defined in (as in tests/test_factors.py).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.errors import FormatError
from vgnav.flight import Flight
from vgnav.io.flight_reader import read_flight
from vgnav.io.flight_writer import write_flight
from vgnav.sensors import PLUGINS, known_blocks, plugin
from vgnav.sensors import mag
from vgnav.sensors.base import StateKeys, StreamContext
from vgnav.sensors.wmm import decimal_year, earth_field, ned_to_enu
from vgnav.sim.scenarios import SURVEY_ORIGIN, Scenario, smootherstep
from vgnav.sim.simulate import (DEFAULT_T0_NS, FixGenerator, ImuGenerator, PluginGenerator, SimConfig, SimContext,
                                default_sensors, sensor_rng, simulate)
from vgnav.sim.truth import TruthTrajectory

EPS = 1e-6


def _pose(rotvec, t) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(Rotation.from_rotvec(rotvec).as_matrix()), np.asarray(t, float))


def _num_jac_pose(fun, pose: gtsam.Pose3) -> np.ndarray:
    cols = []
    for k in range(6):
        e = np.zeros(6)
        e[k] = EPS
        cols.append((fun(pose.retract(e)) - fun(pose.retract(-e))) / (2 * EPS))
    return np.column_stack(cols)


def _num_jac_vec(fun, v: np.ndarray) -> np.ndarray:
    cols = []
    for k in range(v.size):
        e = np.zeros(v.size)
        e[k] = EPS
        cols.append((fun(v + e) - fun(v - e)) / (2 * EPS))
    return np.column_stack(cols)


F_WORLD = np.array([4.7, 23.1, -40.4])  # about the Edwards (California) field, ENU [uT]


# -- registry ------------------------------------------------------------------------

def test_registered_opt_in_with_its_own_letter_and_sim_id():
    p = plugin("mag")
    assert p is mag.PLUGIN and p.folder == "mag0" and not p.simulate_by_default
    assert p.blocks == (mag.MAG_BIAS,) and mag.MAG_BIAS.letter == "m"
    assert [b.letter for b in known_blocks()].count("m") == 1
    assert len({q.sim_sensor_id for q in PLUGINS}) == len(PLUGINS) and p.sim_sensor_id == 6
    assert all(getattr(g, "name", None) != "mag" for g in default_sensors())


# -- residual and factor ---------------------------------------------------------------

POSES = [_pose([0.0, 0.0, 0.0], [0, 0, 0]), _pose([0.3, -0.2, 1.1], [10, -4, 50]),
         _pose([2.5, 0.5, -0.7], [-3, 8, 1])]


@pytest.mark.parametrize("pose", POSES)
def test_residual_value_and_jacobians_against_finite_differences(pose):
    b = np.array([3.0, -7.0, 1.5])
    z = np.array([10.0, -20.0, 30.0])
    r, Hp, Hb = mag.mag_field_residual(pose.rotation().matrix(), b, F_WORLD, z)
    np.testing.assert_allclose(r, pose.rotation().matrix().T @ F_WORLD + b - z, atol=1e-12)
    Np = _num_jac_pose(lambda p: mag.mag_field_residual(p.rotation().matrix(), b, F_WORLD, z)[0], pose)
    Nb = _num_jac_vec(lambda v: mag.mag_field_residual(pose.rotation().matrix(), v, F_WORLD, z)[0], b)
    np.testing.assert_allclose(Hp, Np, atol=1e-6)
    np.testing.assert_allclose(Hb, Nb, atol=1e-8)
    assert Hp.shape == (3, 6) and np.all(Hp[:, 3:] == 0.0)


def test_factor_error_and_jacobians_through_gtsam():
    pose, b = POSES[1], np.array([1.0, 2.0, -3.0])
    z = pose.rotation().matrix().T @ F_WORLD + np.array([0.5, -0.5, 0.25])
    m = mag.MagField(t=1.0, field_body=z, sigma=0.5, world_field=F_WORLD)
    f = m.factor(StateKeys(3))
    values = gtsam.Values()
    values.insert(StateKeys(3).pose, pose)
    values.insert(StateKeys(3).block(mag.MAG_BIAS), b)
    r, Hp, Hb = mag.mag_field_residual(pose.rotation().matrix(), b, F_WORLD, z)
    np.testing.assert_allclose(f.unwhitenedError(values), r, atol=1e-12)
    lin = f.linearize(values)
    A, _ = lin.jacobian()
    np.testing.assert_allclose(A, np.hstack([Hp, Hb]) / 0.5, atol=1e-9)  # whitened by sigma
    assert list(f.keys()) == [gtsam.symbol("x", 3), gtsam.symbol("m", 3)]


# -- Earth field ---------------------------------------------------------------------

def test_wmm_declination_at_the_space_needle_matches_the_package_documentation():
    # Published value: pygeomag's GeoMag.calculate docstring (WMM-2025, Space Needle,
    # Seattle, 47.6205 N 122.3493 W, sea level, 2025.25): declination 15.065629638512593 deg.
    ef = earth_field(47.6205, -122.3493, 0.0, 2025.25)
    assert ef.model == "WMM-2025"
    assert ef.declination_deg == pytest.approx(15.065629638512593, abs=1e-9)
    # Components are consistent with the angles, and ENU is (east, north, up).
    enu = ef.enu
    assert np.linalg.norm(enu) == pytest.approx(ef.strength_ut, rel=1e-9)
    assert math.degrees(math.atan2(enu[0], enu[1])) == pytest.approx(ef.declination_deg, abs=1e-9)
    assert math.degrees(math.atan2(-enu[2], math.hypot(enu[0], enu[1]))) == pytest.approx(ef.inclination_deg,
                                                                                          abs=1e-9)
    assert 45.0 < ef.strength_ut < 60.0  # the field is ~50 uT at mid latitudes (units are uT, not nT)
    np.testing.assert_array_equal(ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


def test_decimal_year_and_out_of_span_dates_warn():
    assert decimal_year(DEFAULT_T0_NS) == pytest.approx(2023 + (317 + 22.2222 / 24) / 365, abs=1e-5)
    with pytest.warns(UserWarning, match="outside the World Magnetic Model"):
        ef = earth_field(34.9, -117.8, 660.0, 1970.0)
    assert ef.model == "WMM-2010"


# -- files -----------------------------------------------------------------------------

def _small_flight(params=mag.MagSimParams(), duration=2.0) -> Flight:
    cfg = SimConfig(scenario=Scenario.SURVEY, seed=3, duration=duration)
    return simulate(cfg, sensors=(*default_sensors(), mag.mag_generator(params)))


def test_round_trip_write_read(tmp_path):
    fl = _small_flight(mag.MagSimParams(rate_hz=25.0, sigma=0.4, hard_iron=(1.0, 2.0, 3.0)))
    data = fl.sensor("mag")
    assert data.field_body.shape == (51, 3) and data.origin == fl.origin
    out = write_flight(fl, tmp_path / "f")
    assert (out / "mav0" / "mag0" / "data.csv").read_text().splitlines()[0] == \
        "#timestamp [ns],m_x [uT],m_y [uT],m_z [uT]"
    back = read_flight(out).sensor("mag")
    np.testing.assert_array_equal(back.stamps_ns, data.stamps_ns)
    np.testing.assert_array_equal(back.field_body, data.field_body)
    assert (back.rate_hz, back.sigma, back.origin) == (25.0, 0.4, fl.origin)
    assert fl.extra["simulator"]["mag"]["hard_iron_ut"] == [1.0, 2.0, 3.0]


def test_reader_refuses_an_impossible_field_naming_file_line_and_column(tmp_path):
    d = tmp_path / "mag0"
    d.mkdir()
    (d / "data.csv").write_text("#timestamp [ns],m_x [uT],m_y [uT],m_z [uT]\n"
                                "100,20.0,5.0,-40.0\n200,20.0,-48000.0,-40.0\n")  # nT written as uT
    with pytest.raises(FormatError) as e:
        mag.read(d)
    assert e.value.line == 3 and e.value.field == "m_y [uT]" and "data.csv" in str(e.value)
    (d / "data.csv").write_text("#timestamp [ns],m_x [uT],m_y [uT],m_z [uT]\n100,20.0,5.0,-40.0\n")
    (d / "sensor.yaml").write_text("sensor_type: magnetometer\nnoise_std: 300\n")
    with pytest.raises(FormatError) as e:
        mag.read(d)
    assert e.value.field == "noise_std"
    (d / "sensor.yaml").write_text("sensor_type: barometer\n")
    with pytest.raises(FormatError):
        mag.read(d)


# -- measurements ------------------------------------------------------------------------

def test_disturbed_samples_are_flagged_down_weighted_and_counted():
    n = 20
    z = np.tile(F_WORLD, (n, 1))            # identity attitude, no hard iron
    z[[3, 11]] *= 1.3                       # +30 %: a motor current, steel nearby
    z[7] *= 0.9                             # -10 %: inside the 15 % band
    data = mag.MagData(stamps_ns=np.arange(n, dtype=np.int64) * 20_000_000, field_body=z, sigma=0.3)
    strength = float(np.linalg.norm(F_WORLD))
    np.testing.assert_array_equal(np.flatnonzero(mag.disturbed_mask(data, strength)), [3, 11])
    ctx = StreamContext(t0_ns=0, options=mag.MagOptions(world_field=tuple(F_WORLD)))
    with pytest.warns(UserWarning, match="2 of 20 samples disturbed"):
        ms = mag.measurements(data, ctx)
    sig = np.array([m.sigma for m in ms])
    np.testing.assert_allclose(sig, np.where(np.isin(np.arange(n), [3, 11]), 3.0, 0.3))  # x10 when disturbed
    assert ms[5].t == pytest.approx(0.1)


def test_no_origin_skips_the_magnetometer_with_a_warning():
    data = mag.MagData(stamps_ns=np.array([0, 1], dtype=np.int64), field_body=np.tile(F_WORLD, (2, 1)))
    with pytest.warns(UserWarning, match="no geodetic origin"):
        assert mag.measurements(data, StreamContext(t0_ns=0)) == []
    # An origin on the data: the field is the WMM's there.
    ms = mag.measurements(replace(data, origin=SURVEY_ORIGIN), StreamContext(t0_ns=DEFAULT_T0_NS))
    np.testing.assert_allclose(ms[0].world_field, mag.world_field_of(SURVEY_ORIGIN, DEFAULT_T0_NS))
    assert ms[0].sigma == mag.MagOptions().default_sigma


# -- simulator -----------------------------------------------------------------------------

def test_noise_free_simulation_is_the_rotated_model_field_and_plugin_generator_works():
    cfg = SimConfig(scenario=Scenario.SURVEY, seed=1, duration=2.0, noise_free=True)
    fl = simulate(cfg, sensors=(*default_sensors(), PluginGenerator(plugin("mag"))))
    data, gt = fl.sensor("mag"), fl.groundtruth
    f_w = mag.world_field_of(fl.origin, fl.t0_ns)
    k = np.searchsorted(gt.stamps_ns, data.stamps_ns)
    R = Rotation.from_quat(gt.q_wxyz[k][:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(data.field_body, np.einsum("nji,j->ni", R, f_w), atol=1e-9)
    assert data.rate_hz == 50.0 and data.sigma == mag.NOMINAL_SIGMA_NOISE_FREE


def test_simulated_declination_error_turns_the_field_clockwise():
    p = mag.MagSimParams(declination_error_deg=2.0, strength_scale=1.05)
    f = mag.true_world_field(F_WORLD, p)
    decl = lambda v: math.degrees(math.atan2(v[0], v[1]))  # noqa: E731 - east of north
    assert decl(f) - decl(F_WORLD) == pytest.approx(2.0, abs=1e-9)
    assert np.linalg.norm(f) == pytest.approx(1.05 * np.linalg.norm(F_WORLD))


# -- done-when: heading at start-up on a hovering flight ---------------------------------------

HOVER_S = 15.0
YAW0 = math.radians(30.0)
HARD_IRON = np.array([8.0, -5.0, 4.0])  # uT, body; |b| = 10 uT, a fifth of the field
HOVER_MAG = mag.MagSimParams(hard_iron=tuple(HARD_IRON), declination_error_deg=2.0, strength_scale=1.05)


def _hover_flight(seed: int = 0) -> Flight:
    """Hover at 20 m over the survey origin with one slow pirouette (a full yaw turn, 1-9 s).

    The turn is what makes a hard iron observable: at a fixed attitude the offset and the
    heading cannot be told apart (three equations, four unknowns)."""
    t = np.arange(0.0, HOVER_S + 2.0 + 1e-9, 0.05)
    yaw = YAW0 + 2.0 * np.pi * smootherstep((t - 1.0) / 8.0)
    truth = TruthTrajectory.from_samples(t, np.tile([5.0, -3.0, 20.0], (t.size, 1)), yaw, duration=HOVER_S)
    cfg = SimConfig(scenario=Scenario.SURVEY, seed=seed, duration=HOVER_S)
    ctx = SimContext(config=cfg, truth=truth, origin=SURVEY_ORIGIN, t0_ns=DEFAULT_T0_NS, duration_s=HOVER_S)
    fields: dict = {}
    for g in (ImuGenerator(), FixGenerator()):
        fields.update(g.generate(ctx, sensor_rng(seed, g.sensor_id)))
    gen = mag.mag_generator(HOVER_MAG)
    sensors = gen.generate(ctx, sensor_rng(seed, gen.sensor_id))["sensors"]
    return Flight(name="hover_mag", origin=SURVEY_ORIGIN, sensors=sensors, **fields)


def _yaw(q_wxyz: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(np.asarray(q_wxyz)[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 0]


def _run_hover(monkeypatch, yaw_error_deg: float | None, yaw_sigma: float | None):
    """Online yaw error [deg] vs time, the final hard-iron estimate of the last state, and the
    run's stats (``yaw_error_deg`` None: the default start, no initial heading given)."""
    import vgnav.estimation.driver as D
    import vgnav.estimation.startup as S
    from vgnav.estimation.config import EstimatorConfig, EstimatorMode
    from vgnav.estimation.initialize import InitConfig
    from vgnav.estimation.stream import flight_stream, groundtruth_trajectory

    fl = _hover_flight()
    with warnings.catch_warnings():
        warnings.simplefilter("error")     # the field stays within 15 % of the model: nothing flagged
        stream = flight_stream(fl)
    if yaw_sigma is not None:
        # InitConfig has no yaw-sigma option, and a start with a known heading at rest from
        # a single fix gets 0.1 rad: loosen only the yaw sigma of the initialiser's prior.
        real = S.try_initialize

        def loose(*args, **kwargs):
            out = real(*args, **kwargs)
            if out is None:
                return None
            t0, prior = out
            return t0, replace(prior, sigma_rot=(*prior.sigma_rot[:2], yaw_sigma))

        monkeypatch.setattr(S, "try_initialize", loose)
    # RunResult carries no nuisance blocks: record the final states' estimates on the way out.
    seen: list = []
    real_traj = D._to_trajectory

    def record(times, ests, covs):
        seen.append((list(times), list(ests)))
        return real_traj(times, ests, covs)

    monkeypatch.setattr(D, "_to_trajectory", record)
    cfg = (EstimatorConfig(mode=EstimatorMode.ISAM2) if yaw_error_deg is None else
           EstimatorConfig(mode=EstimatorMode.ISAM2,
                           init=InitConfig(initial_heading=YAW0 + math.radians(yaw_error_deg))))
    res = D.run_estimator(stream, cfg)
    gt = groundtruth_trajectory(fl)
    on = res.online
    k = np.clip(np.searchsorted(gt.t, on.t), 0, gt.t.size - 1)
    err = np.degrees(np.angle(np.exp(1j * (_yaw(on.q_wxyz) - _yaw(gt.q_wxyz[k])))))
    times, ests = seen[0]                   # the first call is the final estimate
    bias = np.asarray(ests[int(np.argmax(times))].block_value(mag.MAG_BIAS))
    return on.t, err, bias, res.stats


@pytest.mark.parametrize("yaw_error_deg,yaw_sigma", [(40.0, 0.5), (15.0, None)])
def test_magnetometer_gives_heading_at_start_up_on_a_hover(monkeypatch, yaw_error_deg, yaw_sigma):
    """Hover with a hard iron, a field 2 deg off in declination and 5 % in strength.

    40 deg wrong with a loose 0.5 rad yaw prior, and 15 deg wrong with the initialiser's own
    0.1 rad: the online yaw error is under 5 deg from 10 s on (measured: 1.3 and 2.8 deg at
    10 s; what remains comes mostly from the 2 deg declination error, which no magnetometer sees).

    The hard iron is estimated to within 0.05 |F| + 1 uT (3.3 uT): a constant offset
    absorbs the part of the 5 % strength error that does not turn with the body (the
    vertical, 0.05 x 40 uT = 2 uT); the horizontal components, which give the heading,
    to within 1 uT (measured error 2.6 uT in all, 0.2 uT horizontally)."""
    t, err, bias, _stats = _run_hover(monkeypatch, yaw_error_deg, yaw_sigma)
    assert abs(err[np.argmin(np.abs(t - 0.5))]) > yaw_error_deg - 5.0     # it did start wrong
    assert np.abs(err[t >= 10.0]).max() < 5.0
    strength = np.linalg.norm(mag.world_field_of(SURVEY_ORIGIN, DEFAULT_T0_NS))
    assert np.linalg.norm(bias - HARD_IRON) < 0.05 * strength + 1.0
    assert np.linalg.norm(bias[:2] - HARD_IRON[:2]) < 1.0


def test_default_start_takes_the_magnetometer_heading_at_the_first_fix(monkeypatch):
    """No initial heading, no motion: the default (course) start would wait 20 s for a course.
    With a magnetometer it starts at the first fix, its yaw linearised at the tilt-compensated
    heading of the samples (hard iron unknown: the yaw sigma stays that of an unknown heading,
    so the 9 uT hard iron, ~25 deg of heading here, does not lock in) and the field factors
    converge it: the same bounds as with a given heading (measured: 0.1 s start, yaw error
    under 3 deg from 10 s on)."""
    t, err, bias, stats = _run_hover(monkeypatch, None, None)
    assert stats.t_init < 1.0                          # the first fix, not 20 s later
    assert np.abs(err[t >= 10.0]).max() < 5.0
    strength = np.linalg.norm(mag.world_field_of(SURVEY_ORIGIN, DEFAULT_T0_NS))
    assert np.linalg.norm(bias - HARD_IRON) < 0.05 * strength + 1.0
    assert np.linalg.norm(bias[:2] - HARD_IRON[:2]) < 1.0


@pytest.mark.parametrize("yaw,roll,pitch", [(0.3, 0.0, 0.0), (-2.5, 0.2, -0.1), (3.0, -0.3, 0.25)])
def test_tilt_compensated_yaw_recovers_the_attitude_yaw(yaw, roll, pitch):
    """Closed form: the body reads R^T f_world; levelled with the true roll and pitch, the yaw
    that maps it onto the model field is the attitude's yaw."""
    f_w = mag.world_field_of(SURVEY_ORIGIN, DEFAULT_T0_NS)
    R = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    R_level = Rotation.from_euler("ZYX", [0.0, pitch, roll]).as_matrix()
    got = mag.tilt_compensated_yaw(R_level, R.T @ f_w, f_w)
    assert abs(np.angle(np.exp(1j * (got - yaw)))) < 1e-9
    m = mag.MagField(t=0.0, field_body=R.T @ f_w, sigma=0.5, world_field=f_w)
    assert m.heading_hint(R_level) == pytest.approx(got)
    vertical = R_level.T @ np.array([0.0, 0.0, -40.0])      # levelled, the field points straight down
    assert mag.tilt_compensated_yaw(R_level, vertical, f_w) is None


def test_a_short_hover_without_magnetometer_starts_at_its_first_fixes():
    """The same 15 s hover without the magnetometer: no course, no heading, and the stream ends
    before the course start's 20 s wait. It used to raise "could not initialise"; now the
    start is at the first fixes with the heading unknown (every state flagged ``init``, the
    position still follows the fixes)."""
    from vgnav.estimation.config import EstimatorConfig, EstimatorMode
    from vgnav.estimation.driver import run_estimator
    from vgnav.estimation.stream import flight_stream, groundtruth_trajectory

    fl = _hover_flight()
    fl = replace(fl, sensors={k: v for k, v in fl.sensors.items() if k != "mag"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_estimator(flight_stream(fl), EstimatorConfig(mode=EstimatorMode.FILTER))
    assert res.stats.t_init < 1.0
    gt = groundtruth_trajectory(fl)
    fin = res.final
    assert fin.t[0] < 1.0 and fin.t[-1] > HOVER_S - 1.0
    err = np.linalg.norm(fin.p - gt.interpolate(fin.t).p, axis=1)
    fix_err = np.linalg.norm(fl.fix.position - gt.interpolate((fl.fix.stamps_ns - fl.imu.stamps_ns[0]) / 1e9).p,
                             axis=1)
    # the 15 fixes (sigma 3 / 3 / 5 m) scatter by ~7 m: the estimate averages them (measured 3.9 m)
    assert np.sqrt(np.mean(err ** 2)) < 0.8 * np.sqrt(np.mean(fix_err ** 2))
