"""Sensor noise models, seeding, fix delays/outages/outliers and the noise-free mode."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vgnav.errors import VgnavError
from vgnav.flight import ImuNoise, ns_to_s
from vgnav.geo import LocalFrame
from vgnav.sim import BaroParams, FixParams, ImuSimParams, Scenario, SimConfig, simulate
from vgnav.sim.imu import simulate_imu_measurements
from vgnav.sim.sensors import simulate_baro_noise
from vgnav.sim.truth import TruthSample


def _arrays(flight):
    """Every numeric array of a flight, by name."""
    out = {}
    for name in ("imu", "baro", "fix", "groundtruth"):
        obj = flight.sensor(name) if name == "baro" else getattr(flight, name)
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if isinstance(value, np.ndarray):
                out[f"{name}.{f.name}"] = value
    return out


NOISY = SimConfig(Scenario.SURVEY, seed=11, fix=FixParams(rate_hz=10.0, outlier_rate=0.1))


@pytest.fixture(scope="module")
def noisy():
    return simulate(NOISY)


@pytest.fixture(scope="module")
def clean():
    return simulate(dataclasses.replace(NOISY, noise_free=True))


def test_same_seed_same_flight_different_seed_different(noisy):
    again = simulate(NOISY)
    a, b = _arrays(noisy), _arrays(again)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    other = _arrays(simulate(dataclasses.replace(NOISY, seed=12)))
    for key in ("imu.accel", "imu.gyro", "baro.altitude", "fix.position", "groundtruth.b_a"):
        assert not np.array_equal(a[key], other[key]), key
    # The truth itself does not depend on the seed.
    np.testing.assert_array_equal(a["groundtruth.p"], other["groundtruth.p"])


def test_sensor_streams_are_independent(noisy):
    """Changing one sensor's settings leaves the other sensors' noise unchanged."""
    changed = simulate(dataclasses.replace(
        NOISY, fix=FixParams(rate_hz=2.0, outlier_rate=0.0), baro=BaroParams(sigma=0.5)))
    np.testing.assert_array_equal(changed.imu.accel, noisy.imu.accel)
    np.testing.assert_array_equal(changed.imu.gyro, noisy.imu.gyro)
    imu_changed = simulate(dataclasses.replace(NOISY, imu_noise=ImuNoise(accel_noise_density=1e-3)))
    np.testing.assert_array_equal(imu_changed.sensor("baro").altitude, noisy.sensor("baro").altitude)
    np.testing.assert_array_equal(imu_changed.fix.position, noisy.fix.position)


def test_stamps_are_exact_multiples_of_the_period(noisy):
    t0 = noisy.t0_ns
    assert t0 == 1_700_000_000 * 10 ** 9
    for stamps, period in ((noisy.imu.stamps_ns, 5_000_000), (noisy.sensor("baro").stamps_ns, 50_000_000),
                           (noisy.fix.stamps_ns, 100_000_000)):
        assert stamps.dtype == np.int64
        assert np.all((stamps - t0) % period == 0)
    np.testing.assert_array_equal(np.diff(noisy.imu.stamps_ns), 5_000_000)


def test_imu_white_noise_matches_the_density(noisy, clean):
    dt = 1.0 / noisy.imu.rate_hz
    noise = noisy.imu.noise
    gt = noisy.groundtruth
    for meas, exact, bias, density in (
            (noisy.imu.accel, clean.imu.accel, gt.b_a, noise.accel_noise_density),
            (noisy.imu.gyro, clean.imu.gyro, gt.b_w, noise.gyro_noise_density)):
        white = meas - exact - bias
        ratio = white.std(axis=0) / (density / np.sqrt(dt))
        np.testing.assert_allclose(ratio, 1.0, atol=0.03)
        assert np.abs(white.mean(axis=0)).max() < 0.03 * density / np.sqrt(dt)


def test_imu_bias_random_walk_and_turn_on_bias(noisy):
    dt = 1.0 / noisy.imu.rate_hz
    gt, noise = noisy.groundtruth, noisy.imu.noise
    for bias, rw in ((gt.b_a, noise.accel_random_walk), (gt.b_w, noise.gyro_random_walk)):
        steps = np.diff(bias, axis=0)
        np.testing.assert_allclose(steps.std(axis=0) / (rw * np.sqrt(dt)), 1.0, atol=0.03)
    # Turn-on bias: std over many independent draws.
    zeros = np.zeros((2, 3))
    truth = TruthSample(t=np.zeros(2), p_W=zeros, v_W=zeros, a_W=zeros, jerk_W=zeros,
                        world_R_body=np.tile(np.eye(3), (2, 1, 1)), omega_B=zeros,
                        specific_force_B=zeros, yaw=np.zeros(2))
    params = dataclasses.replace(ImuSimParams(), noise=ImuNoise.zero())
    draws = [simulate_imu_measurements(truth, params, np.random.default_rng(i))
             for i in range(2000)]
    b_a0 = np.array([d.b_a[0] for d in draws])
    b_g0 = np.array([d.b_g[0] for d in draws])
    np.testing.assert_allclose(b_a0.std(axis=0), params.accel_turn_on_sigma, rtol=0.08)
    np.testing.assert_allclose(b_g0.std(axis=0), params.gyro_turn_on_sigma, rtol=0.08)


def test_baro_white_noise_and_drift(noisy, clean):
    err = noisy.sensor("baro").altitude - clean.sensor("baro").altitude
    params = NOISY.baro
    # First differences: the slow drift contributes almost nothing.
    np.testing.assert_allclose(np.diff(err).std() / np.sqrt(2.0), params.sigma, rtol=0.04)
    assert noisy.sensor("baro").sigma == params.sigma and noisy.sensor("baro").rate_hz == params.rate_hz
    # Drift alone (negligible white noise), long run: stationary std and correlation time.
    drift_only = BaroParams(rate_hz=20.0, sigma=1e-12, drift_sigma=0.7, drift_tau=10.0)
    d = simulate_baro_noise(4_000_000, drift_only, np.random.default_rng(3))
    np.testing.assert_allclose(d.std(), 0.7, rtol=0.05)
    phi = np.corrcoef(d[:-1], d[1:])[0, 1]  # lag-1 autocorrelation = exp(-dt / tau)
    assert -0.05 / np.log(phi) == pytest.approx(10.0, rel=0.05)


def test_fix_noise_outliers_and_delay(noisy):
    fix, gt = noisy.fix, noisy.groundtruth
    idx = np.searchsorted(gt.stamps_ns, fix.stamps_ns)
    np.testing.assert_array_equal(gt.stamps_ns[idx], fix.stamps_ns)
    err = fix.position - gt.p[idx]
    norm = np.linalg.norm(err, axis=1)
    outlier = norm > 30.0
    np.testing.assert_allclose(norm[outlier], 50.0, rtol=1e-9)
    assert outlier.mean() == pytest.approx(0.1, abs=0.02)
    np.testing.assert_allclose(err[~outlier].std(axis=0), [3.0, 3.0, 5.0], rtol=0.06)
    np.testing.assert_array_equal(fix.sigma, np.tile([3.0, 3.0, 5.0], (len(idx), 1)))
    np.testing.assert_array_equal(fix.arrival_ns - fix.stamps_ns, 485_000_000)
    # Nothing arrives after the flight ends.
    assert fix.arrival_ns.max() <= noisy.imu.stamps_ns[-1]


def test_fix_outages_and_custom_delay(noisy):
    cfg = dataclasses.replace(NOISY, fix=dataclasses.replace(
        NOISY.fix, delay_s=0.3, outages=((60.0, 30.0), (200.0, 15.5))))
    flight = simulate(cfg)
    t = ns_to_s(flight.fix.stamps_ns, flight.t0_ns)
    assert not np.any((t >= 60.0) & (t < 90.0))
    assert not np.any((t >= 200.0) & (t < 215.5))
    assert np.any(np.isclose(t, 59.9)) and np.any(np.isclose(t, 90.0))
    assert np.any(np.isclose(t, 215.5))
    np.testing.assert_array_equal(flight.fix.arrival_ns - flight.fix.stamps_ns, 300_000_000)
    # The fixes outside the outages are exactly those of the flight without outages.
    # (the shorter delay lets one or two more fixes arrive before the end).
    common = np.intersect1d(noisy.fix.stamps_ns, flight.fix.stamps_ns)
    assert common.size == np.count_nonzero(flight.fix.stamps_ns <= noisy.fix.stamps_ns[-1])
    np.testing.assert_array_equal(flight.fix.position[np.isin(flight.fix.stamps_ns, common)],
                                  noisy.fix.position[np.isin(noisy.fix.stamps_ns, common)])


def test_noise_free_is_exact(clean):
    gt = clean.groundtruth
    assert clean.imu.noise == ImuNoise.zero()
    idx = np.searchsorted(gt.stamps_ns, clean.fix.stamps_ns)
    np.testing.assert_array_equal(clean.fix.position, gt.p[idx])  # no outliers either
    np.testing.assert_array_equal(clean.fix.sigma, 0.01)
    assert clean.sensor("baro").sigma == 0.01
    # Baro = height above the origin's ellipsoidal height, through pyproj.
    bidx = np.searchsorted(gt.stamps_ns, clean.sensor("baro").stamps_ns)
    p = gt.p[bidx]
    _, _, h = LocalFrame.from_origin(clean.origin).to_geodetic(p[:, 0], p[:, 1], p[:, 2])
    np.testing.assert_allclose(clean.sensor("baro").altitude, h - clean.origin.alt, atol=1e-6)
    assert np.abs(clean.sensor("baro").altitude - p[:, 2]).max() < 0.05  # earth curvature only


@pytest.mark.parametrize("kwargs, match", [
    (dict(seed=-1), "seed"),
    (dict(duration=0.0), "duration"),
    (dict(duration=float("nan")), "duration"),
    (dict(imu_rate_hz=0.0), "IMU rate"),
    (dict(accel_turn_on_sigma=-1.0), "IMU noise"),
])
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(VgnavError, match=match):
        SimConfig(Scenario.SURVEY, **kwargs)


@pytest.mark.parametrize("kwargs, match", [
    (dict(rate_hz=0.0), "fix rate"),
    (dict(delay_s=-0.1), "delay"),
    (dict(sigma_h=0.0), "sigma_h"),
    (dict(outlier_rate=1.5), "outlier rate"),
    (dict(outages=((-1.0, 5.0),)), "outage"),
    (dict(outages=((1.0, 0.0),)), "outage"),
])
def test_fix_params_reject_bad_values(kwargs, match):
    with pytest.raises(VgnavError, match=match):
        FixParams(**kwargs)
