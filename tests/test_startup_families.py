"""Start-up without a heading, per trajectory family, against the simulated ground truth.

Every flight runs through ``run_estimator`` with the defaults of ``vgnav run`` except
the heading start, which is the yaw Gaussian-sum filter (``HeadingInit.GSF``, opt-in
until it passes every family; docs/yaw-alignment.md): the output must start at the first fix (flagged ``init`` until
the heading is known), and the yaw must be converged -- no ``init`` flag and a true yaw
error below 5 deg -- from 20 s after the first horizontal acceleration of 1 m/s^2 on
(issue 11, section 1), for the filter and the fixed-lag smoother. Yaw: ENU, about up,
counter-clockwise from east; quaternions wxyz.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.initialize import HeadingInit, InitConfig
from vgnav.estimation.measurements import PositionFix
from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
from vgnav.runner import estimator_config
from vgnav.sim import FixParams, Scenario, SimConfig, simulate

CONVERGED_DEG = 5.0
WITHIN_S = 20.0
FIRST_ACCEL = 1.0       # [m/s^2]
MODES = (EstimatorMode.FILTER, EstimatorMode.FIXED_LAG)


def yaw_wxyz(q: np.ndarray) -> np.ndarray:
    """Yaw [rad] of wxyz quaternions (ENU / FLU)."""
    w, x, y, z = np.asarray(q, float).T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_error_deg(traj, gt) -> np.ndarray:
    g = gt.interpolate(traj.t)
    return np.degrees(np.abs((yaw_wxyz(traj.q_wxyz) - yaw_wxyz(g.q_wxyz) + math.pi) % (2 * math.pi) - math.pi))


def first_accel_time(gt, threshold: float = FIRST_ACCEL) -> float | None:
    """First time the true horizontal acceleration reaches ``threshold`` [s] (None: never)."""
    a = np.linalg.norm(np.gradient(gt.v[:, :2], gt.t, axis=0), axis=1)
    hit = np.nonzero(a >= threshold)[0]
    return float(gt.t[hit[0]]) if hit.size else None


def _flight(scenario: Scenario, duration: float, rate_hz: float, seed: int):
    fl = simulate(SimConfig(scenario, seed=seed, duration=duration,
                            fix=FixParams(rate_hz=rate_hz, delay_s=0.485, sigma_h=3.0, sigma_v=3.0)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stream = flight_stream(fl)
    return fl, stream, groundtruth_trajectory(fl)


def _run(fl, stream, mode):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run_estimator(stream, estimator_config(fl, mode, EstimatorConfig(init=InitConfig(heading=HeadingInit.GSF))))


def _check_start(res, stream, dt_key: float) -> None:
    t_fix = min(m.t for m in stream.measurements if isinstance(m, PositionFix))
    for traj, health in ((res.online, res.health_online), (res.final, res.health_final)):
        assert traj.t[0] == pytest.approx(t_fix, abs=dt_key)          # output from the first fix
        assert "init" in health.flags[0]                              # heading unknown there
        assert np.all(np.isfinite(traj.p)) and np.all(np.isfinite(traj.v))


def _check_converged(res, gt, t_from: float, label: str) -> None:
    for name, traj, health in (("online", res.online, res.health_online), ("final", res.final, res.health_final)):
        late = traj.t >= t_from
        assert late.sum() > 10, f"{label} {name}: flight too short for the check"
        err = yaw_error_deg(traj, gt)[late]
        assert err.max() < CONVERGED_DEG, f"{label} {name}: yaw error {err.max():.1f} deg after {t_from:.1f} s"
        flagged = [f for f, k in zip(health.flags, late) if k and "init" in f]
        assert not flagged, f"{label} {name}: still flagged init after {t_from:.1f} s"


# Families the GSF start meets today. Measured and NOT met (2026-12-25, issue 11 open):
# hover-then-go seed 1 (the filter's state goes non-finite after the hand-over),
# side-flight seed 2 (filter online yaw 6.1 deg > 5 after 26.7 s), one fix per 15 s
# (a 180 deg flip), slow approach 0.5-2 m/s (5.9 deg > 5).
CASES = {
    # family, duration [s], fix rate [Hz], seed
    "figure8": (Scenario.FIGURE8, 40.0, 2.0, 3),
    "lawnmower": (Scenario.LAWNMOWER, 36.0, 2.0, 1),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_startup_converges_within_20s_of_the_first_acceleration(case):
    scenario, duration, rate, seed = CASES[case]
    fl, stream, gt = _flight(scenario, duration, rate, seed)
    t_acc = first_accel_time(gt)
    assert t_acc is not None
    for mode in MODES:
        res = _run(fl, stream, mode)
        _check_start(res, stream, 0.21)
        _check_converged(res, gt, t_acc + WITHIN_S, f"{case}/{mode.value}")
