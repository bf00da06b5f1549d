"""Error statistics on matched trajectories (pure functions on arrays).

Conventions: the position error of sample i is ``e_i = p_est_i - p_gt_i`` in
the world ENU frame [m]. Formulas are written out in docs/evaluation.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

# SatLoc's success threshold [m].
SUCCESS_THRESHOLD_M = 25.0


@dataclass(frozen=True)
class ErrorStats:
    """Statistics of the error norms ``||e_i||`` [m]."""

    rmse: float
    mean: float
    median: float
    max: float


def error_stats(err: np.ndarray) -> ErrorStats:
    """RMSE, mean, median and max of the norms of (N, 3) errors [m]."""
    norms = np.linalg.norm(np.asarray(err, dtype=float).reshape(-1, 3), axis=1)
    return ErrorStats(rmse=float(np.sqrt(np.mean(norms ** 2))), mean=float(np.mean(norms)),
                      median=float(np.median(norms)), max=float(np.max(norms)))


def per_axis_rmse(err: np.ndarray) -> np.ndarray:
    """(3,) RMSE of each error component [m]."""
    return np.sqrt(np.mean(np.asarray(err, dtype=float) ** 2, axis=0))


def per_axis_mean_abs(err: np.ndarray) -> np.ndarray:
    """(3,) mean absolute value of each error component [m]."""
    return np.mean(np.abs(np.asarray(err, dtype=float)), axis=0)


def success_rate(p_gt: np.ndarray, err_norm: np.ndarray,
                 threshold: float = SUCCESS_THRESHOLD_M) -> float:
    """Share of the ground-truth path length flown with error below ``threshold``.

    SatLoc: "the percentage of the total trajectory length occupied by
    segments where the localization error remains below a preset threshold".
    Segment i -> i+1 of the matched ground-truth path counts when the error
    is strictly below ``threshold`` at both of its ends.

    Args:
        p_gt: (N, 3) matched ground-truth positions, in time order [m].
        err_norm: (N,) position error norms at those samples [m].
        threshold: error threshold [m].

    Returns:
        The rate in [0, 1]; NaN when the path has zero length (hovering).
    """
    p_gt = np.asarray(p_gt, dtype=float)
    err_norm = np.asarray(err_norm, dtype=float)
    seg = np.linalg.norm(np.diff(p_gt, axis=0), axis=1)
    total = float(np.sum(seg))
    if total <= 0.0:
        return float("nan")
    good = (err_norm[:-1] < threshold) & (err_norm[1:] < threshold)
    return float(np.sum(seg[good]) / total)


def integrated_squared_error(t: np.ndarray, err: np.ndarray) -> np.ndarray:
    """VAL paper's per-axis integrated squared error ``ε = Σ_{i=0}^{N-2} Δ_i² Δt_i``.

    ``Δ_i`` is the error component at sample i and ``Δt_i = t_{i+1} - t_i``
    (a left Riemann sum of the squared error over time; the last sample only
    closes the final interval).

    Args:
        t: (N,) times [s]. err: (N, 3) errors [m].

    Returns:
        (3,) ε for x, y, z [m² s].
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(err, dtype=float)
    dt = np.diff(t)
    return np.sum(err[:-1] ** 2 * dt[:, None], axis=0)


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error over a fixed time delta.

    Attributes:
        delta: nominal time delta [s].
        n_pairs: number of (i, j) pairs used.
        trans_rmse: RMSE of the relative translation error [m].
        rot_rmse_deg: RMSE of the relative rotation error angle [deg].
    """

    delta: float
    n_pairs: int
    trans_rmse: float
    rot_rmse_deg: float


def rpe_pairs(t: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j): j is the first sample at least ``delta`` after i.

    Pairs whose actual spacing exceeds 1.5 ``delta`` (they straddle a gap) are
    left out.
    """
    t = np.asarray(t, dtype=float)
    if delta <= 0:
        raise ValueError(f"RPE delta must be positive, got {delta}")
    j = np.searchsorted(t, t + delta - 1e-9, side="left")
    i = np.arange(t.size)
    ok = j < t.size
    i, j = i[ok], j[ok]
    ok = (t[j] - t[i]) <= 1.5 * delta
    return i[ok], j[ok]


