"""After a run: are the fixes' stamps offset from the IMU clock? (fault case B8; docs/faults.md).

The estimator attaches each fix at its capture stamp. Stamps late by ``d`` seconds
shift every fix by ``v * d`` along the track; the estimator absorbs that as position
error, so a check against the run's own (fix-fitted) trajectory sees almost nothing
(measured: a 2 s offset on a 120 s survey looked like 0.1 s). This check therefore
compares the fixes with the *shape* the IMU alone gives the path:

* ``p_imu(t)``: the IMU's specific force rotated to ENU with the run's attitude
  (quaternions wxyz, normalised-linear interpolation between states), minus the
  estimated accelerometer bias, plus gravity, integrated twice over the whole flight.
  Its drift is a smooth function of time.
* Per window of :data:`WINDOW_S` (half overlapping), for each candidate offset ``d`` on
  a grid over [-3, 3] s: fit ``p_fix_k - p_imu(t_k + d)`` by a line in time per axis
  (absorbing the window's initial position and velocity; a quadratic would also absorb a U-turn)
  and sum the whitened squared residuals. The windows' costs add up; the minimum is the
  offset, the cost's curvature its sigma (scaled by the residual chi-square per degree of
  freedom when above 1).
* Only where the acceleration changes within a window (turns, speed changes) does ``d``
  change the cost: on a straight constant-velocity leg the cost is flat, sigma is large
  and nothing is flagged (B8 as the repro builds it, 60 s on one leg, is unobservable).

Significant when ``|d| > max(4 sigma, 0.15 s)`` and the cost at 0 exceeds the minimum
by more than 25 (a 5-sigma likelihood ratio). Then a ``time_offset`` fault event spans
the fixes (every state is flagged ``fault_time_offset``) and its detail gives ``d``.
The fixes are not re-stamped automatically. Uses no ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vgnav.estimation.health import FaultEvent

GRAVITY_W = np.array([0.0, 0.0, -9.80665])  # ENU gravity [m/s^2] (gtsam MakeSharedU(9.80665))
WINDOW_S = 30.0           # window length [s]: long enough to hold a turn, short enough for the IMU drift
GRID_S = (-3.0, 3.0, 0.05)  # offset grid (lo, hi, step) [s]
POLY_ORDER = 1            # per window and axis: position and velocity (a fitted acceleration absorbs a U-turn)
MIN_FIXES_PER_WINDOW = 6
MAX_IMU_GAP_S = 0.1       # a window containing a longer IMU gap is skipped
N_SIGMA, FLOOR_S, MIN_DCOST = 4.0, 0.15, 25.0
OUTLIER_WHITENED = 5.0
SKIP_START_S = 15.0       # check_run_fix_clock leaves out the first seconds of a run [s]
YAW_KNOWN_DEG = 5.0       # ... and, online, the states before the yaw sigma drops below this [deg]    # fixes this far (whitened) from the window fit at d = 0 are left out


@dataclass(frozen=True)
class FixClockCheck:
    """Result of :func:`check_fix_clock`.

    Attributes:
        offset_s: estimated offset ``d`` [s]: the fix stamped ``t`` was captured at ``t + d``
            (stamps 2 s late give -2).
        sigma_s: its standard deviation [s] (inf when not observable).
        significant: the test above passed.
        windows: windows used.
        n_fixes: fixes used.
        dcost: cost at 0 minus the minimum (whitened chi-square units).
    """

    offset_s: float
    sigma_s: float
    significant: bool
    windows: int
    n_fixes: int
    dcost: float


def _rot_wxyz(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world_R_body from (N, 4) unit quaternions, order w, x, y, z."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _double_integral(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Trapezoidal double integral of x (N, ...) over t from zero initial conditions."""
    dt = np.diff(t).reshape((-1,) + (1,) * (x.ndim - 1))
    v = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(0.5 * (x[1:] + x[:-1]) * dt, axis=0)])
    return np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)])


