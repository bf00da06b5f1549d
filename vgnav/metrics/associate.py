"""Time association of an estimate with ground truth.

Ground truth is interpolated at the estimate's times (linear position and
velocity, slerp attitude, via :meth:`Trajectory.interpolate`). Estimate samples
outside the ground truth's time span, or inside a ground-truth gap longer than
``max_gap``, are dropped and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgnav.errors import VgnavError
from vgnav.trajectory import Trajectory

# Times closer than this count as equal [s]. Absolute float seconds near 1.4e9
# (EuRoC clocks) resolve ~0.24 µs, so 1 µs absorbs rounding, nothing more.
TIME_TOL = 1e-6


@dataclass(frozen=True)
class Association:
    """Matched estimate / ground-truth samples.

    Attributes:
        est: the kept estimate samples (optional fields such as ``cov_p`` kept).
        gt: ground truth interpolated at ``est.t`` (no covariance).
        index: (M,) indices of the kept samples in the original estimate.
        n_outside: estimate samples dropped for lying outside the GT span.
        n_gap: estimate samples dropped for lying in a GT gap > ``max_gap``.
    """

    est: Trajectory
    gt: Trajectory
    index: np.ndarray
    n_outside: int
    n_gap: int

    @property
    def n_dropped(self) -> int:
        """All dropped estimate samples."""
        return self.n_outside + self.n_gap


def associate(est: Trajectory, gt: Trajectory, max_gap: float | None = None,
              min_matched: int = 2) -> Association:
    """Match every estimate sample with ground truth interpolated at its time.

    Args:
        est: estimated trajectory.
        gt: ground-truth trajectory (same clock as ``est``).
        max_gap: drop an estimate time whose bracketing GT samples are more
            than this far apart [s]; ``None`` or ``inf`` disables the guard.
            A time that coincides with a GT sample (within 1 µs) is always kept.
        min_matched: raise when fewer samples match.

    Returns:
        The :class:`Association`.

    Raises:
        VgnavError: fewer than ``min_matched`` estimate samples matched.
    """
    n_gt = len(gt)
    te = est.t
    if n_gt == 0 or len(est) == 0:
        inside = np.zeros(len(est), dtype=bool)
    else:
        inside = (te >= gt.t[0] - TIME_TOL) & (te <= gt.t[-1] + TIME_TOL)
    keep = inside.copy()
    if max_gap is not None and np.isfinite(max_gap) and inside.any():
        tq = np.clip(te[inside], gt.t[0], gt.t[-1])
        hi = np.clip(np.searchsorted(gt.t, tq, side="left"), 0, n_gt - 1)
        lo = np.clip(hi - 1, 0, n_gt - 1)
        on_sample = ((np.abs(gt.t[hi] - tq) <= TIME_TOL)
                     | (np.abs(gt.t[lo] - tq) <= TIME_TOL))
        gap_ok = on_sample | (gt.t[hi] - gt.t[lo] <= max_gap)
        keep[np.flatnonzero(inside)] = gap_ok
    n_outside = int(np.sum(~inside))
    n_gap = int(np.sum(inside & ~keep))
    index = np.flatnonzero(keep)
    if index.size < min_matched:
        span = (f"[{gt.t[0]:.6f}, {gt.t[-1]:.6f}] s" if n_gt else "(empty)")
        est_span = (f"[{te[0]:.6f}, {te[-1]:.6f}] s" if len(est) else "(empty)")
        raise VgnavError(
            f"only {index.size} of {len(est)} estimate poses match the ground truth "
            f"(need at least {min_matched}): {n_outside} lie outside its time span {span}"
            f" (estimate spans {est_span}), {n_gap} fall in gaps longer than "
            f"max_gap={max_gap} s; are both files on the same clock?")
    est_m = est.select(index)
    gt_m = gt.interpolate(np.clip(est_m.t, gt.t[0], gt.t[-1]))
    gt_m = Trajectory(t=est_m.t, p=gt_m.p, q_wxyz=gt_m.q_wxyz, v=gt_m.v)
    return Association(est=est_m, gt=gt_m, index=index, n_outside=n_outside, n_gap=n_gap)
