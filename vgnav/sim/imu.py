"""Simulated IMU: exact specific force and angular rate plus the EuRoC noise model.

Measurement model at sample k (body = IMU frame, FLU):

    gyro_k  = omega_B(t_k) + b_g,k + sigma_g / sqrt(dt) * n_k
    accel_k = f_B(t_k)     + b_a,k + sigma_a / sqrt(dt) * n_k
    b_{k+1} = b_k + rw * sqrt(dt) * n_k,     b_0 ~ N(0, turn_on_sigma^2 I)

with ``sigma`` the continuous-time noise densities and ``rw`` the bias random
walks of :class:`vgnav.flight.ImuNoise` (the values written to sensor.yaml),
``dt`` the sample period and ``n_k`` independent standard normals. The
biases at every sample go into the ground truth.

IMU realities (:class:`ImuRealities`, all off by default; docs/simulator.md) extend
the model on the internal sample grid (rate ``rate_hz``), in this order:

    x_k    = true + sum_j A_j sin(2 pi f_j t_k + phi_j)           vibration
    x_k    = (I + diag(s)) R_mis x_k                               scale factor, misalignment
    x_k    = x_k + b_k + sigma / sqrt(dt) n_k                      bias and white noise (as above)
    x_k    = clip(x_k, -range, +range)                             saturation, per axis
    y_i    = mean(x_k, k in [i m, i m + m))  or  x_{i m}           logging at rate_hz / m
    y_i    removed inside the dropout windows

Each reality that draws (scale factors, misalignments, vibration phases) has its own
random stream (:func:`reality_rng`), so none of them changes the bias and white-noise
draws of the IMU stream, or another reality's draws.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from vgnav.flight import ImuNoise
from vgnav.sim.truth import TruthSample

__all__ = [
    "AxisErrors", "ImuDecimation", "ImuRealities", "ImuSimParams", "ImuSimResult", "LoggedImu",
    "REALITY_STREAM_ACCEL_ERRORS", "REALITY_STREAM_GYRO_ERRORS", "REALITY_STREAM_VIBRATION",
    "Vibration", "axis_error_matrix", "reality_rng", "simulate_imu_logged", "simulate_imu_measurements",
]


@dataclass(frozen=True)
class ImuSimParams:
    """IMU simulation settings.

    Attributes:
        rate_hz: sample rate [Hz].
        noise: continuous-time white noise densities and bias random walks.
        accel_turn_on_sigma: per-axis std of the initial accelerometer bias [m/s^2].
        gyro_turn_on_sigma: per-axis std of the initial gyroscope bias [rad/s].
    """

    rate_hz: float = 200.0
    noise: ImuNoise = ImuNoise()
    accel_turn_on_sigma: float = 0.05
    gyro_turn_on_sigma: float = 0.002

    def __post_init__(self) -> None:
        if not self.rate_hz > 0.0:
            raise ValueError(f"IMU rate must be positive, got {self.rate_hz}")
        values = (self.noise.gyro_noise_density, self.noise.gyro_random_walk,
                  self.noise.accel_noise_density, self.noise.accel_random_walk,
                  self.accel_turn_on_sigma, self.gyro_turn_on_sigma)
        if not all(np.isfinite(v) and v >= 0.0 for v in values):
            raise ValueError("IMU noise parameters must be finite and >= 0")

    @staticmethod
    def perfect(rate_hz: float = 200.0) -> "ImuSimParams":
        """No noise, no biases."""
        return ImuSimParams(rate_hz=rate_hz, noise=ImuNoise.zero(),
                            accel_turn_on_sigma=0.0, gyro_turn_on_sigma=0.0)


@dataclass(frozen=True)
class ImuSimResult:
    """Noisy IMU samples and the biases that went into them (all (N, 3), body frame).

    Attributes:
        gyro: [rad/s]. accel: [m/s^2]. b_g: gyro bias [rad/s]. b_a: accel bias [m/s^2].
    """

    gyro: np.ndarray
    accel: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray


def _random_walk(rng: np.random.Generator, n: int, b0: np.ndarray, step_sigma: float
                 ) -> np.ndarray:
    """(n, 3) bias sequence starting at ``b0`` with N(0, step_sigma^2) increments."""
    steps = rng.standard_normal((n - 1, 3)) * step_sigma
    out = np.empty((n, 3))
    out[0] = b0
    np.cumsum(steps, axis=0, out=out[1:])
    out[1:] += b0
    return out


def simulate_imu_measurements(truth: TruthSample, params: ImuSimParams,
                              rng: np.random.Generator) -> ImuSimResult:
    """Add biases and white noise to the exact IMU signals of ``truth``.

    The draws happen in a fixed order (turn-on biases, gyro white noise, gyro bias
    walk, accel white noise, accel bias walk), so a given generator state always
    gives the same streams. Nothing is drawn for a parameter that is zero.

    Args:
        truth: the true state at the IMU sample times (uniform, period 1 / rate).
        params: noise settings.
        rng: the IMU's own generator.
    """
    n = len(truth)
    b_g, w_g, b_a, w_a = _bias_and_noise(n, params, rng)
    return ImuSimResult(gyro=truth.omega_B + b_g + w_g,
                        accel=truth.specific_force_B + b_a + w_a,
                        b_g=b_g, b_a=b_a)


def _bias_and_noise(n: int, params: ImuSimParams, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(b_g, w_g, b_a, w_a), each (n, 3), drawn in the fixed order of
    :func:`simulate_imu_measurements`."""
    dt = 1.0 / params.rate_hz
    noise = params.noise

    def draw(sigma: float, shape: tuple[int, ...]) -> np.ndarray:
        return rng.standard_normal(shape) * sigma if sigma > 0.0 else np.zeros(shape)

    b_g0 = draw(params.gyro_turn_on_sigma, (3,))
    b_a0 = draw(params.accel_turn_on_sigma, (3,))
    w_g = draw(noise.gyro_noise_density / np.sqrt(dt), (n, 3))
    b_g = (_random_walk(rng, n, b_g0, noise.gyro_random_walk * np.sqrt(dt))
           if noise.gyro_random_walk > 0.0 else np.tile(b_g0, (n, 1)))
    w_a = draw(noise.accel_noise_density / np.sqrt(dt), (n, 3))
    b_a = (_random_walk(rng, n, b_a0, noise.accel_random_walk * np.sqrt(dt))
           if noise.accel_random_walk > 0.0 else np.tile(b_a0, (n, 1)))
    return b_g, w_g, b_a, w_a


