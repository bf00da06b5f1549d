"""Flight simulator: ground-truth trajectories and simulated sensors.

Public API: :func:`simulate` (a :class:`SimConfig` in, an in-memory
:class:`vgnav.flight.Flight` out), :class:`Scenario`, the sensor models'
parameter classes, and :class:`TruthTrajectory` (the exact trajectory every
sensor, cameras included, samples). See docs/simulator.md.
"""

from vgnav.sim.imu import ImuSimParams
from vgnav.sim.scenarios import Scenario, build_truth, default_duration
from vgnav.sim.sensors import BaroParams, FixParams
from vgnav.sim.simulate import (
    DEFAULT_T0_NS, SensorGenerator, SimConfig, SimContext, default_sensors, sensor_rng, simulate,
)
from vgnav.sim.truth import GRAVITY, TruthSample, TruthTrajectory

__all__ = [
    "BaroParams", "DEFAULT_T0_NS", "FixParams", "GRAVITY", "ImuSimParams", "Scenario",
    "SensorGenerator", "SimConfig", "SimContext", "TruthSample", "TruthTrajectory",
    "build_truth", "default_duration", "default_sensors", "sensor_rng", "simulate",
]