def relative_pose_error(t: np.ndarray, p_est: np.ndarray, r_est: Rotation,
                        p_gt: np.ndarray, r_gt: Rotation, delta: float = 1.0) -> RpeResult:
    """Translational and rotational RPE over ``delta`` seconds.

    For each pair (i, j) the relative motions are ``gt_i^-1 gt_j`` and
    ``est_i^-1 est_j`` (poses world_T_body). The translational error is
    ``||(gt_i^-1 gt_j).t - (est_i^-1 est_j).t||`` (the relative translation
    ``R_i^T (p_j - p_i)`` expressed in body frame i), the rotational error is
    the angle of ``(gt_i^-1 gt_j)^-1 (est_i^-1 est_j)``.

    Args:
        t: (N,) matched times [s].
        p_est, p_gt: (N, 3) positions [m]. r_est, r_gt: world_R_body stacks.
        delta: time delta [s].

    Returns:
        :class:`RpeResult` (RMSE values NaN when no pair exists).
    """
    i, j = rpe_pairs(t, delta)
    if i.size == 0:
        return RpeResult(delta, 0, float("nan"), float("nan"))
    p_est = np.asarray(p_est, dtype=float)
    p_gt = np.asarray(p_gt, dtype=float)
    rel_t_est = r_est[i].inv().apply(p_est[j] - p_est[i])
    rel_t_gt = r_gt[i].inv().apply(p_gt[j] - p_gt[i])
    rel_r_est = r_est[i].inv() * r_est[j]
    rel_r_gt = r_gt[i].inv() * r_gt[j]
    e_t = np.linalg.norm(rel_t_gt - rel_t_est, axis=1)
    e_r = np.degrees((rel_r_gt.inv() * rel_r_est).magnitude())
    return RpeResult(delta, int(i.size), float(np.sqrt(np.mean(e_t ** 2))),
                     float(np.sqrt(np.mean(e_r ** 2))))


@dataclass(frozen=True)
class NeesResult:
    """Position NEES (3 degrees of freedom).

    Attributes:
        n: samples with a covariance.
        mean: mean NEES (3 for a consistent estimator).
        share_in_bounds: share of samples whose NEES lies inside the
            two-sided 95 % chi²(3) interval ``bounds``.
        bounds: (lower, upper) 95 % chi²(3) interval for one sample.
        mean_bounds: (lower, upper) 95 % interval for the mean of ``n``
            independent samples, ``chi²_{3n}(0.025, 0.975) / n``.
    """

    n: int
    mean: float
    share_in_bounds: float
    bounds: tuple[float, float]
    mean_bounds: tuple[float, float]


def nees_values(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``e_i^T P_i^-1 e_i`` for (N, 3) errors and (N, 3, 3) covariances."""
    err = np.asarray(err, dtype=float)
    cov = np.asarray(cov, dtype=float)
    sol = np.linalg.solve(cov, err[..., None])[..., 0]
    return np.einsum("ni,ni->n", err, sol)


def nees(err: np.ndarray, cov: np.ndarray, dof: int = 3, confidence: float = 0.95) -> NeesResult:
    """Position NEES statistics.

    Args:
        err: (N, 3) position errors [m]. cov: (N, 3, 3) covariances [m²].
        dof: degrees of freedom (3 for position).
        confidence: two-sided confidence of the bounds.

    Returns:
        :class:`NeesResult`.
    """
    values = nees_values(err, cov)
    n = int(values.size)
    lo_q, hi_q = (1.0 - confidence) / 2.0, 1.0 - (1.0 - confidence) / 2.0
    bounds = (float(chi2.ppf(lo_q, dof)), float(chi2.ppf(hi_q, dof)))
    if n == 0:
        return NeesResult(0, float("nan"), float("nan"), bounds, (float("nan"), float("nan")))
    mean_bounds = (float(chi2.ppf(lo_q, dof * n) / n), float(chi2.ppf(hi_q, dof * n) / n))
    inside = (values >= bounds[0]) & (values <= bounds[1])
    return NeesResult(n, float(np.mean(values)), float(np.mean(inside)), bounds, mean_bounds)
