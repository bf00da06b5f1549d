"""Typed measurements consumed by every estimator.

All times are float seconds on the estimator clock (nanoseconds since the
flight's first IMU stamp, divided by 1e9). Frames: world ENU, body FLU.
Covariances are in the units of the value. ``arrival`` is when the estimator
may first use a measurement (>= capture time ``t``); ``None`` means at once.

These are the core measurements (fixes, landmark poses, visual odometry, flow).
Each implements the plug-in protocol of :mod:`vgnav.sensors.base`
(``blocks``, ``attach``, ``factor(keys)``), exactly as a sensor plug-in's own
measurement does (e.g. :class:`vgnav.sensors.baro.BaroAltitude`), so the driver
and back-ends handle every measurement alike; their factors are built in
:mod:`vgnav.estimation.factors`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from vgnav.sensors.base import Attach, StateBlock, StateKeys, is_binary
from vgnav.validate import check_time as _check_time
from vgnav.validate import covariance as _cov
from vgnav.validate import finite_vector as _vec
from vgnav.validate import rigid_transform as _rigid


def _check_axes(axes: tuple[int, ...]) -> int:
    n = len(axes)
    if not (1 <= n <= 3 and all(a in (0, 1, 2) for a in axes) and len(set(axes)) == n):
        raise ValueError("axes must be distinct indices among 0, 1, 2")
    return n


class _Interval:
    """Mixin of the two-state measurements: checks and ``t`` = ``t_to``."""

    t_from: float
    t_to: float
    arrival: float | None

    @property
    def t(self) -> float:
        """Capture time of the later frame [s]."""
        return self.t_to

    def _check_interval(self) -> None:
        _check_time(self.t_to, self.arrival)
        if not self.t_from < self.t_to:
            raise ValueError(f"{type(self).__name__} needs t_from < t_to")


@dataclass(frozen=True)
class ImuSample:
    """One IMU sample, valid from ``t`` until the next sample (zero-order hold).

    Attributes:
        t: sample time [s].
        gyro: angular rate in the IMU frame [rad/s].
        accel: specific force in the IMU frame [m/s^2].
    """

    t: float
    gyro: np.ndarray
    accel: np.ndarray

    def __post_init__(self) -> None:
        _check_time(self.t, None)
        object.__setattr__(self, "gyro", _vec(self.gyro, 3, "gyro"))
        object.__setattr__(self, "accel", _vec(self.accel, 3, "accel"))


@dataclass(frozen=True)
class PositionFix:
    """Absolute position of the body (or of a lever-arm point) in world ENU.

    Attributes:
        t: capture time [s].
        p_world: measured position [m].
        cov: 3x3 covariance [m^2] (a (3,) vector means diagonal).
        arrival: time the fix becomes available [s] (None: at capture).
        lever_arm_body: antenna / reference point in the body frame [m] (None: body origin).
        robust: use a robust (Huber) kernel for this fix.
    """

    t: float
    p_world: np.ndarray
    cov: np.ndarray
    arrival: float | None = None
    lever_arm_body: np.ndarray | None = None
    robust: bool = False

    blocks: ClassVar[tuple[StateBlock, ...]] = ()
    attach: ClassVar[Attach] = Attach.CAPTURE

    def __post_init__(self) -> None:
        _check_time(self.t, self.arrival)
        object.__setattr__(self, "p_world", _vec(self.p_world, 3, "p_world"))
        object.__setattr__(self, "cov", _cov(self.cov, 3, "cov"))
        if self.lever_arm_body is not None:
            object.__setattr__(self, "lever_arm_body", _vec(self.lever_arm_body, 3, "lever_arm_body"))

    def factor(self, keys: StateKeys) -> Any:
        """The GTSAM factor on the state with ``keys``."""
        from vgnav.estimation import factors as F
        return F.position_fix_factor(keys.i, self)


@dataclass(frozen=True)
class LandmarkPoseFix:
    """Full 6-DoF body pose from landmark PnP / COPOSIT.

    Attributes:
        t: capture time [s].
        world_T_body: 4x4 rigid transform (body pose in the world).
        cov: 6x6 covariance in GTSAM Pose3 tangent order [rot (rad), trans (m)], body frame.
        arrival: availability time [s].
        robust: use a robust (Huber) kernel (a wrong match can survive the solver's checks).
    """

    t: float
    world_T_body: np.ndarray
    cov: np.ndarray
    arrival: float | None = None
    robust: bool = False

    blocks: ClassVar[tuple[StateBlock, ...]] = ()
    attach: ClassVar[Attach] = Attach.CAPTURE

    def __post_init__(self) -> None:
        _check_time(self.t, self.arrival)
        object.__setattr__(self, "world_T_body", _rigid(self.world_T_body, "world_T_body"))
        object.__setattr__(self, "cov", _cov(self.cov, 6, "cov"))

    def factor(self, keys: StateKeys) -> Any:
        """The GTSAM factor on the state with ``keys``."""
        from vgnav.estimation import factors as F
        return F.landmark_pose_factor(keys.i, self)


@dataclass(frozen=True)
class HeadingFix:
    """Absolute heading (yaw) of the body: the satellite layer's rotation, a compass, a magnetometer.

    Yaw is the direction of the body's forward (x) axis projected on the horizontal
    plane, counter-clockwise from world east about world up:
    ``yaw = atan2(R[1, 0], R[0, 0])`` of ``world_R_body`` (ENU / FLU; 0 = facing east,
    +pi/2 = facing north). Roll, pitch and position are not measured.

    Attributes:
        t: capture time [s].
        yaw: measured yaw [rad] (any real number; the residual is wrapped to (-pi, pi]).
        sigma: standard deviation [rad], > 0.
        arrival: availability time [s] (None: at capture).
        robust: use a robust (Huber) kernel.
    """

    t: float
    yaw: float
    sigma: float
    arrival: float | None = None
    robust: bool = False

    blocks: ClassVar[tuple[StateBlock, ...]] = ()
    attach: ClassVar[Attach] = Attach.CAPTURE

    def __post_init__(self) -> None:
        _check_time(self.t, self.arrival)
        if not (np.isfinite(self.yaw) and np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(f"heading yaw and sigma must be finite, sigma > 0, got {self.yaw}, {self.sigma}")

    def factor(self, keys: StateKeys) -> Any:
        """The GTSAM factor on the state with ``keys``."""
        from vgnav.estimation import factors as F
        return F.heading_factor(keys.i, self)


@dataclass(frozen=True)
class RelativePose(_Interval):
    """Relative body pose between two capture times (visual odometry).

    Attributes:
        t_from, t_to: capture times of the two frames [s], t_from < t_to.
        from_T_to: 4x4 pose of body(t_to) in body(t_from).
        cov: 6x6 covariance, GTSAM Pose3 tangent order [rot, trans].
        arrival: availability time [s].
        robust: use a robust (Huber) kernel.
    """

    t_from: float
    t_to: float
    from_T_to: np.ndarray
    cov: np.ndarray
    arrival: float | None = None
    robust: bool = False

    blocks: ClassVar[tuple[StateBlock, ...]] = ()

    def __post_init__(self) -> None:
        self._check_interval()
        object.__setattr__(self, "from_T_to", _rigid(self.from_T_to, "from_T_to"))
        object.__setattr__(self, "cov", _cov(self.cov, 6, "cov"))

    def factor(self, keys_from: StateKeys, keys_to: StateKeys) -> Any:
        """The GTSAM factor between the states with ``keys_from`` (earlier) and ``keys_to``."""
        from vgnav.estimation import factors as F
        return F.relative_pose_factor(keys_from.i, keys_to.i, self)


@dataclass(frozen=True)
class WorldDisplacement(_Interval):
    """Displacement of the body between two times, in world axes (planar VO, scale from baro).

    ``axes`` selects which world axes are measured: (0, 1) = horizontal E, N.

    Attributes:
        t_from, t_to: capture times [s].
        d_world: p(t_to) - p(t_from) on the selected axes [m].
        cov: covariance on those axes [m^2].
        axes: world axis indices measured.
        arrival: availability time [s].
    """

    t_from: float
    t_to: float
    d_world: np.ndarray
    cov: np.ndarray
    axes: tuple[int, ...] = (0, 1)
    arrival: float | None = None

    blocks: ClassVar[tuple[StateBlock, ...]] = ()

    def __post_init__(self) -> None:
        self._check_interval()
        n = _check_axes(self.axes)
        object.__setattr__(self, "d_world", _vec(self.d_world, n, "d_world"))
        object.__setattr__(self, "cov", _cov(self.cov, n, "cov"))

    def factor(self, keys_from: StateKeys, keys_to: StateKeys) -> Any:
        """The GTSAM factor between the states with ``keys_from`` (earlier) and ``keys_to``."""
        from vgnav.estimation import factors as F
        return F.world_displacement_factor(keys_from.i, keys_to.i, self)


@dataclass(frozen=True)
class WorldVelocity:
    """Body velocity in world axes (optical flow + altitude). ``axes`` as in WorldDisplacement.

    Attributes:
        t: capture time [s].
        v_world: velocity on the selected axes [m/s].
        cov: covariance [m^2/s^2].
        axes: world axis indices measured ((0, 1): horizontal).
        arrival: availability time [s].
    """

    t: float
    v_world: np.ndarray
    cov: np.ndarray
    axes: tuple[int, ...] = (0, 1)
    arrival: float | None = None

    blocks: ClassVar[tuple[StateBlock, ...]] = ()
    attach: ClassVar[Attach] = Attach.CAPTURE

    def __post_init__(self) -> None:
        _check_time(self.t, self.arrival)
        n = _check_axes(self.axes)
        object.__setattr__(self, "v_world", _vec(self.v_world, n, "v_world"))
        object.__setattr__(self, "cov", _cov(self.cov, n, "cov"))

    def factor(self, keys: StateKeys) -> Any:
        """The GTSAM factor on the state with ``keys``."""
        from vgnav.estimation import factors as F
        return F.world_velocity_factor(keys.i, self)


#: The core's measurements attached to one state (sensor plug-ins add their own types:
#: anything implementing :class:`vgnav.sensors.base.UnaryModel`).
UnaryMeasurement = PositionFix | LandmarkPoseFix | HeadingFix | WorldVelocity
#: The core's measurements between two states (:class:`vgnav.sensors.base.BinaryModel`).
BinaryMeasurement = RelativePose | WorldDisplacement
Measurement = Any  # ImuSample, or any unary / binary model

__all__ = ["BinaryMeasurement", "HeadingFix", "ImuSample", "LandmarkPoseFix", "Measurement", "PositionFix",
           "RelativePose", "UnaryMeasurement", "WorldDisplacement", "WorldVelocity", "arrival_time",
           "is_binary"]


def arrival_time(m: Measurement) -> float:
    """When the estimator may use ``m`` [s]."""
    a = getattr(m, "arrival", None)
    return float(m.t if a is None else a)
