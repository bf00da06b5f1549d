"""In-memory form of a flight directory (EuRoC/ASL layout, extended).

These frozen dataclasses are what :mod:`vgnav.io.flight_reader` returns and
:mod:`vgnav.io.flight_writer` writes; the simulator builds them too. Arrays are
numpy; stamps are int64 nanoseconds exactly as on disk. Frames: world ENU about
``Flight.origin``; body = the IMU frame unless ``ImuData.body_T_sensor`` says
otherwise; camera = OpenCV (x right, y down, z forward).
See docs/flight-format.md for the on-disk form.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

NS_PER_S = 1_000_000_000


def ns_to_s(stamps_ns: np.ndarray, t0_ns: int = 0) -> np.ndarray:
    """Nanosecond stamps to float seconds relative to ``t0_ns`` (keeps precision)."""
    return (np.asarray(stamps_ns, dtype=np.int64) - np.int64(t0_ns)).astype(float) / NS_PER_S


def s_to_ns(t_s: np.ndarray, t0_ns: int = 0) -> np.ndarray:
    """Float seconds relative to ``t0_ns`` to int64 nanoseconds (rounded)."""
    return np.round(np.asarray(t_s, dtype=float) * NS_PER_S).astype(np.int64) + np.int64(t0_ns)


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of the ENU world frame: WGS84 latitude/longitude [deg], ellipsoidal height [m]."""

    lat: float
    lon: float
    alt: float


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise (EuRoC sensor.yaml keys).

    Attributes:
        gyro_noise_density: gyroscope white noise [rad/s/sqrt(Hz)].
        gyro_random_walk: gyroscope bias diffusion [rad/s^2/sqrt(Hz)].
        accel_noise_density: accelerometer white noise [m/s^2/sqrt(Hz)].
        accel_random_walk: accelerometer bias diffusion [m/s^3/sqrt(Hz)].
    """

    gyro_noise_density: float = 1.6968e-4
    gyro_random_walk: float = 1.9393e-5
    accel_noise_density: float = 2.0e-3
    accel_random_walk: float = 3.0e-3

    @staticmethod
    def zero() -> "ImuNoise":
        """Perfect sensor (used by ``--noise-free``)."""
        return ImuNoise(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ImuData:
    """IMU samples in the sensor frame S.

    Attributes:
        stamps_ns: (N,) int64 sample times [ns], strictly increasing.
        gyro: (N, 3) angular rate of S w.r.t. the world, in S [rad/s].
        accel: (N, 3) specific force in S [m/s^2] (reads +g on the up axis at rest).
        rate_hz: nominal sample rate [Hz].
        noise: continuous-time noise parameters.
        body_T_sensor: (4, 4) pose of S in the body frame (identity: body = IMU).
    """

    stamps_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    rate_hz: float
    noise: ImuNoise = field(default_factory=ImuNoise)
    body_T_sensor: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass(frozen=True)
class CameraInfo:
    """Pinhole + radtan camera (EuRoC cam0/sensor.yaml).

    Attributes:
        resolution: (width, height) [px].
        intrinsics: (fu, fv, cu, cv) [px].
        distortion: (k1, k2, p1, p2) radtan coefficients.
        rate_hz: frame rate [Hz].
        body_T_cam: (4, 4) pose of the camera (OpenCV axes) in the body frame.
    """

    resolution: tuple[int, int]
    intrinsics: tuple[float, float, float, float]
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    rate_hz: float = 30.0
    body_T_cam: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass(frozen=True)
class CameraData:
    """Camera frames: stamps and image paths (images stay on disk).

    Attributes:
        stamps_ns: (N,) int64 capture times [ns].
        filenames: image file names relative to ``image_dir``.
        image_dir: folder holding the images (``mav0/cam0/data``).
        info: calibration.
    """

    stamps_ns: np.ndarray
    filenames: tuple[str, ...]
    image_dir: Path
    info: CameraInfo

    def image_path(self, i: int) -> Path:
        """Path of frame ``i``."""
        return self.image_dir / self.filenames[i]


@dataclass(frozen=True)
class FixData:
    """Absolute position fixes in the world ENU frame.

    Attributes:
        stamps_ns: (N,) int64 capture times [ns] (non-decreasing).
        arrival_ns: (N,) int64 times the estimator may first use each fix [ns], >= capture.
        position: (N, 3) body position in world ENU [m].
        sigma: (N, 3) per-axis standard deviations [m], > 0.
    """

    stamps_ns: np.ndarray
    arrival_ns: np.ndarray
    position: np.ndarray
    sigma: np.ndarray


@dataclass(frozen=True)
class GroundTruth:
    """EuRoC ``state_groundtruth_estimate0``: body state in the world frame.

    Attributes:
        stamps_ns: (N,) int64 [ns].
        p: (N, 3) position [m]. q_wxyz: (N, 4) world_R_body, scalar first.
        v: (N, 3) world velocity [m/s]. b_w: (N, 3) gyro bias [rad/s]. b_a: (N, 3) accel bias [m/s^2].
    """

    stamps_ns: np.ndarray
    p: np.ndarray
    q_wxyz: np.ndarray
    v: np.ndarray
    b_w: np.ndarray
    b_a: np.ndarray


@dataclass(frozen=True)
class Landmarks:
    """Known ground landmarks (``landmarks.csv``): names and WGS84 lat/lon [deg], ellipsoidal alt [m]."""

    names: tuple[str, ...]
    lla: np.ndarray


@dataclass(frozen=True)
class Flight:
    """A whole flight. Every sensor is optional except the IMU.

    Attributes:
        name: flight name (``flight.yaml``; the directory name when absent).
        imu: IMU samples.
        origin: geodetic origin of the world frame (None for plain EuRoC data).
        cam0, fix, groundtruth, landmarks: optional sensors / tables.
        sensors: data of the plug-in sensors (:mod:`vgnav.sensors`), by plug-in name
            (e.g. ``{"baro": BaroData}``); a sensor absent from the flight has no entry.
        path: the directory it was read from (None when built in memory).
        extra: further ``flight.yaml`` keys, kept verbatim (e.g. ``map``).
    """

    name: str
    imu: ImuData
    origin: GeodeticOrigin | None = None
    cam0: CameraData | None = None
    fix: FixData | None = None
    groundtruth: GroundTruth | None = None
    landmarks: Landmarks | None = None
    path: Path | None = None
    extra: dict = field(default_factory=dict)
    sensors: Mapping[str, Any] = field(default_factory=dict)

    def sensor(self, name: str) -> Any:
        """The data of plug-in sensor ``name``, or None when the flight has none."""
        return self.sensors.get(name)

    @property
    def t0_ns(self) -> int:
        """First IMU stamp: the epoch of the estimator's float-seconds clock."""
        return int(self.imu.stamps_ns[0])
