"""A first state for the paper baselines, found the way the vgnav driver finds it.

The baselines (VAL EKF, SatLoc KF) need a starting state; they get it from the
same GNSS-window initialiser the smoothers use
(:func:`vgnav.estimation.initialize.try_initialize`), fed with the fixes in
arrival order until it succeeds, so every estimator starts from the same
information and none from ground truth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vgnav.estimation.driver import MeasurementStream
from vgnav.estimation.factors import StatePrior
from vgnav.estimation.initialize import InitConfig, try_initialize
from vgnav.estimation.measurements import PositionFix, arrival_time

__all__ = ["bootstrap_prior"]


def bootstrap_prior(stream: MeasurementStream, cfg: InitConfig = InitConfig()
                    ) -> tuple[float, float, StatePrior] | None:
    """(t_state, t_available, prior): the first state from the stream's position fixes.

    ``t_state`` is the time the prior refers to, ``t_available`` the arrival time of
    the last fix it used (a causal baseline may start only then). None when the
    fixes never allow an initialisation.
    """
    cfg = replace(cfg, anchor_first=False)
    fixes = sorted((m for m in stream.measurements if isinstance(m, PositionFix)), key=arrival_time)
    imu_t = np.asarray(stream.imu_t, float)
    accel = np.asarray(stream.imu_accel, float)
    seen: list[PositionFix] = []
    for f in fixes:
        seen.append(f)
        win = (imu_t >= f.t - cfg.window) & (imu_t <= f.t)
        got = try_initialize(sorted(seen, key=lambda m: m.t), [], accel[win], cfg)
        if got is not None:
            return got[0], arrival_time(f), got[1]
    return None
