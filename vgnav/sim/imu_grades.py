"""IMU grades: noise densities, turn-on biases and the realities of three classes of IMU.

An :class:`ImuGrade` bundles what :class:`~vgnav.sim.simulate.SimConfig` needs for one
kind of sensor (noise written to sensor.yaml, turn-on bias sigmas, internal rate and
the :class:`~vgnav.sim.imu.ImuRealities`). Apply one with :func:`apply_grade`::

    cfg = apply_grade(SimConfig(Scenario.FIGURE8, seed=1), MPU6000)

* :data:`TACTICAL` — a tactical-grade IMU (fibre-optic / high-end MEMS class), on an
  isolated mount, logged at 200 Hz.
* :data:`ADIS16448` — EuRoC's ADIS16448 (the simulator's default noise and turn-on
  biases) with datasheet ranges and calibrated-triad errors, logged at 200 Hz.
* :data:`MPU6000` — a consumer MEMS part hard-mounted on a small multirotor:
  sampled at 1 kHz, logged by the autopilot as 50 Hz averages, with rotor vibration.

Values carry their source in comments; where no datasheet gives one (random walks
of the consumer part, vibration, residual biases after calibration) they are our
assumptions and say so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from vgnav.flight import ImuNoise
from vgnav.sim.imu import AxisErrors, ImuDecimation, ImuRealities, Vibration
from vgnav.sim.truth import GRAVITY

__all__ = ["ADIS16448", "GRADES", "ImuGrade", "MPU6000", "TACTICAL", "apply_grade", "grade"]

_DEG = math.pi / 180.0
_PER_SQRT_HOUR = 1.0 / 60.0  # x / sqrt(h) = x / 60 per sqrt(s)


@dataclass(frozen=True)
class ImuGrade:
    """One IMU class: the noise model, turn-on biases and realities to simulate it with.

    Attributes:
        name: short name (the benchmark's column).
        noise: white-noise densities and bias random walks (written to sensor.yaml).
        accel_turn_on_sigma: per-axis std of the initial accelerometer bias [m/s^2].
        gyro_turn_on_sigma: per-axis std of the initial gyroscope bias [rad/s].
        internal_rate_hz: rate the sensor is simulated at [Hz].
        realities: logging, vibration, scale factor, misalignment, ranges.
        source: where the numbers come from (one line).
    """

    name: str
    noise: ImuNoise
    accel_turn_on_sigma: float
    gyro_turn_on_sigma: float
    internal_rate_hz: float
    realities: ImuRealities
    source: str = ""

    @property
    def log_rate_hz(self) -> float:
        """The rate of the logged IMU [Hz]."""
        return self.internal_rate_hz if self.realities.log_rate_hz is None else self.realities.log_rate_hz


TACTICAL = ImuGrade(
    name="tactical",
    # Tactical-grade class values (e.g. Honeywell HG1700-class: angle random walk
    # ~0.125 deg/sqrt(h), gyro bias instability ~1 deg/h, velocity random walk
    # ~0.03 m/s/sqrt(h), accel bias instability ~0.1 mg); a class, not one datasheet.
    noise=ImuNoise(gyro_noise_density=0.125 * _DEG * _PER_SQRT_HOUR,    # 3.6e-5 rad/s/sqrt(Hz)
                   gyro_random_walk=2.0e-6,                              # rad/s^2/sqrt(Hz)
                   accel_noise_density=0.03 * _PER_SQRT_HOUR,            # 5.0e-4 m/s^2/sqrt(Hz)
                   accel_random_walk=1.0e-4),                            # m/s^3/sqrt(Hz)
    accel_turn_on_sigma=1.0e-3 * GRAVITY,  # 1 mg turn-on repeatability
    gyro_turn_on_sigma=1.0 * _DEG / 3600.0,  # 1 deg/h
    internal_rate_hz=200.0,
    realities=ImuRealities(
        accel_errors=AxisErrors(scale_sigma_ppm=300.0, misalignment_sigma_deg=0.01),
        gyro_errors=AxisErrors(scale_sigma_ppm=150.0, misalignment_sigma_deg=0.01),
        accel_range=50.0 * GRAVITY, gyro_range=1000.0 * _DEG),
    source="tactical-grade class (HG1700-like) values; isolated mount: no vibration",
)

ADIS16448 = ImuGrade(
    name="adis16448",
    # EuRoC's sensor.yaml for the ADIS16448 (Burri et al. 2016), the simulator's defaults.
    noise=ImuNoise(gyro_noise_density=1.6968e-4, gyro_random_walk=1.9393e-5,
                   accel_noise_density=2.0e-3, accel_random_walk=3.0e-3),
    # The simulator's default turn-on biases (flight.ImuNoise users' SimConfig defaults).
    accel_turn_on_sigma=0.05,
    gyro_turn_on_sigma=0.002,
    internal_rate_hz=200.0,  # EuRoC logs the ADIS16448 at 200 Hz
    realities=ImuRealities(
        # ADIS16448 data sheet: +-1000 deg/s, +-18 g; factory-calibrated triads with
        # ~0.05 deg axis-to-axis alignment; sensitivity errors taken as 1000 ppm (1 sigma).
        accel_errors=AxisErrors(scale_sigma_ppm=1000.0, misalignment_sigma_deg=0.05),
        gyro_errors=AxisErrors(scale_sigma_ppm=1000.0, misalignment_sigma_deg=0.05),
        accel_range=18.0 * GRAVITY, gyro_range=1000.0 * _DEG),
    source="EuRoC ADIS16448 densities; ADIS16448 data sheet ranges and alignment",
)

MPU6000 = ImuGrade(
    name="mpu6000",
    # InvenSense MPU-6000/6050 product specification PS-MPU-6000A-00 rev. 3.4:
    # gyro rate noise density 0.005 deg/s/sqrt(Hz) (8.7e-5 rad/s/sqrt(Hz)), accel
    # power spectral density 400 ug/sqrt(Hz) (3.9e-3 m/s^2/sqrt(Hz)). The data sheet gives
    # no bias instability: the random walks are our assumption for the class (about
    # twice EuRoC's inflated ADIS16448 values).
    noise=ImuNoise(gyro_noise_density=0.005 * _DEG,
                   gyro_random_walk=4.0e-5,
                   accel_noise_density=400e-6 * GRAVITY,
                   accel_random_walk=6.0e-3),
    # Residual turn-on biases after the usual autopilot calibration (gyro at rest at
    # boot, accelerometer six-position): our assumption. Uncalibrated, the data sheet
    # allows +-20 deg/s zero-rate output and +-50 mg (x, y) / +-80 mg (z) zero-g output.
    accel_turn_on_sigma=0.1,
    gyro_turn_on_sigma=0.005,
    internal_rate_hz=1000.0,  # sampled at 1 kHz (max accel output data rate)
    realities=ImuRealities(
        log_rate_hz=50.0, decimation=ImuDecimation.AVERAGE,  # the autopilot logs 50 Hz averages
        # Rotor vibration of a small quadrotor, hard-mounted flight controller: our assumption.
        vibration=(Vibration(freq_hz=140.0, accel_amplitude=(2.0, 2.0, 4.0),
                             gyro_amplitude=(0.02, 0.02, 0.01)),
                   Vibration(freq_hz=280.0, accel_amplitude=(0.5, 0.5, 1.0),
                             gyro_amplitude=(0.005, 0.005, 0.003))),
        # Data sheet: sensitivity scale factor tolerance +-3 % (taken as 3 sigma: gyro
        # scale is not calibrated by autopilots); accel after six-position calibration
        # 0.3 % (our assumption); cross-axis sensitivity +-2 % ~ 1.1 deg, as a rotation.
        gyro_errors=AxisErrors(scale_sigma_ppm=10000.0, misalignment_sigma_deg=0.4),
        accel_errors=AxisErrors(scale_sigma_ppm=3000.0, misalignment_sigma_deg=0.2),
        accel_range=16.0 * GRAVITY, gyro_range=2000.0 * _DEG),  # FS_SEL=3, AFS_SEL=3
    source="MPU-6000 product specification rev. 3.4 densities and ranges; vibration and "
           "residual biases assumed",
)

GRADES: dict[str, ImuGrade] = {g.name: g for g in (TACTICAL, ADIS16448, MPU6000)}
"""The grades by name."""


def grade(name: str) -> ImuGrade:
    """The grade called ``name`` (``tactical``, ``adis16448``, ``mpu6000``).

    Raises:
        KeyError: for an unknown name.
    """
    try:
        return GRADES[name]
    except KeyError:
        raise KeyError(f"unknown IMU grade {name!r}; expected one of {', '.join(GRADES)}") from None


def apply_grade(config, imu_grade: ImuGrade):
    """``config`` (a :class:`~vgnav.sim.simulate.SimConfig`) simulated with ``imu_grade``:
    its noise, turn-on biases, internal rate and realities replace the config's."""
    return replace(config, imu_noise=imu_grade.noise, imu_rate_hz=imu_grade.internal_rate_hz,
                   accel_turn_on_sigma=imu_grade.accel_turn_on_sigma,
                   gyro_turn_on_sigma=imu_grade.gyro_turn_on_sigma,
                   imu_realities=imu_grade.realities)
