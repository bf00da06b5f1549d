"""Estimator modes, delay policies and the one options struct of the estimator."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from vgnav.estimation.backends import SmootherConfig
from vgnav.estimation.factors import ImuModelConfig
from vgnav.estimation.imu_noise import ImuNoiseConfig
from vgnav.estimation.filter import FilterConfig
from vgnav.estimation.initialize import InitConfig
from vgnav.estimation.timeline import TimelineConfig
from vgnav.sensors.base import StateBlock


class EstimatorMode(Enum):
    """Which back-end solves the graph."""

    BATCH = "batch"          # whole flight, Levenberg-Marquardt (recorded flights)
    ISAM2 = "isam2"          # incremental smoother, full history
    FIXED_LAG = "fixed-lag"  # incremental smoother with bounded window
    FILTER = "filter"        # EKF-compatible: newest state (+ short lag window) only

    @property
    def online(self) -> bool:
        """True for modes that produce a causal (online) estimate."""
        return self is not EstimatorMode.BATCH


class DelayPolicy(Enum):
    """How a measurement captured at t and delivered at arrival > t is applied."""

    CAPTURE = "capture"              # at its capture time (state inserted if needed)
    SHIFT_FORWARD = "shift-forward"  # SatLoc's suggestion: shift by the IMU displacement over the delay, apply at arrival
    AT_ARRIVAL = "at-arrival"        # naive: as if captured at arrival


@dataclass(frozen=True)
class EstimatorConfig:
    """Everything an estimator run needs besides the data.

    Attributes:
        mode: back-end.
        delay_policy: handling of delayed measurements.
        imu: IMU model (noise from sensor.yaml).
        imu_noise: the IMU white-noise scale (:mod:`vgnav.estimation.imu_noise`): FIXED (the
            library default) keeps ``imu.noise``; AUTO estimates the scale from the stream's IMU
            and applies it (batch: the whole flight's; online modes: causally).
        timeline: keyframe schedule and state insertion.
        smoother: iSAM2 / fixed-lag / batch options.
        filter: EKF-compatible filter options.
        init: initialisation options.
        blocks: nuisance-state blocks that replace a sensor plug-in's block of the same
            letter (e.g. the barometer bias ``z`` with another random walk); blocks no
            measurement of the run needs are ignored.
        fixed_lag: window of the fixed-lag smoother [s].
        filter_lag: window of the filter (>= largest delay for CAPTURE) [s].
        final_covariance: compute position covariances of the final estimate.
        online_covariance: record the newest state's position covariance online.
        fix_gate: chi-square innovation gate on position fixes (every mode; batch: in its
            graph-building pass, so a rejected fix is not in the batch graph either).
        fix_gate_quantile: the gate's chi-square(3) quantile (0.999: NIS 16.3).
        fix_reset_after: fixes rejected for this long while arriving reset the estimate
            to them (PX4 EKF2-style; a gate can never starve the estimator) [s].
        batch_outlier_rounds: batch: rounds of "drop the fixes whose residual at the
            solution fails the gate (``fix_gate_quantile``), re-solve" (0: none); the
            graph-building pass's online gate has removed the gross outliers already.
    """

    mode: EstimatorMode = EstimatorMode.FIXED_LAG
    delay_policy: DelayPolicy = DelayPolicy.CAPTURE
    imu: ImuModelConfig = field(default_factory=ImuModelConfig)
    imu_noise: ImuNoiseConfig = field(default_factory=ImuNoiseConfig)
    timeline: TimelineConfig = field(default_factory=TimelineConfig)
    smoother: SmootherConfig = field(default_factory=SmootherConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    init: InitConfig = field(default_factory=InitConfig)
    blocks: tuple[StateBlock, ...] = ()
    fixed_lag: float = 5.0
    filter_lag: float = 0.8
    final_covariance: bool = True
    online_covariance: bool = True
    fix_gate: bool = True
    fix_gate_quantile: float = 0.999
    fix_reset_after: float = 5.0
    batch_outlier_rounds: int = 2
