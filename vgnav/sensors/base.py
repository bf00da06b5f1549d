"""What a sensor plug-in is: its nuisance-state blocks, its measurements, its plug-in record.

This module sits *below* the estimator: ``vgnav.estimation`` imports it, never the
reverse, and it imports no heavy package at module level (gtsam is imported inside
the functions that build factors or values), so reading a flight for ``vgnav info``
never loads gtsam.

Three pieces:

* :class:`StateBlock` — a nuisance state that a sensor adds to *every* estimator state
  once the sensor is in the stream (the barometer's bias, a magnetometer's hard-iron
  offset): its GTSAM key letter, dimension, prior, random walk and iSAM2
  relinearisation threshold. The timeline inserts it at each state, ties consecutive
  states with a random-walk between factor and puts the prior on the first state;
  back-ends read it back by letter. The core never names a particular block.
* measurement protocols — a unary measurement knows its capture time, arrival time,
  the blocks it needs, how it attaches to the state chain (:class:`Attach`) and how it
  becomes a factor given the keys of its state (:class:`StateKeys`).
* :class:`SensorPlugin` — one record per sensor: the folder under ``mav0/``, how to
  read/write/summarise its data, how to turn the data into measurements and how the
  simulator makes it. The registry (:mod:`vgnav.sensors`) lists them.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Callable, ClassVar, Protocol, runtime_checkable

import numpy as np

#: Key letters the core uses itself (pose, velocity, IMU bias); a block may not take them.
CORE_LETTERS = ("x", "v", "b")


class ValueType(Enum):
    """How a block's value is stored in ``gtsam.Values`` (the ``at<T>`` accessor suffix)."""

    DOUBLE = "Double"   # scalar blocks (dim 1)
    VECTOR = "Vector"   # vector blocks (dim >= 1)


@dataclass(frozen=True)
class StateBlock:
    """A nuisance state carried by every estimator state while its sensor is in use.

    Attributes:
        letter: GTSAM ``Symbol`` character of its keys (one lower-case letter, not x/v/b).
        dim: tangent dimension.
        value_type: storage in ``gtsam.Values`` (DOUBLE needs ``dim == 1``).
        prior_mean: mean of the prior on the first state (length ``dim``), in the block's units.
        prior_sigma: standard deviation of that prior, per component.
        random_walk: random-walk density between consecutive states [units/sqrt(s)];
            the between factor's sigma is ``random_walk * sqrt(dt)`` (floored at 1e-6).
        relinearize_threshold: iSAM2 relinearisation threshold per component.
        description: what the block is, with units (docs, ``metrics.json``).
    """

    letter: str
    dim: int
    value_type: ValueType
    prior_mean: tuple[float, ...]
    prior_sigma: float
    random_walk: float
    relinearize_threshold: float
    description: str = ""

    def __post_init__(self) -> None:
        if len(self.letter) != 1 or not self.letter.islower() or self.letter in CORE_LETTERS:
            raise ValueError(f"state block letter must be one lower-case letter other than "
                             f"{CORE_LETTERS}, got {self.letter!r}")
        if self.dim < 1 or (self.value_type is ValueType.DOUBLE and self.dim != 1):
            raise ValueError(f"state block {self.letter!r}: bad dimension {self.dim} for {self.value_type}")
        if len(self.prior_mean) != self.dim:
            raise ValueError(f"state block {self.letter!r}: prior_mean needs {self.dim} numbers")
        for name, x in (("prior_sigma", self.prior_sigma), ("random_walk", self.random_walk),
                        ("relinearize_threshold", self.relinearize_threshold)):
            if not (np.isfinite(x) and x > 0):
                raise ValueError(f"state block {self.letter!r}: {name} must be finite and > 0, got {x}")

    # -- GTSAM glue (gtsam imported lazily) ----------------------------------
    def key(self, i: int) -> int:
        """GTSAM key of this block at state index ``i``."""
        import gtsam
        return gtsam.symbol(self.letter, i)

    def to_gtsam(self, value: Any) -> Any:
        """A Python/numpy value as what ``gtsam.Values.insert`` expects."""
        if self.value_type is ValueType.DOUBLE:
            return float(np.asarray(value, float).reshape(-1)[0])
        return np.asarray(value, float).reshape(self.dim)

    def zero_value(self) -> Any:
        """The prior mean as a value."""
        return self.to_gtsam(self.prior_mean)

    def read(self, values: Any, i: int) -> Any:
        """This block's value at state ``i`` from a ``gtsam.Values``."""
        return getattr(values, "at" + self.value_type.value)(self.key(i))

    def prior_factor(self, i: int, mean: Any = None, sigma: float | None = None) -> Any:
        """Prior on the block at state ``i`` (default: the block's prior)."""
        import gtsam
        m = self.zero_value() if mean is None else self.to_gtsam(mean)
        noise = gtsam.noiseModel.Isotropic.Sigma(self.dim, float(self.prior_sigma if sigma is None else sigma))
        if self.value_type is ValueType.DOUBLE:
            return gtsam.PriorFactorDouble(self.key(i), m, noise)
        return gtsam.PriorFactorVector(self.key(i), m, noise)

    def between_factor(self, i: int, j: int, dt: float) -> Any:
        """Random walk of the block from state ``i`` to ``j``, ``dt`` [s] apart."""
        import gtsam
        sigma = max(self.random_walk * np.sqrt(max(dt, 0.0)), 1e-6)
        noise = gtsam.noiseModel.Isotropic.Sigma(self.dim, sigma)
        if self.value_type is ValueType.DOUBLE:
            return gtsam.BetweenFactorDouble(self.key(i), self.key(j), 0.0, noise)
        return gtsam.BetweenFactorVector(self.key(i), self.key(j), np.zeros(self.dim), noise)


