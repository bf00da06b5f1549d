"""Assemble a simulated :class:`vgnav.flight.Flight` from a scenario and sensor generators.

``simulate(config)`` is pure and in memory: it builds the
:class:`~vgnav.sim.truth.TruthTrajectory` of the scenario, then runs each sensor
generator on it. A generator is any object with ``name``, ``sensor_id`` and
``generate(ctx, rng) -> dict`` returning the :class:`Flight` fields it fills
(``{"fix": FixData}``; a plug-in sensor fills ``{"sensors": {"baro": BaroData}}``
through :class:`PluginGenerator`, which calls the plug-in's own simulator model);
each gets its own generator
``np.random.default_rng(np.random.SeedSequence([seed, sensor_id]))``, so adding
a sensor never changes another's noise. A camera plugs in the same way
(``sensor_id`` :data:`CAMERA_SENSOR_ID`): it samples ``ctx.truth`` at its frame
stamps, returns ``{"cam0": CameraData(...)}`` with planned file names, and the
pixels are rendered when the flight is written, through
``write_flight(..., image_writer=...)``. See docs/simulator.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from vgnav.errors import VgnavError
from vgnav.flight import (
    NS_PER_S, FixData, Flight, GeodeticOrigin, GroundTruth, ImuData, ImuNoise,
)
from vgnav.sensors import PLUGINS
from vgnav.sensors.base import SensorPlugin
from vgnav.sim.imu import (
    REALITY_STREAM_ACCEL_ERRORS, REALITY_STREAM_GYRO_ERRORS, ImuRealities, ImuSimParams, axis_error_matrix,
    reality_rng, simulate_imu_logged, simulate_imu_measurements,
)
from vgnav.sim.scenarios import (
    Scenario, build_truth, default_duration, scenario_landmarks, scenario_origin,
)
from vgnav.sim.sensors import (
    NOMINAL_SIGMA_NOISE_FREE, BaroParams, FixParams, fix_capture_mask, simulate_fix_noise,
)
from vgnav.sim.truth import TruthTrajectory

__all__ = [
    "BARO_SENSOR_ID", "CAMERA_SENSOR_ID", "SATMAP_SENSOR_ID", "DEFAULT_T0_NS", "FIX_SENSOR_ID", "IMU_SENSOR_ID",
    "FixGenerator", "ImuGenerator", "PluginGenerator", "SensorGenerator", "SimConfig",
    "SimContext", "default_sensors", "sensor_rng", "simulate",
]

IMU_SENSOR_ID = 1
BARO_SENSOR_ID = 2  # = vgnav.sensors.baro.SIM_SENSOR_ID (plug-ins own their ids)
FIX_SENSOR_ID = 3
CAMERA_SENSOR_ID = 4
SATMAP_SENSOR_ID = 5
"""Fixed per-sensor ids that select each sensor's random stream (never reuse one)."""

DEFAULT_T0_NS = 1_700_000_000 * NS_PER_S
"""Epoch of the first IMU sample [ns] (2023-11-14T22:13:20Z)."""


