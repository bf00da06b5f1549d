"""IMU realities (logging rate and decimation, vibration, dropouts, scale factor and
misalignment, clipping) and the IMU grades: each does what it says, each draws from its
own stream, and with every reality off the flight is the default one, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.errors import VgnavError
from vgnav.flight import ns_to_s
from vgnav.io.flight_reader import read_flight
from vgnav.io.flight_writer import write_flight
from vgnav.sim import GRAVITY, Scenario, SimConfig, simulate
from vgnav.sim.imu import AxisErrors, ImuDecimation, ImuRealities, Vibration
from vgnav.sim.imu_grades import ADIS16448, GRADES, MPU6000, TACTICAL, apply_grade, grade

BASE = SimConfig(Scenario.SURVEY, seed=3, duration=60.0)


def _arrays(flight):
    out = {}
    for name in ("imu", "fix", "groundtruth"):
        obj = getattr(flight, name)
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if isinstance(value, np.ndarray):
                out[f"{name}.{f.name}"] = value
    for name, obj in flight.sensors.items():
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if isinstance(value, np.ndarray):
                out[f"{name}.{f.name}"] = value
    return out


def _assert_identical(a, b):
    fa, fb = _arrays(a), _arrays(b)
    assert fa.keys() == fb.keys()
    for key in fa:
        assert fa[key].dtype == fb[key].dtype and fa[key].shape == fb[key].shape, key
        assert fa[key].tobytes() == fb[key].tobytes(), key


@pytest.fixture(scope="module")
def default():
    return simulate(BASE)


@pytest.fixture(scope="module")
def clean():
    return simulate(dataclasses.replace(BASE, noise_free=True))


def _with(config=BASE, **realities):
    return dataclasses.replace(config, imu_realities=ImuRealities(**realities))


def test_realities_off_give_the_default_flight_bit_for_bit(default):
    off = ImuRealities(log_rate_hz=None, vibration=(), dropouts=(), accel_errors=AxisErrors(),
                       gyro_errors=AxisErrors(), accel_range=None, gyro_range=None)
    assert not off.active and not ImuRealities().active
    again = simulate(dataclasses.replace(BASE, imu_realities=off))
    _assert_identical(again, default)
    assert again.extra == default.extra and "imu_realities" not in default.extra["simulator"]
    np.testing.assert_array_equal(default.groundtruth.stamps_ns, default.imu.stamps_ns)


def test_realities_never_change_the_imu_noise_stream(default):
    """A reality that does not touch a signal leaves it bit for bit as in the default flight:
    the biases and white noise are drawn exactly as without realities."""
    dropped = simulate(_with(dropouts=((10.0, 2.0),)))
    keep = np.isin(default.imu.stamps_ns, dropped.imu.stamps_ns)
    assert dropped.imu.gyro.tobytes() == default.imu.gyro[keep].tobytes()
    assert dropped.imu.accel.tobytes() == default.imu.accel[keep].tobytes()
    accel_only = simulate(_with(accel_errors=AxisErrors(scale_sigma_ppm=1000.0, misalignment_sigma_deg=0.1),
                                vibration=(Vibration(120.0, accel_amplitude=(3.0, 3.0, 3.0)),)))
    assert accel_only.imu.gyro.tobytes() == default.imu.gyro.tobytes()
    assert accel_only.groundtruth.b_a.tobytes() == default.groundtruth.b_a.tobytes()
    # Other sensors never see the IMU's realities.
    assert accel_only.fix.position.tobytes() == default.fix.position.tobytes()
    assert accel_only.sensor("baro").altitude.tobytes() == default.sensor("baro").altitude.tobytes()


def test_each_reality_draws_from_its_own_stream():
    both = simulate(_with(BASE, accel_errors=AxisErrors(scale_sigma_ppm=1000.0),
                          gyro_errors=AxisErrors(misalignment_sigma_deg=0.1)))
    accel_only = simulate(_with(BASE, accel_errors=AxisErrors(scale_sigma_ppm=1000.0)))
    assert both.imu.accel.tobytes() == accel_only.imu.accel.tobytes()
    with_vib = simulate(_with(BASE, accel_errors=AxisErrors(scale_sigma_ppm=1000.0),
                              vibration=(Vibration(150.0, gyro_amplitude=(0.01, 0.01, 0.01)),)))
    assert with_vib.imu.accel.tobytes() == accel_only.imu.accel.tobytes()
    m1 = both.extra["simulator"]["imu_realities"]["accel_matrix"]
    m2 = with_vib.extra["simulator"]["imu_realities"]["accel_matrix"]
    assert m1 == m2
    other_seed = simulate(dataclasses.replace(_with(BASE, accel_errors=AxisErrors(scale_sigma_ppm=1000.0)), seed=4))
    assert other_seed.extra["simulator"]["imu_realities"]["accel_matrix"] != m1


@pytest.mark.parametrize("internal, logged", [(200.0, 50.0), (1000.0, 200.0)])
def test_logging_rate_gives_the_rate_and_averages_or_picks(internal, logged):
    fast = simulate(dataclasses.replace(BASE, noise_free=True, imu_rate_hz=internal))
    m = int(round(internal / logged))
    for mode in ImuDecimation:
        fl = simulate(_with(dataclasses.replace(BASE, noise_free=True, imu_rate_hz=internal),
                            log_rate_hz=logged, decimation=mode))
        assert fl.imu.rate_hz == logged
        np.testing.assert_array_equal(np.diff(fl.imu.stamps_ns), int(round(1e9 / logged)))
        assert fl.imu.stamps_ns.size == int(60 * logged) + 1
        np.testing.assert_array_equal(fl.groundtruth.stamps_ns, fl.imu.stamps_ns)
        np.testing.assert_array_equal(fl.imu.stamps_ns, fast.imu.stamps_ns[::m])
        if mode is ImuDecimation.PICK:
            np.testing.assert_array_equal(fl.imu.accel, fast.imu.accel[::m])
        else:
            # Mean of the internal samples of [t_i, t_i + T) (the last interval is the last sample).
            block = fast.imu.gyro[:-1].reshape(-1, m, 3).mean(axis=1)
            np.testing.assert_allclose(fl.imu.gyro[:-1], block, rtol=0, atol=1e-12)
            np.testing.assert_allclose(fl.imu.gyro[-1], fast.imu.gyro[-1], atol=1e-15)
        np.testing.assert_array_equal(fl.groundtruth.p, fast.groundtruth.p[::m])


def test_averaging_keeps_the_noise_density_picking_aliases_it(clean):
    dt_log = 1.0 / 50.0
    for mode, expected in ((ImuDecimation.AVERAGE, 1.0), (ImuDecimation.PICK, 2.0)):
        noisy = simulate(_with(log_rate_hz=50.0, decimation=mode))
        exact = simulate(_with(dataclasses.replace(BASE, noise_free=True), log_rate_hz=50.0, decimation=mode))
        white = noisy.imu.accel - exact.imu.accel - noisy.groundtruth.b_a
        ratio = white.std(axis=0) / (noisy.imu.noise.accel_noise_density / np.sqrt(dt_log))
        np.testing.assert_allclose(ratio, expected, rtol=0.05)  # PICK: sqrt(m) = 2


def test_vibration_aliases_after_logging():
    """120 Hz vibration, sampled at 1 kHz, logged at 50 Hz: it shows at |120 - 2*50| = 20 Hz,
    in full when picking, attenuated by the 20-sample boxcar when averaging."""
    amp = 3.0
    vib = (Vibration(freq_hz=120.0, accel_amplitude=(amp, 0.0, 0.0)),)
    cfg = dataclasses.replace(BASE, noise_free=True, imu_rate_hz=1000.0)
    boxcar = abs(np.sin(np.pi * 120.0 * 20 / 1000.0) / (20 * np.sin(np.pi * 120.0 / 1000.0)))
    for mode, gain in ((ImuDecimation.PICK, 1.0), (ImuDecimation.AVERAGE, boxcar)):
        base = simulate(_with(cfg, log_rate_hz=50.0, decimation=mode))
        fl = simulate(_with(cfg, log_rate_hz=50.0, decimation=mode, vibration=vib))
        d = (fl.imu.accel - base.imu.accel)[:-1, 0]
        spec = np.abs(np.fft.rfft(d)) * 2.0 / d.size
        freqs = np.fft.rfftfreq(d.size, 1.0 / 50.0)
        assert freqs[spec.argmax()] == pytest.approx(20.0, abs=0.05)
        assert spec.max() == pytest.approx(amp * gain, rel=0.02)
        np.testing.assert_array_equal(fl.imu.accel[:, 1:], base.imu.accel[:, 1:])
    # Unlogged (1 kHz), the vibration is there in full at its own frequency.
    raw = simulate(_with(cfg, vibration=vib))
    ref = simulate(cfg)
    d = (raw.imu.accel - ref.imu.accel)[:-1, 0]
    spec = np.abs(np.fft.rfft(d)) * 2.0 / d.size
    assert np.fft.rfftfreq(d.size, 1e-3)[spec.argmax()] == pytest.approx(120.0, abs=0.05)
    assert spec.max() == pytest.approx(amp, rel=0.01)


def test_dropouts_remove_the_samples(default):
    fl = simulate(_with(dropouts=((10.0, 2.0), (30.0, 0.5))))
    t = ns_to_s(fl.imu.stamps_ns, default.t0_ns)
    assert not np.any((t >= 10.0) & (t < 12.0)) and not np.any((t >= 30.0) & (t < 30.5))
    assert fl.imu.stamps_ns.size == default.imu.stamps_ns.size - 400 - 100
    assert np.diff(fl.imu.stamps_ns).max() == 2_005_000_000  # 9.995 s -> 12.000 s
    # The ground truth keeps every nominal stamp.
    np.testing.assert_array_equal(fl.groundtruth.stamps_ns, default.groundtruth.stamps_ns)
    np.testing.assert_array_equal(fl.groundtruth.p, default.groundtruth.p)
    assert fl.extra["simulator"]["imu_realities"]["dropouts_s"] == [[10.0, 2.0], [30.0, 0.5]]


def test_clipping_saturates_at_the_range():
    cfg = SimConfig(Scenario.AGGRESSIVE_TURNS, seed=1, noise_free=True)
    free = simulate(cfg)
    g_range, a_range = 5.0, 20.0
    fl = simulate(_with(cfg, gyro_range=g_range, accel_range=a_range))
    assert np.abs(free.imu.gyro).max() > g_range and np.abs(free.imu.accel).max() > a_range
    np.testing.assert_array_equal(fl.imu.gyro, np.clip(free.imu.gyro, -g_range, g_range))
    np.testing.assert_array_equal(fl.imu.accel, np.clip(free.imu.accel, -a_range, a_range))
    assert np.abs(fl.imu.gyro).max() == g_range and np.abs(fl.imu.accel).max() == a_range
    # Clipped before averaging: logged averages stay inside the range.
    avg = simulate(_with(dataclasses.replace(cfg, imu_rate_hz=1000.0), log_rate_hz=50.0, gyro_range=g_range))
    assert np.abs(avg.imu.gyro).max() <= g_range


def test_scale_factor_scales_and_misalignment_rotates(clean):
    s = np.array([1000.0, -2000.0, 500.0])
    fl = simulate(_with(dataclasses.replace(BASE, noise_free=True), accel_errors=AxisErrors(scale_ppm=tuple(s))))
    np.testing.assert_allclose(fl.imu.accel, clean.imu.accel * (1.0 + s * 1e-6), rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(fl.imu.gyro, clean.imu.gyro)
    rot = (0.0, 0.0, 0.1)
    fl = simulate(_with(dataclasses.replace(BASE, noise_free=True), gyro_errors=AxisErrors(misalignment_deg=rot)))
    R = Rotation.from_rotvec(np.radians(rot)).as_matrix()
    np.testing.assert_allclose(fl.imu.gyro, clean.imu.gyro @ R.T, atol=1e-15)
    assert np.abs(fl.imu.gyro - clean.imu.gyro).max() > 1e-5
    # Drawn per flight: the matrices' spread matches the sigmas.
    from vgnav.sim.imu import axis_error_matrix

    rng = np.random.default_rng(0)
    err = AxisErrors(scale_sigma_ppm=1000.0, misalignment_sigma_deg=0.1)
    mats = np.array([axis_error_matrix(err, rng) for _ in range(3000)])
    np.testing.assert_allclose(np.diagonal(mats, axis1=1, axis2=2).std(axis=0), 1e-3, rtol=0.08)
    np.testing.assert_allclose(mats[:, 1, 0].std(), np.radians(0.1), rtol=0.08)


def test_bad_realities_are_refused():
    with pytest.raises(VgnavError, match="log rate"):
        _with(log_rate_hz=70.0)  # 200 Hz / 70 Hz is no whole number
    with pytest.raises(ValueError, match="dropout"):
        ImuRealities(dropouts=((5.0, 0.0),))
    with pytest.raises(ValueError, match="range"):
        ImuRealities(gyro_range=-1.0)
    with pytest.raises(ValueError, match="frequency"):
        Vibration(freq_hz=0.0)


@pytest.mark.parametrize("g", list(GRADES.values()), ids=lambda g: g.name)
def test_grades_simulate_a_flight(g, tmp_path):
    cfg = apply_grade(SimConfig(Scenario.HOVER_THEN_GO, seed=2, duration=30.0), g)
    fl = simulate(cfg)
    assert fl.imu.rate_hz == g.log_rate_hz and fl.imu.noise == g.noise
    assert fl.imu.stamps_ns.size == int(30 * g.log_rate_hz) + 1
    hover = fl.imu.accel[: int(10 * g.log_rate_hz)]
    # Hovering: the accelerometer reads about +g (bias, scale, vibration residue aside).
    assert abs(np.median(hover[:, 2]) - GRAVITY) < 0.1 * GRAVITY
    assert grade(g.name) is g
    write_flight(fl, tmp_path / "f")
    back = read_flight(tmp_path / "f")
    np.testing.assert_array_equal(back.imu.accel, fl.imu.accel)
    assert back.imu.rate_hz == fl.imu.rate_hz
    assert back.extra["simulator"]["imu_realities"]["log_rate_hz"] == g.realities.log_rate_hz


def test_grade_values():
    assert ADIS16448.noise.gyro_noise_density == 1.6968e-4 and ADIS16448.noise.accel_noise_density == 2.0e-3
    assert ADIS16448.noise.gyro_random_walk == 1.9393e-5 and ADIS16448.noise.accel_random_walk == 3.0e-3
    assert MPU6000.realities.accel_range == pytest.approx(16 * GRAVITY)
    assert MPU6000.realities.gyro_range == pytest.approx(np.radians(2000.0))
    assert TACTICAL.noise.gyro_noise_density < ADIS16448.noise.gyro_noise_density
    assert MPU6000.noise.accel_noise_density > ADIS16448.noise.accel_noise_density
    with pytest.raises(KeyError):
        grade("nope")