@dataclass(frozen=True)
class StateKeys:
    """GTSAM keys of one estimator state (index ``i``): pose, velocity, IMU bias, blocks."""

    i: int

    @property
    def pose(self) -> int:
        """``X(i)``: Pose3 world_T_body."""
        import gtsam
        return gtsam.symbol("x", self.i)

    @property
    def velocity(self) -> int:
        """``V(i)``: world velocity [m/s]."""
        import gtsam
        return gtsam.symbol("v", self.i)

    @property
    def imu_bias(self) -> int:
        """``B(i)``: IMU bias (accel, gyro)."""
        import gtsam
        return gtsam.symbol("b", self.i)

    def block(self, block: StateBlock) -> int:
        """The key of ``block`` at this state."""
        return block.key(self.i)


class Attach(Enum):
    """Which state a unary measurement's factor goes on."""

    CAPTURE = "capture"                    # the state at its capture time (inserted if needed; delay policy applies)
    NEAREST_KEYFRAME = "nearest-keyframe"  # the nearest keyframe (high-rate scalar sensors: no extra states)


@runtime_checkable
class UnaryModel(Protocol):
    """A measurement on one state. Frozen dataclasses in each sensor module implement it."""

    t: float
    arrival: float | None
    #: nuisance blocks this measurement's factor uses (the core adds them to every state)
    blocks: ClassVar[tuple[StateBlock, ...]]
    attach: ClassVar[Attach]

    def factor(self, keys: StateKeys) -> Any:
        """The GTSAM factor of this measurement on the state with ``keys``."""


@runtime_checkable
class BinaryModel(Protocol):
    """A measurement between two states (captured at ``t_from`` < ``t_to``)."""

    t_from: float
    t_to: float
    arrival: float | None
    blocks: ClassVar[tuple[StateBlock, ...]]

    def factor(self, keys_from: StateKeys, keys_to: StateKeys) -> Any:
        """The GTSAM factor between the two states."""


@dataclass(frozen=True)
class MonitorContext:
    """What the estimator knows about the state at a measurement's capture time.

    Attributes:
        t: capture time [s].
        p_world: predicted body position, world ENU [m].
        v_world: predicted world velocity [m/s].
        sigma_p: (3,) predicted position standard deviations [m] (world axes).
        block_values: the current estimate of each nuisance block, by letter.
        seconds_unaided: time since the newest absolute position measurement (fix or
            landmark pose) the estimator has used, at ``t`` [s] (inf: none yet).
    """

    t: float
    p_world: np.ndarray
    v_world: np.ndarray
    sigma_p: np.ndarray
    block_values: dict = field(default_factory=dict)
    seconds_unaided: float = math.inf