# --------------------------------------------------------------------------- realities

REALITY_STREAM_ACCEL_ERRORS = 1
REALITY_STREAM_GYRO_ERRORS = 2
REALITY_STREAM_VIBRATION = 3
"""Indices of the realities' random streams (children of the IMU's; never reuse one)."""


def reality_rng(seed: int, sensor_id: int, stream: int) -> np.random.Generator:
    """The random stream of one IMU reality: a child of the sensor's seed sequence,
    ``SeedSequence([seed, sensor_id], spawn_key=(stream,))`` (independent of the
    sensor's own stream ``SeedSequence([seed, sensor_id])`` and of the other realities)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(sensor_id)],
                                                        spawn_key=(int(stream),)))


class ImuDecimation(enum.Enum):
    """How the internal samples become the logged ones (when ``log_rate_hz`` is set).

    AVERAGE: the mean of the internal samples of each logged interval ``[t_i, t_i + T)``
        (the last one is cut at the flight end) -- the integrated delta angle / delta
        velocity divided by the interval, which is what autopilots log (PX4's
        ``sensor_combined``). Stamped at the interval *start*, the convention of the
        estimator's zero-order hold (sample i is held over ``[t_i, t_i+1)``), so the
        averaging itself adds no lag; PX4 stamps the interval end, one period later.
        A boxcar: it attenuates vibration (by ``|sinc(f T)|``) but does not remove
        what aliases.
    PICK: every m-th internal sample, no anti-alias filter: vibration and the white
        noise of the internal rate alias in full (the white noise per logged sample
        stays ``sigma / sqrt(dt_internal)``, i.e. ``sqrt(m)`` times what the written
        density implies at the logged rate).
    """

    AVERAGE = "average"
    PICK = "pick"


def _vec3(value, name: str) -> tuple[float, float, float]:
    out = tuple(float(v) for v in value)
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be three finite numbers, got {value!r}")
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class Vibration:
    """One sinusoidal vibration component (e.g. a rotor frequency or a harmonic).

    The sensed signals get ``amplitude[i] * sin(2 pi freq_hz t + phi_i)`` on body axis
    i, with phases ``phi`` drawn uniformly in [0, 2 pi) per axis from the vibration
    stream (accel then gyro, component by component). The motion it stands for
    (micrometres, microradians) is left out of the ground truth.

    Attributes:
        freq_hz: frequency [Hz] (rotors: 80-200 Hz; above half the logged rate it aliases).
        accel_amplitude: per body axis [m/s^2]. gyro_amplitude: per body axis [rad/s].
    """

    freq_hz: float = 120.0
    accel_amplitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_amplitude: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.freq_hz) and self.freq_hz > 0.0):
            raise ValueError(f"vibration frequency must be positive [Hz], got {self.freq_hz}")
        for name in ("accel_amplitude", "gyro_amplitude"):
            v = _vec3(getattr(self, name), f"vibration {name}")
            if min(v) < 0.0:
                raise ValueError(f"vibration {name} must be >= 0, got {v}")
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class AxisErrors:
    """Scale-factor and misalignment errors of one sensor triad (accelerometer or gyroscope).

    The sensed vector is ``(I + diag(s)) R x``: ``s`` = ``scale_ppm`` + a per-flight
    draw N(0, ``scale_sigma_ppm``^2) per axis [ppm], ``R`` the rotation whose rotation
    vector is ``misalignment_deg`` + a draw N(0, ``misalignment_sigma_deg``^2) per axis
    [deg] (a small rotation of the triad against the body frame).
    """

    scale_ppm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale_sigma_ppm: float = 0.0
    misalignment_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    misalignment_sigma_deg: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale_ppm", _vec3(self.scale_ppm, "scale_ppm"))
        object.__setattr__(self, "misalignment_deg", _vec3(self.misalignment_deg, "misalignment_deg"))
        for name in ("scale_sigma_ppm", "misalignment_sigma_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if max(abs(v) for v in self.scale_ppm) >= 1e6:
            raise ValueError("scale factor errors must stay under 1e6 ppm")

    @property
    def active(self) -> bool:
        return bool(any(self.scale_ppm) or self.scale_sigma_ppm or any(self.misalignment_deg)
                    or self.misalignment_sigma_deg)


def axis_error_matrix(errors: AxisErrors, rng: np.random.Generator | None) -> np.ndarray:
    """The 3x3 ``(I + diag(s)) R`` of ``errors``; draws (scale, then misalignment, 3 each,
    only for a non-zero sigma) from ``rng``."""
    s = np.asarray(errors.scale_ppm, dtype=float)
    if errors.scale_sigma_ppm > 0.0:
        s = s + rng.standard_normal(3) * errors.scale_sigma_ppm
    mis = np.asarray(errors.misalignment_deg, dtype=float)
    if errors.misalignment_sigma_deg > 0.0:
        mis = mis + rng.standard_normal(3) * errors.misalignment_sigma_deg
    R = Rotation.from_rotvec(np.radians(mis)).as_matrix()
    return (np.eye(3) + np.diag(s * 1e-6)) @ R


@dataclass(frozen=True)
class ImuRealities:
    """What real IMU logs do that the EuRoC model does not (all off by default).

    Attributes:
        log_rate_hz: logged rate [Hz] (what the flight's ``imu0`` holds); the IMU is
            simulated internally at ``SimConfig.imu_rate_hz`` and the logged period
            must be a whole multiple of the internal one (200 -> 50 Hz, 1000 -> 200 Hz).
            None = every internal sample is logged.
        decimation: :class:`ImuDecimation` (AVERAGE, or PICK).
        vibration: sinusoidal components added to the sensed signals.
        dropouts: ((start, duration), ...) [s from the flight start]: logged samples
            with ``start <= t < start + duration`` are removed (the ground truth keeps
            every nominal stamp).
        accel_errors, gyro_errors: scale factor and misalignment per triad.
        accel_range: saturation [m/s^2] per axis (e.g. 16 g = 156.9); None = none.
        gyro_range: saturation [rad/s] per axis (e.g. 2000 deg/s = 34.9); None = none.
    """

    log_rate_hz: float | None = None
    decimation: ImuDecimation = ImuDecimation.AVERAGE
    vibration: tuple[Vibration, ...] = ()
    dropouts: tuple[tuple[float, float], ...] = ()
    accel_errors: AxisErrors = field(default_factory=AxisErrors)
    gyro_errors: AxisErrors = field(default_factory=AxisErrors)
    accel_range: float | None = None
    gyro_range: float | None = None

    def __post_init__(self) -> None:
        if self.log_rate_hz is not None and not (math.isfinite(self.log_rate_hz) and self.log_rate_hz > 0.0):
            raise ValueError(f"IMU log rate must be a positive number of Hz, got {self.log_rate_hz}")
        if not isinstance(self.decimation, ImuDecimation):
            object.__setattr__(self, "decimation", ImuDecimation(self.decimation))
        vib = tuple(self.vibration)
        if not all(isinstance(v, Vibration) for v in vib):
            raise ValueError("vibration must be a tuple of Vibration")
        object.__setattr__(self, "vibration", vib)
        drop = tuple((float(s), float(d)) for s, d in self.dropouts)
        for start, dur in drop:
            if not (math.isfinite(start) and math.isfinite(dur) and start >= 0.0 and dur > 0.0):
                raise ValueError(f"IMU dropout {start}:{dur} must have start >= 0 and duration > 0 [s]")
        object.__setattr__(self, "dropouts", drop)
        for name in ("accel_range", "gyro_range"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"IMU {name} must be positive, got {v}")

    @property
    def active(self) -> bool:
        """True when any reality is on (otherwise the plain EuRoC model runs, unchanged)."""
        return bool(self.log_rate_hz is not None or self.vibration or self.dropouts
                    or self.accel_errors.active or self.gyro_errors.active
                    or self.accel_range is not None or self.gyro_range is not None)

    def decimation_factor(self, internal_rate_hz: float) -> int:
        """m = logged period / internal period (1 without ``log_rate_hz``).

        Raises:
            ValueError: if the logged period [ns] is not a whole multiple of the internal one.
        """
        if self.log_rate_hz is None:
            return 1
        p_int = int(round(1e9 / internal_rate_hz))
        p_log = int(round(1e9 / self.log_rate_hz))
        if p_int <= 0 or p_log < p_int or p_log % p_int:
            raise ValueError(f"IMU log rate {self.log_rate_hz} Hz must divide the internal rate "
                             f"{internal_rate_hz} Hz (periods {p_log} ns vs {p_int} ns)")
        return p_log // p_int

    def describe(self) -> dict:
        """Plain-YAML description (flight.yaml ``simulator.imu_realities``)."""
        def axis(e: AxisErrors) -> dict:
            return {"scale_ppm": list(e.scale_ppm), "scale_sigma_ppm": float(e.scale_sigma_ppm),
                    "misalignment_deg": list(e.misalignment_deg),
                    "misalignment_sigma_deg": float(e.misalignment_sigma_deg)}
        return {
            "log_rate_hz": None if self.log_rate_hz is None else float(self.log_rate_hz),
            "decimation": self.decimation.value,
            "vibration": [{"freq_hz": float(v.freq_hz), "accel_amplitude": list(v.accel_amplitude),
                           "gyro_amplitude": list(v.gyro_amplitude)} for v in self.vibration],
            "dropouts_s": [[float(s), float(d)] for s, d in self.dropouts],
            "accel_errors": axis(self.accel_errors), "gyro_errors": axis(self.gyro_errors),
            "accel_range": None if self.accel_range is None else float(self.accel_range),
            "gyro_range": None if self.gyro_range is None else float(self.gyro_range),
        }


@dataclass(frozen=True)
class LoggedImu:
    """The logged IMU of :func:`simulate_imu_logged`.

    Attributes:
        offsets_ns: (N,) logged stamps [ns from t0] after the dropouts.
        gyro, accel: (N, 3) logged samples.
        nominal_offsets_ns: (M,) every logged stamp before the dropouts (the ground truth's).
        b_g, b_a: (M, 3) the biases at the nominal stamps (decimated like the samples).
        accel_matrix, gyro_matrix: the 3x3 scale-factor x misalignment matrices applied.
    """

    offsets_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    nominal_offsets_ns: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray
    accel_matrix: np.ndarray
    gyro_matrix: np.ndarray


def _vibration_signals(t: np.ndarray, vibration: tuple[Vibration, ...], rng: np.random.Generator | None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(accel, gyro) vibration at times ``t`` [s], phases drawn component by component."""
    acc = np.zeros((t.size, 3))
    gyr = np.zeros((t.size, 3))
    for v in vibration:
        phases = rng.uniform(0.0, 2.0 * np.pi, 6)
        arg = 2.0 * np.pi * v.freq_hz * t[:, None]
        acc += np.asarray(v.accel_amplitude) * np.sin(arg + phases[:3])
        gyr += np.asarray(v.gyro_amplitude) * np.sin(arg + phases[3:])
    return acc, gyr


def _decimate(x: np.ndarray, m: int, mode: ImuDecimation) -> np.ndarray:
    """Logged samples from internal ones: the mean over each block of m (the last block
    may be shorter) or every m-th sample."""
    if m == 1:
        return x
    if mode is ImuDecimation.PICK:
        return x[::m]
    starts = np.arange(0, x.shape[0], m)
    counts = np.diff(np.append(starts, x.shape[0]))
    return np.add.reduceat(x, starts, axis=0) / counts[:, None]


def simulate_imu_logged(truth: TruthSample, offsets_ns: np.ndarray, params: ImuSimParams,
                        realities: ImuRealities, rng: np.random.Generator, *, seed: int,
                        sensor_id: int) -> LoggedImu:
    """The IMU with its realities: internal samples at ``truth`` (rate ``params.rate_hz``),
    then saturation, logging and dropouts (model in the module docstring).

    Args:
        truth: the true state at the internal sample times ``offsets_ns``.
        offsets_ns: (n,) internal stamps [ns from t0], uniform at ``params.rate_hz``.
        params: noise settings (at the internal rate). realities: what to add.
        rng: the IMU's own generator (biases and white noise, as without realities).
        seed, sensor_id: select the realities' own streams (:func:`reality_rng`).
    """
    m = realities.decimation_factor(params.rate_hz)
    n = len(truth)
    t = np.asarray(offsets_ns, dtype=np.int64) / 1e9
    acc_true = truth.specific_force_B
    gyr_true = truth.omega_B
    if realities.vibration:
        vib_a, vib_g = _vibration_signals(t, realities.vibration,
                                          reality_rng(seed, sensor_id, REALITY_STREAM_VIBRATION))
        acc_true = acc_true + vib_a
        gyr_true = gyr_true + vib_g
    M_a = axis_error_matrix(realities.accel_errors, reality_rng(seed, sensor_id, REALITY_STREAM_ACCEL_ERRORS))
    M_g = axis_error_matrix(realities.gyro_errors, reality_rng(seed, sensor_id, REALITY_STREAM_GYRO_ERRORS))
    if realities.accel_errors.active:
        acc_true = acc_true @ M_a.T
    if realities.gyro_errors.active:
        gyr_true = gyr_true @ M_g.T
    b_g, w_g, b_a, w_a = _bias_and_noise(n, params, rng)
    gyro = gyr_true + b_g + w_g
    accel = acc_true + b_a + w_a
    if realities.gyro_range is not None:
        gyro = np.clip(gyro, -realities.gyro_range, realities.gyro_range)
    if realities.accel_range is not None:
        accel = np.clip(accel, -realities.accel_range, realities.accel_range)
    mode = realities.decimation
    gyro, accel = _decimate(gyro, m, mode), _decimate(accel, m, mode)
    b_g, b_a = _decimate(b_g, m, mode), _decimate(b_a, m, mode)
    nominal = np.asarray(offsets_ns, dtype=np.int64)[::m]
    keep = np.ones(nominal.shape, dtype=bool)
    tl = nominal / 1e9
    for start, dur in realities.dropouts:
        keep &= ~((tl >= start - 1e-9) & (tl < start + dur - 1e-9))
    if not keep.any():
        raise ValueError("the IMU dropouts remove every sample")
    return LoggedImu(offsets_ns=nominal[keep], gyro=gyro[keep], accel=accel[keep],
                     nominal_offsets_ns=nominal, b_g=b_g, b_a=b_a, accel_matrix=M_a, gyro_matrix=M_g)
