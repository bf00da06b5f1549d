"""The magnetometer as a sensor plug-in: data, file format, measurement, factor, hard-iron state, simulator.

Units and frames: the field is in microtesla [uT] everywhere (files, measurements,
states); samples are in the BODY frame (FLU, the IMU frame); the Earth field is in
world ENU. The Earth field comes from the World Magnetic Model (:mod:`vgnav.sensors.wmm`)
at the flight's geodetic origin and date (the first IMU stamp, UNIX time).

Model: the sensor reads the Earth field rotated into the body, plus a constant
hard-iron offset in body axes (magnetised parts of the airframe), plus white noise.
The offset is a nuisance state, :data:`MAG_BIAS` (key letter ``m``, 3-D, uT), carried
by every estimator state while magnetometer measurements are in the stream:

    z = R_wb^T f_world + m_i + noise,      m_j - m_i ~ N(0, rw^2 dt I3)

Soft iron (a scale/skew of the field) is not modelled.

A *disturbed* sample (|z - hard_iron calibration| more than ``disturbance_threshold``,
15 %, away from the model's strength: a motor current, steel nearby) is kept but its
sigma is multiplied by ``disturbed_sigma_factor`` (10, i.e. 1/100 of the weight); the
count is reported with :func:`warnings.warn` (:func:`disturbed_mask` says which).

Limits: a sample is applied at the nearest keyframe (``Attach.NEAREST_KEYFRAME``, at most
half a keyframe period, 0.1 s at 5 Hz, from its capture): turning at w rad/s adds about
|f_horizontal| w dt to its residual; samples before and after a keyframe cancel in the mean,
but sigma does not include it. With an unknown hard iron the heading needs the body to turn
(at one fixed attitude offset and heading cannot be told apart); a stationary hover gives none.

Files: ``mav0/mag0/data.csv`` with header
``#timestamp [ns],m_x [uT],m_y [uT],m_z [uT]`` (body FLU) and an optional
``sensor.yaml`` (``sensor_type: magnetometer``, ``rate_hz``, ``noise_std`` [uT]).

Simulating it: the magnetometer is not in ``default_sensors()`` (``simulate_by_default``
is False, so existing simulated flights do not change). Ask for it with
``simulate(config, sensors=(*default_sensors(), mag_generator(MagSimParams(...))))``, or
``PluginGenerator(plugin("mag"))`` for the default :class:`MagSimParams`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.flight import GeodeticOrigin, ns_to_s
from vgnav.io.csvio import Column, Kind, read_table, write_table
from vgnav.io.sensor_yaml import choice, load_yaml, number, yaml_float
from vgnav.sensors.base import (Attach, SensorPlugin, SensorSummary, StateBlock, StateKeys, StreamContext,
                                ValueType)
from vgnav.validate import check_shape, check_time, finite_vector, same_length

NAME = "mag"
FOLDER = "mag0"

#: Columns of ``mag0/data.csv`` (body FLU, microtesla).
COLUMNS = (Column("timestamp [ns]", Kind.STAMP), Column("m_x [uT]"), Column("m_y [uT]"), Column("m_z [uT]"))
HEADER = "#" + ",".join(c.name for c in COLUMNS)

#: Largest believable field magnitude [uT]: the Earth's is 22-67 uT; 1000 uT (10 gauss)
#: means a unit error (nT or gauss written as uT) or a broken sensor.
MAX_FIELD_UT = 1000.0
#: Largest believable white-noise std in sensor.yaml [uT] (twice the Earth field: useless).
MAX_NOISE_UT = 100.0

#: Hard-iron offset [uT, body axes]: prior N(0, 50^2) per axis (a generous uncalibrated
#: offset, the size of the Earth field), random walk 0.05 uT/sqrt(s) (it drifts slowly
#: with temperature and currents), relinearised when it moves 0.2 uT (~0.5 deg of heading).
MAG_BIAS = StateBlock(letter="m", dim=3, value_type=ValueType.VECTOR, prior_mean=(0.0, 0.0, 0.0),
                      prior_sigma=50.0, random_walk=0.05, relinearize_threshold=0.2,
                      description="magnetometer hard-iron offset [uT, body FLU] (measured minus rotated Earth field)")


@dataclass(frozen=True)
class MagData:
    """Magnetometer samples.

    Attributes:
        stamps_ns: (N,) int64 [ns].
        field_body: (N, 3) measured field in the body frame (FLU) [uT].
        rate_hz: nominal rate [Hz] (from sensor.yaml, if given).
        sigma: white-noise std per axis [uT] (from sensor.yaml, if given).
        origin: where the flight is, for the Earth-field model: the reader takes it from
            the flight's ``flight.yaml``, the simulator from its context; None: unknown
            (the stream then skips the magnetometer, with a warning).
    """

    stamps_ns: np.ndarray
    field_body: np.ndarray
    rate_hz: float | None = None
    sigma: float | None = None
    origin: GeodeticOrigin | None = None


@dataclass(frozen=True)
class MagField:
    """One magnetometer sample as a measurement.

    Attributes:
        t: capture time [s].
        field_body: (3,) measured field, body FLU [uT] (hard iron included: estimated).
        sigma: white-noise std per axis [uT] (already inflated for a disturbed sample).
        world_field: (3,) the model's Earth field, world ENU [uT].
        arrival: availability time [s] (None: at capture).
    """

    t: float
    field_body: np.ndarray
    sigma: float
    world_field: np.ndarray
    arrival: float | None = None

    blocks: ClassVar[tuple[StateBlock, ...]] = (MAG_BIAS,)
    attach: ClassVar[Attach] = Attach.NEAREST_KEYFRAME

    def __post_init__(self) -> None:
        check_time(self.t, self.arrival)
        object.__setattr__(self, "field_body", finite_vector(self.field_body, 3, "mag field_body"))
        object.__setattr__(self, "world_field", finite_vector(self.world_field, 3, "mag world_field"))
        if not (np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError("mag sigma must be finite and > 0")

    def factor(self, keys: StateKeys) -> Any:
        """:func:`mag_factor` on the state with ``keys``."""
        return mag_factor(keys, self)

    def heading_hint(self, world_R_level: np.ndarray) -> float | None:
        """The start-up's heading hint: :func:`tilt_compensated_yaw` of this sample (hard iron
        taken as zero; the start keeps the yaw sigma of an unknown heading)."""
        return tilt_compensated_yaw(world_R_level, self.field_body, self.world_field)


def tilt_compensated_yaw(world_R_level: np.ndarray, field_body: np.ndarray,
                         world_field: np.ndarray) -> float | None:
    """Yaw [rad] (world ENU, from east counter-clockwise) that turns the measured field onto
    the model field about world up.

    ``world_R_level`` is the body attitude with the right roll and pitch and yaw 0: it takes
    the body-frame field into a levelled frame, whose horizontal direction differs from the
    model's horizontal field (declination included) by the yaw. None when either horizontal
    field is too weak to give a direction (< 1 uT, e.g. near a magnetic pole).
    """
    f_level = np.asarray(world_R_level, float) @ np.asarray(field_body, float)
    f_w = np.asarray(world_field, float)
    if np.hypot(f_level[0], f_level[1]) < 1.0 or np.hypot(f_w[0], f_w[1]) < 1.0:
        return None
    return float(np.angle(np.exp(1j * (math.atan2(f_w[1], f_w[0]) - math.atan2(f_level[1], f_level[0])))))


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x: skew(v) @ w == cross(v, w)."""
    x, y, z = np.asarray(v, float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def mag_field_residual(world_R_body: np.ndarray, bias: np.ndarray, field_world: np.ndarray,
                       measured: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r = R^T f_world + b - z [uT] and its Jacobians.

    With the Pose3 right perturbation ``R Exp(w)``: ``(R Exp(w))^T f = Exp(-w) R^T f
    ~ R^T f - w x R^T f = R^T f + [R^T f]x w``, so ``dr/dw = skew(R^T f)``; the
    translation does not enter; ``dr/db = I``.

    Returns:
        ``(r (3,), H_pose (3, 6) w.r.t. the Pose3 tangent [rot, trans], H_bias (3, 3))``.
    """
    R = np.asarray(world_R_body, float)
    f_b = R.T @ np.asarray(field_world, float)
    r = f_b + np.asarray(bias, float) - np.asarray(measured, float)
    H_pose = np.zeros((3, 6))
    H_pose[:, :3] = skew(f_b)
    return r, H_pose, np.eye(3)


def mag_factor(keys: StateKeys, m: MagField) -> Any:
    """Custom factor for :func:`mag_field_residual` on the pose and the hard-iron block."""
    import gtsam

    f_w, z = np.array(m.world_field), np.array(m.field_body)

    def error(this: Any, values: Any, H: list | None) -> np.ndarray:
        kp, kb = this.keys()
        r, Hp, Hb = mag_field_residual(values.atPose3(kp).rotation().matrix(), values.atVector(kb), f_w, z)
        if H is not None:
            H[0] = Hp
            H[1] = Hb
        return r

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, float(m.sigma)),
                              [keys.pose, keys.block(MAG_BIAS)], error)


# ------------------------------------------------------------------ files

def read_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``mag0/data.csv``: ``(stamps_ns (N,) int64, field_body (N, 3) [uT] body FLU)``;
    stamps strictly increasing, every |field| at most :data:`MAX_FIELD_UT`."""
    t = read_table(path, COLUMNS)
    m = t.values[:, 0:3].copy()
    norm = np.linalg.norm(m, axis=1)
    bad = np.flatnonzero(norm > MAX_FIELD_UT)
    if bad.size:
        i = int(bad[0])
        col = COLUMNS[1 + int(np.argmax(np.abs(m[i])))].name
        raise FormatError(path, f"field magnitude {norm[i]:.6g} uT is above {MAX_FIELD_UT:g} uT "
                                "(the Earth's is 22-67 uT: values in nT or gauss?)",
                          line=int(t.lines[i]), field=col)
    return t.stamps[:, 0].copy(), m


def read_yaml(path: str | Path) -> tuple[float | None, float | None]:
    """Our optional ``mag0/sensor.yaml``: returns ``(rate_hz, noise_std [uT])`` (each may be absent)."""
    doc = load_yaml(path)
    choice(doc, "sensor_type", ("magnetometer",), required=False)
    rate = number(doc, "rate_hz", required=False, positive=True)
    sigma = number(doc, "noise_std", required=False, positive=True)
    if sigma is not None and sigma > MAX_NOISE_UT:
        raise doc.error("noise_std", f"{sigma!r} uT is above {MAX_NOISE_UT:g} uT (twice the Earth field: "
                                     "a unit error, nT written as uT?)")
    return rate, sigma


def yaml_text(rate_hz: float | None, noise_std: float | None) -> str:
    """Our ``mag0/sensor.yaml`` text (absent values are left out)."""
    lines = ["# Magnetometer (body FLU, microtesla), written by vgnav", "sensor_type: magnetometer"]
    if rate_hz is not None:
        lines.append(f"rate_hz: {yaml_float(rate_hz)}")
    if noise_std is not None:
        lines.append(f"noise_std: {yaml_float(noise_std)}   # white noise std per axis [uT]")
    return "\n".join(lines) + "\n"


def _flight_origin(sensor_dir: Path) -> GeodeticOrigin | None:
    """The origin in ``flight.yaml`` of the flight holding ``mav0/mag0`` (None without one)."""
    from vgnav.io.sensor_yaml import read_flight_yaml

    fy = sensor_dir.parent.parent / "flight.yaml"
    return read_flight_yaml(fy)[1] if fy.is_file() else None


def read(sensor_dir: str | Path) -> MagData:
    """``mav0/mag0``: data.csv, the optional sensor.yaml, and the flight's origin (flight.yaml)."""
    d = Path(sensor_dir)
    stamps, m = read_csv(d / "data.csv")
    rate = sigma = None
    if (d / "sensor.yaml").exists():
        rate, sigma = read_yaml(d / "sensor.yaml")
    return MagData(stamps_ns=stamps, field_body=m, rate_hz=rate, sigma=sigma, origin=_flight_origin(d))


def write(sensor_dir: Path, mag: MagData) -> None:
    """Write ``mag`` into the (new) folder ``sensor_dir`` (the origin lives in flight.yaml)."""
    s = check_shape("mag.stamps_ns", mag.stamps_ns, (None,))
    m = check_shape("mag.field_body", mag.field_body, (None, 3))
    same_length("mag", s, m)
    d = Path(sensor_dir)
    d.mkdir(parents=True)
    write_table(d / "data.csv", HEADER, [(Kind.STAMP, s)] + [(Kind.FLOAT, m[:, k]) for k in range(3)])
    if mag.sigma is not None or mag.rate_hz is not None:
        (d / "sensor.yaml").write_text(yaml_text(mag.rate_hz, mag.sigma), encoding="utf-8")


def summary(mag: MagData) -> SensorSummary:
    """What ``vgnav info`` shows."""
    return SensorSummary(stamps_ns=mag.stamps_ns, rate_hz=mag.rate_hz)


# ------------------------------------------------------------------ measurements

@dataclass(frozen=True)
class MagOptions:
    """How magnetometer data become measurements.

    Attributes:
        use: feed the magnetometer to the estimator.
        default_sigma: white-noise sigma when sensor.yaml gives none [uT].
        disturbance_threshold: a sample whose |z - hard_iron| differs from the model's
            strength by more than this fraction is *disturbed*.
        disturbed_sigma_factor: a disturbed sample's sigma is multiplied by this.
        hard_iron: a prior hard-iron calibration [uT, body] subtracted from every sample
            (the MAG_BIAS state then estimates what remains).
        origin: where the flight is, overriding the data's (for in-memory flights).
        world_field: the Earth field in world ENU [uT], overriding the model (a local survey).
    """

    use: bool = True
    default_sigma: float = 0.5
    disturbance_threshold: float = 0.15
    disturbed_sigma_factor: float = 10.0
    hard_iron: tuple[float, float, float] = (0.0, 0.0, 0.0)
    origin: GeodeticOrigin | None = None
    world_field: tuple[float, float, float] | None = None


def disturbed_mask(mag: MagData, strength: float, threshold: float = 0.15,
                   hard_iron: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """(N,) True where ``| |z - hard_iron| / strength - 1 | > threshold`` (``strength`` [uT])."""
    z = np.asarray(mag.field_body, float).reshape(-1, 3) - np.asarray(hard_iron, float).reshape(3)
    return np.abs(np.linalg.norm(z, axis=1) / float(strength) - 1.0) > threshold


def world_field_of(origin: GeodeticOrigin, t0_ns: int) -> np.ndarray:
    """(3,) the WMM field [uT] in world ENU at ``origin`` on the date of UNIX stamp ``t0_ns``."""
    from vgnav.sensors.wmm import decimal_year, earth_field

    ef = earth_field(origin.lat, origin.lon, origin.alt, decimal_year(t0_ns))
    if ef.blackout:
        warnings.warn(f"magnetometer: horizontal field {ef.horizontal_ut:.2f} uT under 2 uT at "
                      f"{origin.lat:.3f}, {origin.lon:.3f} (near a magnetic pole): heading is unreliable")
    return ef.enu


def measurements(mag: MagData, ctx: StreamContext) -> list[MagField]:
    """Every sample as a :class:`MagField` on the estimator clock.

    The Earth field: ``opts.world_field``, else the WMM at the origin (the stream's
    ``ctx.origin`` if the core provides one, else ``opts.origin``, else the data's) on
    the date of ``ctx.date_ns`` (a log's UTC of boot when it has one). Without any origin the magnetometer is skipped with a warning.
    """
    opts = ctx.options if ctx.options is not None else MagOptions()
    if not opts.use or len(mag.stamps_ns) == 0:
        return []
    if opts.world_field is not None:
        f_w = finite_vector(opts.world_field, 3, "MagOptions.world_field")
    else:
        origin = getattr(ctx, "origin", None) or opts.origin or mag.origin
        if origin is None:
            warnings.warn("magnetometer skipped: the flight has no geodetic origin (flight.yaml 'origin'), "
                          "so the Earth field cannot be taken from the World Magnetic Model; give "
                          "MagOptions(origin=...) or MagOptions(world_field=...)")
            return []
        f_w = world_field_of(origin, getattr(ctx, "date_ns", ctx.t0_ns))
    sigma = float(mag.sigma if mag.sigma is not None else opts.default_sigma)
    hard_iron = finite_vector(opts.hard_iron, 3, "MagOptions.hard_iron")
    z = np.asarray(mag.field_body, float).reshape(-1, 3) - hard_iron
    bad = disturbed_mask(mag, float(np.linalg.norm(f_w)), opts.disturbance_threshold, hard_iron)
    if bad.any():
        warnings.warn(f"magnetometer: {int(bad.sum())} of {bad.size} samples disturbed (|field| more than "
                      f"{100 * opts.disturbance_threshold:.0f} % from the model's {np.linalg.norm(f_w):.1f} uT): "
                      f"their sigma is multiplied by {opts.disturbed_sigma_factor:g}")
    sig = np.where(bad, sigma * opts.disturbed_sigma_factor, sigma)
    tm = ns_to_s(mag.stamps_ns, ctx.t0_ns)
    return [MagField(t=float(tm[k]), field_body=z[k], sigma=float(sig[k]), world_field=f_w)
            for k in range(tm.size)]


# ------------------------------------------------------------------ simulator model

#: Sigma [uT] written for the exact magnetometer of a ``--noise-free`` flight.
NOMINAL_SIGMA_NOISE_FREE = 0.01
#: The simulator's random stream of the magnetometer (never reuse an id; 1-5 are taken).
SIM_SENSOR_ID = 6


@dataclass(frozen=True)
class MagSimParams:
    """Simulated magnetometer.

    Attributes:
        rate_hz: sample rate [Hz].
        sigma: white noise std per axis [uT].
        hard_iron: (3,) constant offset in body axes [uT].
        declination_error_deg: true declination minus the model's [deg, positive east]:
            the true horizontal field is the model's turned by this angle clockwise
            seen from above (about world up by minus this angle).
        strength_scale: true strength over the model's.
    """

    rate_hz: float = 50.0
    sigma: float = 0.3
    hard_iron: tuple[float, float, float] = (0.0, 0.0, 0.0)
    declination_error_deg: float = 0.0
    strength_scale: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise VgnavError(f"mag rate must be a positive number of Hz, got {self.rate_hz}")
        if not (math.isfinite(self.sigma) and self.sigma > 0.0):
            raise VgnavError(f"mag sigma must be positive [uT], got {self.sigma}")
        hi = np.asarray(self.hard_iron, float).reshape(-1)
        if hi.shape != (3,) or not np.all(np.isfinite(hi)):
            raise VgnavError(f"mag hard iron must be 3 finite numbers [uT], got {self.hard_iron!r}")
        object.__setattr__(self, "hard_iron", tuple(float(x) for x in hi))
        if not math.isfinite(self.declination_error_deg):
            raise VgnavError(f"mag declination error must be finite [deg], got {self.declination_error_deg}")
        if not (math.isfinite(self.strength_scale) and self.strength_scale > 0.0):
            raise VgnavError(f"mag strength scale must be positive, got {self.strength_scale}")


def true_world_field(model_enu: np.ndarray, params: MagSimParams) -> np.ndarray:
    """(3,) the simulated true field [uT, ENU]: the model scaled and turned by the declination error."""
    a = -math.radians(params.declination_error_deg)  # clockwise from above = negative about up
    c, s = math.cos(a), math.sin(a)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ (params.strength_scale * np.asarray(model_enu, float))


def simulate_with(ctx: Any, rng: np.random.Generator, params: MagSimParams) -> MagData:
    """The simulated magnetometer of a flight (``ctx``: the simulator's ``SimContext``):
    ``z = R_wb^T f_true + hard_iron + noise``; ``--noise-free`` gives ``R_wb^T f_model`` exactly."""
    offsets = ctx.uniform_offsets_ns(params.rate_hz)
    R = ctx.truth.sample(offsets / 1e9).world_R_body            # (N, 3, 3) body FLU -> world ENU
    f_model = world_field_of(ctx.origin, ctx.t0_ns)
    if ctx.config.noise_free:
        z = np.einsum("nji,j->ni", R, f_model)
        sigma = NOMINAL_SIGMA_NOISE_FREE
    else:
        z = np.einsum("nji,j->ni", R, true_world_field(f_model, params)) + np.asarray(params.hard_iron)
        z = z + rng.standard_normal(z.shape) * params.sigma
        sigma = params.sigma
    return MagData(stamps_ns=offsets + np.int64(ctx.t0_ns), field_body=z, rate_hz=float(params.rate_hz),
                   sigma=float(sigma), origin=ctx.origin)


def simulate(ctx: Any, rng: np.random.Generator) -> MagData:
    """The plug-in's simulator model: :func:`simulate_with` the parameters in
    ``ctx.config.sensor_params["mag"]`` when the config has such a mapping, else the defaults."""
    params = getattr(ctx.config, "sensor_params", {}).get("mag", MagSimParams())
    return simulate_with(ctx, rng, params)


@dataclass(frozen=True)
class MagGenerator:
    """A simulator sensor generator (``vgnav.sim.simulate.SensorGenerator``) with its own parameters."""

    params: MagSimParams = field(default_factory=MagSimParams)
    name: str = NAME
    sensor_id: int = SIM_SENSOR_ID

    def generate(self, ctx: Any, rng: np.random.Generator) -> dict[str, Any]:
        return {"sensors": {NAME: simulate_with(ctx, rng, self.params)}}

    def describe(self) -> dict[str, Any]:
        """The ``simulator: mag:`` entry of flight.yaml (plain YAML types)."""
        p = self.params
        return {"rate_hz": float(p.rate_hz), "sigma_ut": float(p.sigma), "hard_iron_ut": list(p.hard_iron),
                "declination_error_deg": float(p.declination_error_deg),
                "strength_scale": float(p.strength_scale)}


def mag_generator(params: MagSimParams = MagSimParams()) -> MagGenerator:
    """The magnetometer's simulator generator with ``params``: pass it in ``simulate(..., sensors=...)``."""
    return MagGenerator(params)


PLUGIN = SensorPlugin(name=NAME, folder=FOLDER, read=read, write=write, summary=summary,
                      measurements=measurements, options_type=MagOptions, simulate=simulate,
                      sim_sensor_id=SIM_SENSOR_ID, simulate_by_default=False, blocks=(MAG_BIAS,))