class MeasurementMonitor(Protocol):
    """A per-run fault monitor a measurement class can declare (``ClassVar monitor``).

    The driver makes one instance per run and class, and passes it every measurement of
    that class in arrival order with the estimator's prediction; it returns the
    measurement to use (possibly corrected) or None to skip it, plus a fault event when
    it detected one now (e.g. the barometer's step monitor). The prediction is None
    while the back-end holds no state yet (right at the start); a monitor is then
    called only if it sets ``accepts_no_context = True`` (else the measurement passes
    unchecked). Optional: ``prime(samples, t0)`` receives the measurements of its class
    that arrived before the estimator started (first state at ``t0``) and returns the
    fault events it found among them.
    """

    def check(self, m: Any, ctx: MonitorContext) -> tuple[Any | None, Any | None]:
        """(measurement to use or None, FaultEvent or None)."""


def is_binary(m: Any) -> bool:
    """True for a two-state measurement (it has ``t_from``)."""
    return hasattr(m, "t_from")


def blocks_of(measurements: Any) -> tuple[StateBlock, ...]:
    """The distinct nuisance blocks the measurements need, by letter, in first-seen order."""
    seen: dict[str, StateBlock] = {}
    for cls in {type(m) for m in measurements}:
        for b in getattr(cls, "blocks", ()):
            if b.letter in seen and seen[b.letter] != b:
                raise ValueError(f"two different state blocks use the letter {b.letter!r}")
            seen.setdefault(b.letter, b)
    return tuple(sorted(seen.values(), key=lambda b: b.letter))


@dataclass(frozen=True)
class StreamContext:
    """What a plug-in needs to turn its data into measurements.

    Attributes:
        t0_ns: the estimator clock's epoch (first IMU stamp) [ns].
        options: the plug-in's own options (its ``Options`` dataclass), or None for defaults.
        utc_t0_ns: UNIX time [ns] of that epoch where the stamps are not UNIX time (a log's
            boot-relative clock whose GNSS gave the UTC of boot), else None (the stamps are
            UNIX time, as in EuRoC and simulated flights).
    """

    t0_ns: int
    options: Any = None
    utc_t0_ns: int | None = None

    @property
    def date_ns(self) -> int:
        """UNIX time [ns] of the epoch: the date for models that need one (the WMM)."""
        return int(self.t0_ns if self.utc_t0_ns is None else self.utc_t0_ns)


@dataclass(frozen=True)
class SensorSummary:
    """The facts ``vgnav info`` shows for one sensor's data."""

    stamps_ns: np.ndarray
    rate_hz: float | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SensorPlugin:
    """One sensor: where it lives on disk and how every layer handles it.

    Attributes:
        name: the sensor's name, also its key in ``Flight.sensors`` (e.g. ``"baro"``).
        folder: its folder under ``mav0/`` (e.g. ``"baro0"``); ``data.csv`` there marks it present.
        read: ``read(folder_path) -> data`` (raises FormatError naming file, line, field).
        write: ``write(folder_path, data)`` (the folder exists and is empty).
        summary: ``summary(data) -> SensorSummary`` for ``vgnav info``.
        measurements: ``measurements(data, StreamContext) -> list`` of measurements.
        options_type: the frozen dataclass of its stream options (None: it has none).
        simulate: ``simulate(SimContext-like, rng) -> data`` or None when the simulator
            does not model it; the simulator's generator for this sensor calls it.
        sim_sensor_id: the simulator's random-stream id of this sensor (unique, never reused).
        simulate_by_default: whether ``vgnav simulate`` includes it without being asked.
        blocks: nuisance-state blocks its measurements declare (documentation / config).
        faults: ``faults(data, StreamContext) -> list[FaultEvent]`` of the data itself
            (e.g. impossible samples the conversion drops), or None.
    """

    name: str
    folder: str
    read: Callable[[Path], Any]
    write: Callable[[Path, Any], None]
    summary: Callable[[Any], SensorSummary]
    measurements: Callable[[Any, StreamContext], list]
    options_type: type | None = None
    simulate: Callable[..., Any] | None = None
    sim_sensor_id: int | None = None
    simulate_by_default: bool = True
    blocks: tuple[StateBlock, ...] = ()
    faults: Callable[[Any, StreamContext], list] | None = None