@dataclass(frozen=True)
class SimConfig:
    """What to simulate.

    Attributes:
        scenario: which flight.
        seed: non-negative integer; same seed and config => identical flight.
        duration: flight length [s]; None = the scenario default (landing 160 s,
            survey 360 s).
        imu_noise: IMU noise densities / random walks (written to sensor.yaml).
        imu_rate_hz: IMU rate [Hz] (ground truth is written at the IMU stamps); with
            ``imu_realities.log_rate_hz`` the internal simulation rate.
        accel_turn_on_sigma: per-axis std of the initial accel bias [m/s^2].
        gyro_turn_on_sigma: per-axis std of the initial gyro bias [rad/s].
        baro: barometer model. fix: absolute-fix model.
        noise_free: perfect sensors (no IMU noise/bias, exact baro and fixes with a
            nominal sigma of 0.01 m, no outliers); delays and outages still apply.
        t0_ns: stamp of the first IMU sample [ns].
        name: flight name (default ``sim_<scenario>_seed<seed>``).
        origin: geodetic origin of the world frame (default: the scenario's; a
            user map for the survey camera moves it into the map).
        imu_realities: logging rate and decimation, vibration, dropouts, scale factor,
            misalignment, saturation (:class:`~vgnav.sim.imu.ImuRealities`; default all
            off: the plain model, bit for bit). ``noise_free`` removes noise and biases
            only; the realities stay as configured.

    Raises:
        VgnavError: on an invalid value.
    """

    scenario: Scenario
    seed: int = 0
    duration: float | None = None
    imu_noise: ImuNoise = ImuNoise()
    imu_rate_hz: float = 200.0
    accel_turn_on_sigma: float = 0.05
    gyro_turn_on_sigma: float = 0.002
    baro: BaroParams = BaroParams()
    fix: FixParams = FixParams()
    noise_free: bool = False
    t0_ns: int = DEFAULT_T0_NS
    name: str | None = None
    origin: GeodeticOrigin | None = None
    imu_realities: ImuRealities = ImuRealities()

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, Scenario):
            raise VgnavError(f"unknown scenario {self.scenario!r}; expected one of "
                             f"{', '.join(s.value for s in Scenario)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise VgnavError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration >= 1.0):
            raise VgnavError(f"duration must be at least 1 s, got {self.duration}")
        if not (math.isfinite(self.imu_rate_hz) and self.imu_rate_hz > 0.0):
            raise VgnavError(f"IMU rate must be a positive number of Hz, got {self.imu_rate_hz}")
        try:
            self.imu_params()
        except ValueError as exc:
            raise VgnavError(str(exc)) from None
        if not isinstance(self.imu_realities, ImuRealities):
            raise VgnavError(f"imu_realities must be an ImuRealities, got {self.imu_realities!r}")
        try:
            self.imu_realities.decimation_factor(self.imu_rate_hz)
        except ValueError as exc:
            raise VgnavError(str(exc)) from None

    @property
    def duration_s(self) -> float:
        """The flight length [s] (scenario default resolved)."""
        return default_duration(self.scenario) if self.duration is None else float(self.duration)

    @property
    def flight_name(self) -> str:
        """The flight's name."""
        return self.name or f"sim_{self.scenario.value}_seed{self.seed}"

    def imu_params(self) -> ImuSimParams:
        """The IMU model actually simulated (perfect when ``noise_free``)."""
        if self.noise_free:
            return ImuSimParams.perfect(self.imu_rate_hz)
        return ImuSimParams(rate_hz=self.imu_rate_hz, noise=self.imu_noise,
                            accel_turn_on_sigma=self.accel_turn_on_sigma,
                            gyro_turn_on_sigma=self.gyro_turn_on_sigma)


def sensor_rng(seed: int, sensor_id: int) -> np.random.Generator:
    """The random generator of one sensor: ``default_rng(SeedSequence([seed, sensor_id]))``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(sensor_id)]))


@dataclass(frozen=True)
class SimContext:
    """What every sensor generator sees.

    Attributes:
        config: the simulation config.
        truth: the ground-truth trajectory (time = seconds since ``t0_ns``).
        origin: geodetic origin of the world frame.
        t0_ns: stamp of t = 0 [ns].
        duration_s: flight length [s].
    """

    config: SimConfig
    truth: TruthTrajectory
    origin: GeodeticOrigin
    t0_ns: int
    duration_s: float

    def uniform_offsets_ns(self, rate_hz: float) -> np.ndarray:
        """Sample offsets [ns from t0] at ``rate_hz``: k * period for 0 <= k * period <= duration.

        The period is ``round(1e9 / rate_hz)`` ns, so every stamp is an exact multiple of it.
        """
        period = int(round(NS_PER_S / rate_hz))
        if period <= 0:
            raise VgnavError(f"rate {rate_hz} Hz is too high (period under 1 ns)")
        n = int(round(self.duration_s * NS_PER_S)) // period + 1
        return np.arange(n, dtype=np.int64) * np.int64(period)


class SensorGenerator(Protocol):
    """A simulated sensor: fills some :class:`Flight` fields from the truth."""

    name: str
    sensor_id: int

    def generate(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        """Return ``{flight_field: value}`` for the fields this sensor provides."""
        ...


@dataclass(frozen=True)
class ImuGenerator:
    """The IMU (body = IMU frame) and the ground truth at the IMU stamps (with the true biases)."""

    name: str = "imu"
    sensor_id: int = IMU_SENSOR_ID

    def generate(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        params = ctx.config.imu_params()
        if ctx.config.imu_realities.active:
            return self._generate_realities(ctx, params, rng)
        offsets = ctx.uniform_offsets_ns(params.rate_hz)
        truth = ctx.truth.sample(offsets / NS_PER_S)
        meas = simulate_imu_measurements(truth, params, rng)
        stamps = offsets + np.int64(ctx.t0_ns)
        imu = ImuData(stamps_ns=stamps, gyro=meas.gyro, accel=meas.accel,
                      rate_hz=float(params.rate_hz), noise=params.noise)
        gt = GroundTruth(stamps_ns=stamps.copy(), p=truth.p_W, q_wxyz=truth.q_wxyz,
                         v=truth.v_W, b_w=meas.b_g, b_a=meas.b_a)
        return {"imu": imu, "groundtruth": gt}

    def _generate_realities(self, ctx: SimContext, params: ImuSimParams, rng: np.random.Generator
                            ) -> dict[str, Any]:
        """The IMU with :class:`~vgnav.sim.imu.ImuRealities`: simulated at ``params.rate_hz``,
        logged at the realities' rate; ground truth at every nominal logged stamp."""
        real = ctx.config.imu_realities
        offsets = ctx.uniform_offsets_ns(params.rate_hz)
        logged = simulate_imu_logged(ctx.truth.sample(offsets / NS_PER_S), offsets, params, real, rng,
                                     seed=int(ctx.config.seed), sensor_id=self.sensor_id)
        rate = params.rate_hz if real.log_rate_hz is None else real.log_rate_hz
        t0 = np.int64(ctx.t0_ns)
        imu = ImuData(stamps_ns=logged.offsets_ns + t0, gyro=logged.gyro, accel=logged.accel,
                      rate_hz=float(rate), noise=params.noise)
        truth = ctx.truth.sample(logged.nominal_offsets_ns / NS_PER_S)
        gt = GroundTruth(stamps_ns=logged.nominal_offsets_ns + t0, p=truth.p_W, q_wxyz=truth.q_wxyz,
                         v=truth.v_W, b_w=logged.b_g, b_a=logged.b_a)
        return {"imu": imu, "groundtruth": gt}


@dataclass(frozen=True)
class PluginGenerator:
    """The simulator model of a sensor plug-in (:mod:`vgnav.sensors`): fills ``Flight.sensors[name]``."""

    plugin: SensorPlugin

    @property
    def name(self) -> str:
        return self.plugin.name

    @property
    def sensor_id(self) -> int:
        return int(self.plugin.sim_sensor_id)

    def generate(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        return {"sensors": {self.plugin.name: self.plugin.simulate(ctx, rng)}}


@dataclass(frozen=True)
class FixGenerator:
    """Delayed absolute position fixes with optional outliers and outages."""

    name: str = "fix"
    sensor_id: int = FIX_SENSOR_ID

    def generate(self, ctx: SimContext, rng: np.random.Generator) -> dict[str, Any]:
        params = ctx.config.fix
        offsets = ctx.uniform_offsets_ns(params.rate_hz)
        n = offsets.shape[0]
        keep = fix_capture_mask(offsets, ctx.duration_s, params)
        p_true = ctx.truth.sample(offsets[keep] / NS_PER_S).p_W
        if ctx.config.noise_free:
            pos = p_true
            sigma = np.full(pos.shape, NOMINAL_SIGMA_NOISE_FREE)
        else:
            err, _ = simulate_fix_noise(n, params, rng)
            pos = p_true + err[keep]
            sigma = np.tile([params.sigma_h, params.sigma_h, params.sigma_v], (pos.shape[0], 1))
        stamps = offsets[keep] + np.int64(ctx.t0_ns)
        delay_ns = np.int64(int(round(params.delay_s * NS_PER_S)))
        return {"fix": FixData(stamps_ns=stamps, arrival_ns=stamps + delay_ns,
                               position=pos, sigma=sigma.astype(float))}


def default_sensors() -> tuple[SensorGenerator, ...]:
    """IMU (+ ground truth), every plug-in sensor simulated by default (barometer, ...) and fixes.

    A camera generator would be appended here."""
    plugs = tuple(PluginGenerator(p) for p in PLUGINS
                  if p.simulate is not None and p.sim_sensor_id is not None and p.simulate_by_default)
    return (ImuGenerator(), *plugs, FixGenerator())


def _describe(config: SimConfig) -> dict[str, Any]:
    """The ``simulator`` block of flight.yaml (plain YAML types only)."""
    fix = config.fix
    return {
        "scenario": config.scenario.value,
        "seed": int(config.seed),
        "duration_s": float(config.duration_s),
        "noise_free": bool(config.noise_free),
        "fix_rate_hz": float(fix.rate_hz),
        "fix_delay_s": float(fix.delay_s),
        "fix_outlier_rate": 0.0 if config.noise_free else float(fix.outlier_rate),
        "fix_outages_s": [[float(s), float(d)] for s, d in fix.outages],
        **({"imu_realities": _describe_realities(config)} if config.imu_realities.active else {}),
    }


def _describe_realities(config: SimConfig) -> dict[str, Any]:
    """The realities' settings and the per-flight scale-factor x misalignment matrices drawn."""
    real = config.imu_realities
    out = real.describe()
    for name, errors, stream in (("accel_matrix", real.accel_errors, REALITY_STREAM_ACCEL_ERRORS),
                                 ("gyro_matrix", real.gyro_errors, REALITY_STREAM_GYRO_ERRORS)):
        if errors.active:
            M = axis_error_matrix(errors, reality_rng(config.seed, IMU_SENSOR_ID, stream))
            out[name] = [[float(x) for x in row] for row in M]
    return out


def simulate(config: SimConfig, sensors: Sequence[SensorGenerator] | None = None,
             progress: Callable[[int, int], None] | None = None) -> Flight:
    """Simulate a whole flight in memory.

    Args:
        config: what to simulate.
        sensors: sensor generators (default :func:`default_sensors`); one must
            provide ``imu``.
        progress: optional callback ``(steps_done, steps_total)`` called after the
            truth and after each sensor (``steps_total = 1 + len(sensors)``).

    Returns:
        The flight: IMU, ground truth, baro, fixes, origin, landmarks (landing) and
        ``extra = {"simulator": {...}}`` describing the run.

    Raises:
        VgnavError: if two sensors fill the same field, or no sensor gives the IMU.
    """
    gens = tuple(default_sensors() if sensors is None else sensors)
    ids = [g.sensor_id for g in gens]
    if len(set(ids)) != len(ids):
        raise VgnavError(f"sensor ids must be unique, got {ids}")
    total = 1 + len(gens)
    duration = config.duration_s
    truth = build_truth(config.scenario, duration)
    origin = config.origin if config.origin is not None else scenario_origin(config.scenario)
    ctx = SimContext(config=config, truth=truth, origin=origin,
                     t0_ns=int(config.t0_ns), duration_s=duration)
    if progress is not None:
        progress(1, total)
    fields: dict[str, Any] = {}
    plugin_data: dict[str, Any] = {}
    for i, gen in enumerate(gens):
        produced = dict(gen.generate(ctx, sensor_rng(config.seed, gen.sensor_id)))
        made = dict(produced.pop("sensors", {}))
        clash = (set(produced) & set(fields)) | (set(made) & set(plugin_data))
        if clash:
            raise VgnavError(f"sensor {gen.name!r} fills {sorted(clash)} already filled")
        fields.update(produced)
        plugin_data.update(made)
        if progress is not None:
            progress(2 + i, total)
    if "imu" not in fields:
        raise VgnavError("no sensor generator produced the IMU")
    described = _describe(config)
    for gen in gens:
        if hasattr(gen, "describe"):
            described[gen.name] = gen.describe()
    return Flight(name=config.flight_name, origin=ctx.origin,
                  landmarks=scenario_landmarks(config.scenario),
                  extra={"simulator": described}, sensors=plugin_data, **fields)