def imu_shape(imu_t: np.ndarray, accel_body: np.ndarray, t_state: np.ndarray, q_world_body_wxyz: np.ndarray,
              accel_bias: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The IMU's path shape and its sensitivity to a body-frame accelerometer bias.

    Args:
        imu_t: (N,) IMU stamps [s]. accel_body: (N, 3) specific force, body FLU [m/s^2].
        t_state: (M,) state times [s]. q_world_body_wxyz: (M, 4) attitudes, wxyz.
        accel_bias: (M, 3) accelerometer bias per state [m/s^2] (None: zero).

    Returns:
        ((N, 3) double integral of the world acceleration ``R (f - b) + g`` [m], zero start;
        (N, 3, 3) double integral of ``R``: column j is the path change per m/s^2 of extra
        bias along body axis j, with a minus sign [s^2]).
    """
    k = np.clip(np.searchsorted(t_state, imu_t) - 1, 0, len(t_state) - 1)
    k1 = np.minimum(k + 1, len(t_state) - 1)
    span = np.where(k1 > k, t_state[k1] - t_state[k], 1.0)
    a = np.clip((imu_t - t_state[k]) / span, 0.0, 1.0)[:, None]
    q0, q1 = q_world_body_wxyz[k], q_world_body_wxyz[k1]
    q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0, -q1, q1)
    R = _rot_wxyz((1 - a) * q0 + a * q1)
    f = accel_body - (0.0 if accel_bias is None else accel_bias[k])
    acc = np.einsum("nij,nj->ni", R, f) + GRAVITY_W
    return _double_integral(imu_t, acc), _double_integral(imu_t, R)


def _window_costs(t_fix, p_fix, w_fix, imu_t, p_imu, s_bias, grid) -> tuple[np.ndarray, int, int, int]:
    """Summed whitened SSR per grid offset over the windows, windows used, fixes, dof.

    Per window the residual ``p_fix - p_imu(t + d)`` is fitted jointly over the three axes
    by a polynomial of :data:`POLY_ORDER` per axis and a body-frame accelerometer bias
    change (3 unknowns shared by the axes, through ``s_bias``).
    """
    lo_pad, hi_pad = -grid[0], grid[-1]
    total = np.zeros(grid.size)
    n_win = n_fix = dof = 0
    gaps = np.flatnonzero(np.diff(imu_t) > MAX_IMU_GAP_S)
    n_poly = POLY_ORDER + 1
    n_par = 3 * n_poly + 3
    t_start = max(t_fix[0], imu_t[0] + lo_pad)
    while t_start + WINDOW_S <= min(t_fix[-1], imu_t[-1] - hi_pad) + 1e-9:
        t_end = t_start + WINDOW_S
        sel = (t_fix >= t_start) & (t_fix < t_end)
        a, b = t_start - lo_pad, t_end + hi_pad
        has_gap = np.any((imu_t[gaps] < b) & (imu_t[gaps + 1] > a))
        t_start += 0.5 * WINDOW_S
        if sel.sum() < MIN_FIXES_PER_WINDOW or has_gap:
            continue
        tf, pf, sw = t_fix[sel], p_fix[sel], np.sqrt(w_fix[sel])
        tau = (tf - tf[0]) / WINDOW_S
        poly = np.column_stack([tau ** n for n in range(n_poly)])
        keep = np.ones(tf.size, bool)
        costs = np.empty(grid.size)
        for it, ds in enumerate((np.zeros(1), grid)):  # pass 0 at d = 0 finds outliers, pass 1 scans
            # the IMU path and its bias sensitivity at every (offset, fix): one interp per series
            tq = (tf[None, :] + np.asarray(ds)[:, None]).ravel()
            P = np.stack([np.interp(tq, imu_t, p_imu[:, ax]) for ax in range(3)], -1).reshape(len(ds), tf.size, 3)
            SB = np.stack([np.stack([np.interp(tq, imu_t, s_bias[:, ax, j]) for j in range(3)], -1)
                           for ax in range(3)], 1).reshape(len(ds), tf.size, 3, 3)  # (G, n, 3 axes, 3 bias)
            for g in range(len(ds)):
                r = pf - P[g]
                A = np.zeros((tf.size, 3, n_par))
                for ax in range(3):
                    A[:, ax, ax * n_poly:(ax + 1) * n_poly] = poly
                A[:, :, 3 * n_poly:] = SB[g]
                m = keep[:, None] * sw                            # (n, 3) whitening, outliers off
                Aw = (A * m[:, :, None]).reshape(-1, n_par)
                rw = (r * m).reshape(-1)
                coef, *_ = np.linalg.lstsq(Aw, rw, rcond=None)
                res = (r - np.einsum("nap,p->na", A, coef)) * sw
                cost = float(np.sum((res * keep[:, None]) ** 2))
                if it == 0:
                    keep = np.all(np.abs(res) <= OUTLIER_WHITENED, axis=1)
                else:
                    costs[g] = cost
            if it == 0 and keep.sum() < MIN_FIXES_PER_WINDOW:
                break
        else:
            total += costs
            n_win += 1
            n_fix += int(keep.sum())
            dof += 3 * int(keep.sum()) - n_par
    return total, n_win, n_fix, dof


def check_fix_clock(fixes: Sequence[Any], imu_t: np.ndarray, accel_body: np.ndarray, t_state: np.ndarray,
                    q_world_body_wxyz: np.ndarray, accel_bias: np.ndarray | None = None,
                    t_from: float | None = None) -> tuple[FixClockCheck | None, FaultEvent | None]:
    """Estimate the fixes' clock offset against the IMU's path shape (module docstring).

    Args:
        fixes: position fixes (``t`` capture stamp [s], ``p_world`` ENU [m], ``cov`` [m^2],
            (3,) diagonal or 3x3).
        imu_t, accel_body: the IMU stamps [s] and specific force, body FLU [m/s^2].
        t_state, q_world_body_wxyz, accel_bias: the run's final states: times [s],
            attitudes (wxyz) and accelerometer biases [m/s^2].
        t_from: fixes captured before this are not used [s] (the run's start-up, while its
            attitude is not known yet).

    Returns:
        (the check, or None when no window has enough fixes; a ``time_offset`` event when
        significant, else None).
    """
    imu_t = np.asarray(imu_t, float)
    t_state = np.asarray(t_state, float)
    if len(fixes) < MIN_FIXES_PER_WINDOW or imu_t.size < 2 or t_state.size < 2:
        return None, None
    if t_from is not None:
        fixes = [f for f in fixes if f.t >= t_from]
        if len(fixes) < MIN_FIXES_PER_WINDOW:
            return None, None
    order = np.argsort([f.t for f in fixes])
    fixes = [fixes[i] for i in order]
    t_fix = np.array([f.t for f in fixes], float)
    p_fix = np.array([np.asarray(f.p_world, float) for f in fixes])
    var = np.array([np.diag(c) if (c := np.asarray(f.cov, float)).shape == (3, 3) else c for f in fixes])
    w_fix = 1.0 / np.maximum(var, 1e-12)
    p_imu, s_bias = imu_shape(imu_t, np.asarray(accel_body, float), t_state,
                              np.asarray(q_world_body_wxyz, float),
                              None if accel_bias is None else np.asarray(accel_bias, float))
    lo, hi, step = GRID_S
    grid = np.arange(lo, hi + 0.5 * step, step)
    cost, n_win, n_fix, dof = _window_costs(t_fix, p_fix, w_fix, imu_t, p_imu, s_bias, grid)
    if n_win == 0:
        return None, None
    g = int(np.argmin(cost))
    d, curv = float(grid[g]), math.nan
    if 0 < g < grid.size - 1:
        c0, c1, c2 = cost[g - 1], cost[g], cost[g + 1]
        curv = (c0 - 2 * c1 + c2) / step ** 2
        if curv > 0:
            d = float(grid[g] + 0.5 * step * (c0 - c2) / (c0 - 2 * c1 + c2))
    scale = max(1.0, float(cost[g]) / max(dof, 1))
    sigma = math.sqrt(2.0 * scale / curv) if curv > 0 else math.inf
    dcost = float(cost[int(np.argmin(np.abs(grid)))] - cost[g]) / scale
    significant = bool(0 < g < grid.size - 1 and abs(d) > max(N_SIGMA * sigma, FLOOR_S) and dcost > MIN_DCOST)
    check = FixClockCheck(offset_s=d, sigma_s=sigma, significant=significant, windows=n_win, n_fixes=n_fix,
                          dcost=dcost)
    if not significant:
        return check, None
    return check, FaultEvent(kind="time_offset", t_start=float(t_fix[0]), t_end=float(t_fix[-1]),
                             count=n_fix, detail=f"fix clock offset {d:+.2f} +/- {sigma:.2f} s against the "
                                                 f"IMU (a fix stamped t was captured at t {d:+.2f} s; "
                                                 f"{n_win} windows, {n_fix} fixes)")


def check_run_fix_clock(fixes: Sequence[Any], imu_t: np.ndarray, accel_body: np.ndarray, t_state: np.ndarray,
                        q_world_body_wxyz: np.ndarray, accel_bias: np.ndarray,
                        online_t: Sequence[float] | None = None,
                        online_yaw_sigma: Sequence[float] = ()) -> FaultEvent | None:
    """:func:`check_fix_clock` on a finished run, its start-up left out: the ``time_offset``
    event, or None.

    The check integrates the IMU with the run's attitude, so the fixes of the first
    :data:`SKIP_START_S` and, for an online run (``online_t`` with its ``online_yaw_sigma``
    [rad], in the same order), those before the online yaw sigma first drops below
    :data:`YAW_KNOWN_DEG` are not used. It used to run only on runs without resets or
    gated fixes, because the then diverging filter's attitude "found" +/-2 s on clean
    flights; with the filter locked (``filter_bootstrap``) it runs on every run: 0 false
    alarms on 24 clean runs (6 families x 2 seeds, filter and iSAM2), the offset found on 6
    of the 8 figure-8 / aggressive-turn runs whose fixes were stamped 2 s late.
    """
    t_state = np.asarray(t_state, float)
    if t_state.size == 0:
        return None
    t_from = float(t_state[0]) + SKIP_START_S
    if online_t is not None and len(online_yaw_sigma):
        ys = np.asarray(online_yaw_sigma, float)
        known = np.flatnonzero(ys < math.radians(YAW_KNOWN_DEG))
        t_from = max(t_from, float(np.min(np.asarray(online_t, float)[known])) if known.size else math.inf)
    _, event = check_fix_clock(fixes, imu_t, accel_body, t_state, q_world_body_wxyz, accel_bias, t_from=t_from)
    return event
