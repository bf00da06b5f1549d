"""Pure fault detectors for the estimator driver (numpy / scipy only, no gtsam).

Each detector takes plain arrays or measurement objects on the estimator clock
(float seconds) and returns cleaned data and / or a
:class:`~vgnav.estimation.health.FaultEvent` whose ``fault_<kind>`` flag the
health track puts on the states it spans. The rules, their thresholds, where the
thresholds come from and what breaks them are in docs/faults.md; each function's
docstring repeats its own.

Detectors (repro case of shared/repro/faults-2026-12-20.sh, causal or batch, event kind):

* :func:`drop_duplicate_fixes` - B2, one fix written 10 times; batch; ``duplicate_fix``.
* :func:`find_frozen_fixes` - a receiver repeating itself; batch; ``fix_frozen`` (report only).
* :func:`split_fixes_outside` - B9d, fixes before the first IMU sample; batch; ``fix_outside_imu``.
* :func:`estimate_time_offset`, :func:`scan_time_offset` - B8, fix stamps 2 s late; batch;
  ``time_offset`` (:func:`time_offset_event`).
* :class:`BaroStepDetector` - B7, a +50 m barometer step; causal; ``baro``.
* :func:`find_baro_steps` - B7; batch; ``baro``.
* :class:`ResetMonitor` - chi-square gate with a timeout reset; causal; ``fix_rejected``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence, TypeVar

import numpy as np

from vgnav.estimation.health import FaultEvent, Innovation

if TYPE_CHECKING:  # pragma: no cover - typing only
    from vgnav.estimation.measurements import PositionFix  # noqa: F401

__all__ = [
    "DUPLICATE_RTOL", "DUPLICATE_TIME_TOL_S",
    "drop_duplicate_fixes", "find_frozen_fixes", "split_fixes_outside",
    "TimeOffsetEstimate", "estimate_time_offset", "scan_time_offset", "time_offset_event",
    "BaroStepConfig", "StepEvent", "BaroStepDetector", "find_baro_steps",
    "Decision", "ResetMonitor",
]

F = TypeVar("F")


# ============================================================ duplicate / frozen fixes

#: Two positions are "the same" when they differ by at most this, relative to max(1 m, |p|).
DUPLICATE_RTOL = 1e-9
#: Two capture times are "the same" when they differ by at most this [s] (1 ns, the file resolution).
DUPLICATE_TIME_TOL_S = 1e-9


def _same_position(a: np.ndarray, b: np.ndarray, rtol: float) -> bool:
    scale = max(1.0, float(np.max(np.abs(a))), float(np.max(np.abs(b))))
    return bool(np.max(np.abs(a - b)) <= rtol * scale)


def _arrival(f: Any) -> float:
    a = getattr(f, "arrival", None)
    return float(f.t) if a is None else float(a)


def _times_text(times: Sequence[float], limit: int = 5) -> str:
    u = sorted(set(round(float(x), 6) for x in times))
    s = ", ".join(f"{x:.3f}" for x in u[:limit])
    return s + (f", ... ({len(u)} in all)" if len(u) > limit else "")


def drop_duplicate_fixes(fixes: Sequence[F], *, rtol: float = DUPLICATE_RTOL,
                         time_tol_s: float = DUPLICATE_TIME_TOL_S) -> tuple[list[F], FaultEvent | None]:
    """Drop fixes that repeat an earlier fix: same capture time and same position.

    Rule: fix *j* is a duplicate of fix *i* when ``|t_j - t_i| <= time_tol_s`` (1 ns: the
    stamps' resolution) and every coordinate of ``p_world`` agrees within
    ``rtol * max(1 m, |p|_inf)`` (1e-9: far below any receiver noise, far above float
    round-off of a copied row). Of each set of duplicates the fix that arrives first is
    kept (ties: the first in the list); covariances, lever arms and arrivals of the
    others are ignored. The kept fixes come back in their input order.

    Why: the estimator treats every fix as independent information. Case B2 (one fix
    written 10 times) counted one measurement as ten: NEES 0.87 -> 7.9.

    Not a duplicate (kept): two fixes at the same time with *different* positions (two
    receivers, or a conflicting source: the gate / robust kernel deals with those), and
    the same position at *different* times (a frozen receiver or a hovering vehicle:
    see :func:`find_frozen_fixes`, which only reports). What breaks it: a source that
    re-sends a fix with a re-rounded position (e.g. through a lat/lon text format with
    fewer digits) differs by more than 1e-9 and is not caught.

    Args:
        fixes: objects with ``t`` [s] and ``p_world`` (3,) [m] (:class:`PositionFix`);
            an ``arrival`` attribute is used when present.
    Returns:
        ``(kept, event)``; event: kind ``duplicate_fix`` over the capture times of the
        dropped fixes (first to last), count = fixes dropped; None when none was dropped.
    """
    n = len(fixes)
    if n < 2:
        return list(fixes), None
    t = np.array([float(f.t) for f in fixes])
    p = np.array([np.asarray(f.p_world, float).reshape(3) for f in fixes])
    arr = np.array([_arrival(f) for f in fixes])
    order = np.lexsort((np.arange(n), arr, t))  # by t, then arrival, then input position
    dropped = np.zeros(n, bool)
    for a in range(n):
        i = order[a]
        b = a - 1
        while b >= 0 and t[i] - t[order[b]] <= time_tol_s:
            j = order[b]
            if not dropped[j] and _same_position(p[i], p[j], rtol):
                dropped[i] = True
                break
            b -= 1
    if not dropped.any():
        return list(fixes), None
    kept = [f for f, d in zip(fixes, dropped) if not d]
    td = t[dropped]
    nd = int(dropped.sum())
    ev = FaultEvent(kind="duplicate_fix", t_start=float(td.min()), t_end=float(td.max()), count=nd,
                    detail=f"{nd} duplicate fix(es) dropped (same capture time and position as an "
                           f"earlier fix) at t = {_times_text(td)} s")
    return kept, ev


def find_frozen_fixes(fixes: Sequence[Any], *, min_run: int = 3,
                      rtol: float = DUPLICATE_RTOL) -> FaultEvent | None:
    """Report runs of ``min_run`` or more consecutive fixes (capture order) at distinct
    times with bit-identical positions (within ``rtol``, as :func:`drop_duplicate_fixes`).

    Report only, nothing is dropped: a receiver that froze and repeats its last solution
    looks exactly like a hovering vehicle whose receiver quantises its output (or a
    deterministic map matcher on identical frames). Telling them apart needs the vehicle's
    motion; the driver may down-weight the run when its own estimate says the vehicle moved
    by more than the fix sigma. Call it on the fixes :func:`drop_duplicate_fixes` kept.

    Returns:
        kind ``fix_frozen`` from the first to the last fix of the runs, count = fixes in
        runs; None when there is no run.
    """
    if min_run < 2:
        raise ValueError("min_run must be >= 2")
    fs = sorted(fixes, key=lambda f: float(f.t))
    runs: list[list[float]] = []
    cur: list[float] = []
    prev_p: np.ndarray | None = None
    prev_t = -math.inf
    for f in fs:
        tf = float(f.t)
        pf = np.asarray(f.p_world, float).reshape(3)
        if prev_p is not None and tf - prev_t > DUPLICATE_TIME_TOL_S and _same_position(pf, prev_p, rtol):
            cur.append(tf)
        else:
            if len(cur) >= min_run:
                runs.append(cur)
            cur = [tf]
        prev_p, prev_t = pf, tf
    if len(cur) >= min_run:
        runs.append(cur)
    if not runs:
        return None
    count = sum(len(r) for r in runs)
    return FaultEvent(kind="fix_frozen", t_start=runs[0][0], t_end=runs[-1][-1], count=count,
                      detail=f"{len(runs)} run(s) of identical fix positions at distinct times "
                             f"({count} fixes, longest {max(len(r) for r in runs)}), from t = "
                             f"{runs[0][0]:.3f} s; kept (a frozen receiver or a hovering vehicle)")


# ============================================================ fixes outside the IMU span

def split_fixes_outside(fixes: Sequence[F], t_imu_first: float,
                        t_imu_last: float) -> tuple[list[F], FaultEvent | None]:
    """Keep the fixes captured within ``[t_imu_first, t_imu_last]``; skip and count the others.

    Rule: a fix whose capture time ``t`` is before the first or after the last IMU sample
    cannot be attached to a state (there is no IMU to predict to it); case B9d (two fixes
    1 and 2 s before the first IMU sample) crashed with "IMU buffer [0.0, 3.485] does not
    cover [-2.0, -1.0]". Bounds are inclusive; no tolerance (the timeline needs the IMU to
    cover the capture time exactly).

    Returns:
        ``(inside, event)`` with ``inside`` in input order; event: kind ``fix_outside_imu``
        from the earliest to the latest skipped capture time (with skips at *both* ends
        that interval spans the flight: the detail gives the count on each side), count =
        fixes skipped; None when every fix is inside.
    """
    lo, hi = float(t_imu_first), float(t_imu_last)
    if not hi >= lo:
        raise ValueError(f"t_imu_last ({hi}) must be >= t_imu_first ({lo})")
    inside: list[F] = []
    before: list[float] = []
    after: list[float] = []
    for f in fixes:
        tf = float(f.t)
        if tf < lo:
            before.append(tf)
        elif tf > hi:
            after.append(tf)
        else:
            inside.append(f)
    skipped = before + after
    if not skipped:
        return inside, None
    ev = FaultEvent(kind="fix_outside_imu", t_start=min(skipped), t_end=max(skipped), count=len(skipped),
                    detail=f"{len(skipped)} fix(es) captured outside the IMU span [{lo:.3f}, {hi:.3f}] s "
                           f"skipped ({len(before)} before, {len(after)} after; t = {_times_text(skipped)} s)")
    return inside, ev


# ============================================================ fix clock offset

@dataclass(frozen=True)
class TimeOffsetEstimate:
    """Estimated clock offset of the fixes.

    Model: the fix stamped ``t_k`` was captured at ``t_k + offset_s``:
    ``p_fix_k = p_true(t_k + offset_s) + noise``. Fixes stamped 2 s late (case B8) give
    ``offset_s = -2``; correct them with ``t_k + offset_s``.

    Attributes:
        offset_s: the estimate [s].
        sigma_s: its standard deviation [s], scaled up by the fit's whitened residual RMS
            when that exceeds 1; inf when not observable (excitation below the minimum, or
            too few fixes).
        significant: ``|offset_s| > max(n_sigma * sigma_s, floor_s)`` (and converged).
        n_fixes: fixes used.
        iterations: Gauss-Newton iterations.
        converged: the last step was below the tolerance.
        chi2_dof: whitened residual sum of squares per degree of freedom at the estimate.
        excitation_mps: RMS of the trajectory velocity about what the bias term absorbs
            (about its mean for ``bias_order=0``), weighted by the fix information [m/s]:
            how much the velocity changed while the fixes were taken.
        grid, grid_cost: the scanned offsets and their robust cost (scan only).
    """

    offset_s: float
    sigma_s: float
    significant: bool
    n_fixes: int = 0
    iterations: int = 0
    converged: bool = False
    chi2_dof: float = math.nan
    excitation_mps: float = 0.0
    grid: np.ndarray | None = field(default=None, compare=False, repr=False)
    grid_cost: np.ndarray | None = field(default=None, compare=False, repr=False)


def _fix_weights(sigma_fix: Any, n: int) -> np.ndarray:
    """(n, 3, 3) information matrices from (n,) sigma, (n, 3) per-axis sigma or (n, 3, 3) cov."""
    s = np.asarray(sigma_fix, float)
    if s.ndim == 0:
        s = np.full(n, float(s))
    if s.shape == (n,):
        cov = (s ** 2)[:, None, None] * np.eye(3)
    elif s.shape == (n, 3):
        cov = np.einsum("na,ab->nab", s ** 2, np.eye(3))
    elif s.shape == (n, 3, 3):
        cov = 0.5 * (s + np.swapaxes(s, 1, 2))
    else:
        raise ValueError(f"sigma_fix must be a scalar, (N,), (N, 3) or (N, 3, 3); got {s.shape} for N = {n}")
    if not np.all(np.isfinite(cov)):
        raise ValueError("sigma_fix must be finite")
    return np.linalg.inv(cov)


def _quad(r: np.ndarray, W: np.ndarray) -> np.ndarray:
    """(n,) r_n' W_n r_n."""
    return np.einsum("na,na->n", r, np.matmul(W, r[:, :, None])[:, :, 0])


def _interp3(tq: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(tq, t, x[:, a]) for a in range(3)], axis=1)


class _OffsetProblem:
    """Residuals r_k(delta, c) = p_fix_k - p_traj(t_k + delta) - sum_j c_j tau_k^j (c_j in R^3)."""

    def __init__(self, t_fix: Any, p_fix: Any, sigma_fix: Any, t_traj: Any, p_traj: Any, v_traj: Any,
                 bias_order: int, huber_k: float | None, prior_sigma_s: float) -> None:
        self.t = np.asarray(t_fix, float).reshape(-1)
        n = self.t.size
        self.p = np.asarray(p_fix, float).reshape(n, 3)
        self.W = _fix_weights(sigma_fix, n)
        self.tt = np.asarray(t_traj, float).reshape(-1)
        m = self.tt.size
        self.pt = np.asarray(p_traj, float).reshape(m, 3)
        self.vt = np.asarray(v_traj, float).reshape(m, 3)
        if m < 2 or np.any(np.diff(self.tt) <= 0):
            raise ValueError("t_traj must hold at least 2 strictly increasing times")
        if not (np.all(np.isfinite(self.t)) and np.all(np.isfinite(self.p)) and np.all(np.isfinite(self.pt))
                and np.all(np.isfinite(self.vt))):
            raise ValueError("fix and trajectory arrays must be finite")
        if bias_order < -1:
            raise ValueError("bias_order must be -1 (none), 0 (constant) or more (polynomial)")
        self.order = bias_order
        self.huber_k = huber_k
        self.prior_info = 0.0 if not math.isfinite(prior_sigma_s) else 1.0 / prior_sigma_s ** 2
        mid = 0.5 * (self.t.min() + self.t.max()) if n else 0.0
        half = max(0.5 * (self.t.max() - self.t.min()), 1.0) if n else 1.0
        tau = (self.t - mid) / half
        self.basis = np.stack([tau ** j for j in range(bias_order + 1)], axis=1) if bias_order >= 0 \
            else np.zeros((n, 0))
        self.P = 1 + 3 * (bias_order + 1)

    def inside(self, delta: float) -> np.ndarray:
        tq = self.t + delta
        return (tq >= self.tt[0]) & (tq <= self.tt[-1])

    def _B(self, mask: np.ndarray) -> np.ndarray:
        """(n, 3, 3(m+1)) bias design of the masked fixes."""
        b = self.basis[mask]
        return np.einsum("nj,ab->najb", b, np.eye(3)).reshape(b.shape[0], 3, -1)

    def raw(self, delta: float, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tq = self.t[mask] + delta
        return self.p[mask] - _interp3(tq, self.tt, self.pt), _interp3(tq, self.tt, self.vt)

    def robust_w(self, r: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e2 = _quad(r, W)
        e = np.sqrt(np.maximum(e2, 0.0))
        if self.huber_k is None:
            return np.ones_like(e), e2
        w = np.where(e <= self.huber_k, 1.0, self.huber_k / np.maximum(e, 1e-300))
        return w, e2

    def rho(self, e2: np.ndarray) -> np.ndarray:
        """Huber loss of the whitened residual norm (x2, so it equals e^2 inside the kernel)."""
        if self.huber_k is None:
            return e2
        e = np.sqrt(e2)
        k = self.huber_k
        return np.where(e <= k, e2, 2.0 * k * e - k * k)

    def profile_cost(self, delta: float, mask: np.ndarray, irls: int = 3,
                     _cache: dict[str, np.ndarray] | None = None) -> float:
        """Robust cost at ``delta`` with the bias fitted (IRLS); ``_cache`` holds the
        mask's constant products across calls."""
        r0, _ = self.raw(delta, mask)
        W = self.W[mask]
        if self.order < 0:
            return float(self.rho(_quad(r0, W)).sum())
        c = _cache if _cache is not None else {}
        if "BtW" not in c:
            B = self._B(mask)
            c["B"] = B
            c["BtW"] = np.matmul(np.swapaxes(B, 1, 2), W)
            c["BtWB"] = np.matmul(c["BtW"], B)
        B, BtW, BtWB = c["B"], c["BtW"], c["BtWB"]
        w = np.ones(r0.shape[0])
        BtWr = np.matmul(BtW, r0[:, :, None])[:, :, 0]
        r = r0
        for _ in range(irls + 1):
            M = np.tensordot(w, BtWB, axes=1)
            g = w @ BtWr
            coef = np.linalg.lstsq(M, g, rcond=None)[0]
            r = r0 - np.matmul(B, coef)
            w, _ = self.robust_w(r, W)
        return float(self.rho(_quad(r, W)).sum())

    def gauss_newton(self, delta0: float, max_iter: int, tol_s: float, max_step_s: float,
                     bounds: tuple[float, float] = (-math.inf, math.inf)) -> dict[str, Any]:
        """Iterate from ``delta0``; the result's H is the information at the final point."""
        delta = float(delta0)
        c = np.zeros(self.P - 1)
        out: dict[str, Any] = dict(delta=delta, H=None, it=0, converged=False, n_used=0, chi2_dof=math.nan,
                                   excitation=0.0, at_bound=False)
        converged = False
        for it in range(max_iter + 1):
            mask = self.inside(delta)
            n_used = int(mask.sum())
            out.update(delta=delta, it=it, n_used=n_used)
            if n_used * 3 <= self.P:
                out.update(H=None, converged=False)
                return out
            r0, v = self.raw(delta, mask)
            W = self.W[mask]
            B = self._B(mask)
            r = r0 - np.matmul(B, c) if self.P > 1 else r0
            w, e2 = self.robust_w(r, W)
            J = np.concatenate([-v[:, :, None], -B], axis=2)          # d r / d theta
            JtW = np.matmul(np.swapaxes(J, 1, 2), W) * w[:, None, None]
            H = np.matmul(JtW, J).sum(axis=0)
            g = np.matmul(JtW, r[:, :, None])[:, :, 0].sum(axis=0)
            # information on delta from the data alone, the bias eliminated -> excitation [m/s]
            info = H[0, 0]
            if self.P > 1:
                info -= float(H[0, 1:] @ np.linalg.lstsq(H[1:, 1:], H[1:, 0], rcond=None)[0])
            norm = float((w * np.trace(W, axis1=1, axis2=2)).sum() / 3.0)
            out["excitation"] = math.sqrt(max(info, 0.0) / norm) if norm > 0 else 0.0
            H[0, 0] += self.prior_info
            g[0] += self.prior_info * delta
            out.update(H=H, chi2_dof=float((w * e2).sum() / max(3 * n_used - self.P, 1)), converged=converged)
            if it == max_iter or converged:
                break
            step = -np.linalg.lstsq(H, g, rcond=None)[0]
            d = float(np.clip(step[0], -max_step_s, max_step_s))
            new = min(max(delta + d, bounds[0]), bounds[1])
            d = new - delta
            scale = d / step[0] if step[0] != 0 else 1.0
            delta = new
            c = c + scale * step[1:]
            out["at_bound"] = delta in bounds
            if abs(d) < tol_s:
                converged = True   # one more pass evaluates H at the final point
        return out


def _finish(res: dict[str, Any], *, n_sigma: float, floor_s: float, min_excitation_mps: float,
            **extra: Any) -> TimeOffsetEstimate:
    sigma = math.inf
    H = res["H"]
    chi2_dof = res["chi2_dof"]
    if H is not None and res["excitation"] >= min_excitation_mps:
        try:
            cov = np.linalg.inv(H)
            if np.isfinite(cov[0, 0]) and cov[0, 0] > 0:
                sigma = math.sqrt(cov[0, 0]) * math.sqrt(max(1.0, chi2_dof if math.isfinite(chi2_dof) else 1.0))
        except np.linalg.LinAlgError:
            sigma = math.inf
    delta = float(res["delta"])
    converged = bool(res["converged"]) and not res["at_bound"]
    significant = bool(converged and math.isfinite(sigma) and abs(delta) > max(n_sigma * sigma, floor_s))
    return TimeOffsetEstimate(offset_s=delta, sigma_s=float(sigma), significant=significant,
                              n_fixes=int(res["n_used"]), iterations=int(res["it"]), converged=converged,
                              chi2_dof=float(chi2_dof), excitation_mps=float(res["excitation"]), **extra)


def estimate_time_offset(t_fix: Any, p_fix: Any, sigma_fix: Any, t_traj: Any, p_traj: Any, v_traj: Any, *,
                         offset0: float = 0.0, bias_order: int = 0, huber_k: float | None = 3.5,
                         prior_sigma_s: float = 10.0, n_sigma: float = 4.0, floor_s: float = 0.1,
                         min_excitation_mps: float = 1.0, max_iter: int = 50, tol_s: float = 1e-4,
                         max_step_s: float = 0.5) -> TimeOffsetEstimate:
    """Clock offset of the fixes against a trajectory, by Gauss-Newton from ``offset0``.

    Model: ``p_fix_k = p_traj(t_k + delta) + b(t_k) + n_k``, ``n_k ~ N(0, Sigma_k)``, with
    ``b`` a polynomial of degree ``bias_order`` in time (0: a constant position offset of
    the trajectory against the fixes; -1: none; 1: offset and drift). Linearised,
    ``r_k = p_fix_k - p_traj(t_k) ~ v(t_k) delta + b``; each iteration re-interpolates the
    trajectory at ``t_k + delta`` and solves for ``[delta, b]`` jointly (the brief's
    ``delta += sum v'W r / sum v'W v``, with ``b`` eliminated). ``W_k = Sigma_k^-1``; a
    Huber kernel at ``huber_k`` whitened units down-weights outlier fixes; a weak prior
    ``N(0, prior_sigma_s^2)`` keeps ``delta`` defined when the data say nothing.

    Observability: an offset shows only as ``v * delta``. With the bias term, a constant
    ``v * delta`` is indistinguishable from a position error of the trajectory, so the
    offset is observable only while the vehicle moves *and accelerates* (turns, speed
    changes): ``excitation_mps`` measures it (RMS velocity about its mean, for
    ``bias_order=0``). Below ``min_excitation_mps`` (1 m/s: velocity changes that small are
    within an IMU-driven trajectory's own velocity error, so they cannot date the fixes)
    ``sigma_s`` is inf and nothing is significant; on a straight constant-velocity path the
    excitation is ~0. With ``bias_order=1`` a constant acceleration is absorbed too; use
    ``bias_order=-1`` only when the trajectory has an absolute reference independent of the
    fixes (otherwise it was initialised from them and shares their offset).
    The trajectory is an IMU-driven estimate (e.g. the estimator's own output): its errors
    are absorbed into the estimate, and an estimate fitted *to the offset fixes* has
    already moved towards them, which shrinks the apparent offset (re-run after
    correcting, or use a dead-reckoned stretch). Hence the generous significance test:
    significant when ``|delta| > max(n_sigma * sigma_s, floor_s)`` (4 sigma, 0.1 s).

    Gauss-Newton from 0 converged for offsets up to 3 s on a 150 m figure-8 but stopped
    short on the simulator's survey in 2 of 10 seeds at -2 s (the residuals, 24 m at 12
    m/s, are far outside the linearisation); use :func:`scan_time_offset` when the offset
    may exceed about a second.

    Args:
        t_fix: (N,) fix stamps [s]. p_fix: (N, 3) [m]. sigma_fix: (N,) isotropic sigma,
            (N, 3) per-axis sigma [m] or (N, 3, 3) covariance [m^2] (or a scalar).
        t_traj: (M,) strictly increasing [s]; p_traj, v_traj: (M, 3) [m], [m/s], linearly
            interpolated. Fixes with ``t_k + delta`` outside ``t_traj`` are not used.
        offset0: start [s]. bias_order: see above. huber_k: None for plain least squares.
        n_sigma, floor_s: significance test. max_iter, tol_s, max_step_s: iteration control.
    """
    prob = _OffsetProblem(t_fix, p_fix, sigma_fix, t_traj, p_traj, v_traj, bias_order, huber_k, prior_sigma_s)
    res = prob.gauss_newton(offset0, max_iter, tol_s, max_step_s)
    return _finish(res, n_sigma=n_sigma, floor_s=floor_s, min_excitation_mps=min_excitation_mps)


def scan_time_offset(t_fix: Any, p_fix: Any, sigma_fix: Any, t_traj: Any, p_traj: Any, v_traj: Any, *,
                     lo_s: float = -3.0, hi_s: float = 3.0, step_s: float = 0.05, refine: bool = True,
                     bias_order: int = 0, huber_k: float | None = 3.5, prior_sigma_s: float = 10.0,
                     n_sigma: float = 4.0, floor_s: float = 0.1, min_excitation_mps: float = 1.0,
                     max_iter: int = 50, tol_s: float = 1e-4) -> TimeOffsetEstimate:
    """Clock offset by a grid search over ``[lo_s, hi_s]`` (step ``step_s``), then Gauss-Newton.

    At each grid offset the robust (Huber) cost of the fixes against the trajectory
    re-interpolated at ``t_k + delta`` is evaluated with the bias term fitted (a profile
    cost); only fixes with ``t_k + delta`` inside the trajectory for *every* grid offset
    are used, so the costs compare. The best grid offset starts
    :func:`estimate_time_offset` (``refine``), which gives the final value and sigma;
    without ``refine`` the grid best is returned with the sigma at that point. This
    escapes the local minima that a large offset (2 s at 10 m/s = 20 m, B8) gives the
    linearisation. Same model, observability and significance test as
    :func:`estimate_time_offset`; ``grid`` / ``grid_cost`` hold the scan.
    """
    if not (hi_s > lo_s and step_s > 0):
        raise ValueError("scan needs hi_s > lo_s and step_s > 0")
    prob = _OffsetProblem(t_fix, p_fix, sigma_fix, t_traj, p_traj, v_traj, bias_order, huber_k, prior_sigma_s)
    grid = np.arange(lo_s, hi_s + 0.5 * step_s, step_s)
    mask = prob.inside(grid[0]) & prob.inside(grid[-1])
    if int(mask.sum()) * 3 <= prob.P:
        return TimeOffsetEstimate(offset_s=0.0, sigma_s=math.inf, significant=False, n_fixes=int(mask.sum()),
                                  grid=grid, grid_cost=np.full(grid.shape, np.nan))
    cache: dict[str, np.ndarray] = {}
    cost = np.array([prob.profile_cost(float(d), mask, _cache=cache) + prob.prior_info * d * d for d in grid])
    best = float(grid[int(np.argmin(cost))])
    res = prob.gauss_newton(best, max_iter if refine else 0, tol_s, max_step_s=step_s,  # stay local
                            bounds=(float(grid[0]) - step_s, float(grid[-1]) + step_s))
    if not refine:
        res["converged"] = True
    return _finish(res, n_sigma=n_sigma, floor_s=floor_s, min_excitation_mps=min_excitation_mps,
                   grid=grid, grid_cost=cost)


def time_offset_event(est: TimeOffsetEstimate, t_fix: Any) -> FaultEvent | None:
    """Kind ``time_offset`` over the fixes' stamps when ``est`` is significant, else None."""
    if not est.significant:
        return None
    t = np.asarray(t_fix, float).reshape(-1)
    return FaultEvent(kind="time_offset", t_start=float(t.min()), t_end=float(t.max()), count=int(t.size),
                      detail=f"fix clock offset {est.offset_s:+.3f} +/- {est.sigma_s:.3f} s "
                             f"(captured at stamp {est.offset_s:+.3f} s; {est.n_fixes} fixes)")


# ============================================================ barometer steps

@dataclass(frozen=True)
class BaroStepConfig:
    """Thresholds of the barometer step detector (docs/faults.md, "Barometer steps").

    Attributes:
        baro_sigma: barometer white noise [m] (BaroParams.sigma, 0.3 m).
        n_sigma, min_step_m: a sample "exceeds" when |innovation| > max(n_sigma * sigma, min_step_m),
            sigma^2 = baro_sigma^2 + ref_sigma^2.
        persist_s, persist_fraction: a step is declared when, over the last ``persist_s``
            (a full window since the last (re-)baseline), at least ``persist_fraction`` of
            the samples exceed with the same sign ...
        min_samples: ... and the window holds at least this many samples.
        baseline_tau_s: time constant of the baseline (baro - reference offset) filter [s].
        clip_sigma: baseline updates are clipped at this many sigma (robust filter).
        init_s: the baseline starts as the median of this first stretch [s]; no
            detection before (and before ``min_samples`` samples).
        search_s: look-back for the change point that dates a detected step [s].
        cusum_block_s: None (default): no CUSUM. Otherwise the reference's error
            correlation time [s]: innovations are averaged over blocks of this length and a
            two-sided CUSUM on the block means (reference error assumed independent between
            blocks, fully correlated within) declares smaller steps.
        cusum_k, cusum_h: CUSUM drift and threshold in block sigmas.
    """

    baro_sigma: float = 0.3
    n_sigma: float = 5.0
    min_step_m: float = 3.0
    persist_s: float = 1.0
    persist_fraction: float = 0.9
    min_samples: int = 3
    baseline_tau_s: float = 20.0
    clip_sigma: float = 2.0
    init_s: float = 1.0
    search_s: float = 10.0
    cusum_block_s: float | None = None
    cusum_k: float = 1.0
    cusum_h: float = 8.0

    def __post_init__(self) -> None:
        pos = ("baro_sigma", "n_sigma", "persist_s", "baseline_tau_s", "clip_sigma", "search_s",
               "cusum_k", "cusum_h")
        for name in pos:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"BaroStepConfig.{name} must be positive, got {v}")
        if not (0.5 <= self.persist_fraction <= 1.0):
            raise ValueError("persist_fraction must be in [0.5, 1]")
        if self.min_samples < 1 or not (self.min_step_m >= 0 and self.init_s >= 0):
            raise ValueError("min_samples >= 1, min_step_m >= 0 and init_s >= 0 required")
        if self.cusum_block_s is not None and not (math.isfinite(self.cusum_block_s) and self.cusum_block_s > 0):
            raise ValueError("cusum_block_s must be None or positive")


@dataclass(frozen=True)
class StepEvent:
    """A detected barometer step.

    Attributes:
        t_step_estimate: time of the first sample that carries the step [s].
        size_m: baro-minus-reference change [m] (+: the barometer reads higher).
        t_detected: when the causal detector declared it [s].
        fault: kind ``baro`` over ``[t_step_estimate, t_detected]``.
    """

    t_step_estimate: float
    size_m: float
    t_detected: float
    fault: FaultEvent


def _change_point(t: np.ndarray, e: np.ndarray, w: np.ndarray, *, free_before: bool,
                  j_lo: int = 0, j_hi: int | None = None) -> tuple[int, float, float]:
    """Best single change point of ``e``: index j of the first sample after it, the level
    before (0 when not ``free_before``) and after. Weighted least squares, j in [j_lo, j_hi]."""
    n = e.size
    j_hi = n - 1 if j_hi is None else min(j_hi, n - 1)
    cw = np.r_[0.0, np.cumsum(w)]
    cwe = np.r_[0.0, np.cumsum(w * e)]
    cwe2 = np.r_[0.0, np.cumsum(w * e * e)]
    js = np.arange(max(j_lo, 1 if free_before else 0), j_hi + 1)
    wa, sa, qa = cw[n] - cw[js], cwe[n] - cwe[js], cwe2[n] - cwe2[js]
    cost = qa - sa ** 2 / wa
    if free_before:
        wb, sb, qb = cw[js], cwe[js], cwe2[js]
        cost = cost + qb - sb ** 2 / wb
    else:
        cost = cost + cwe2[js]
    k = int(np.argmin(cost))
    j = int(js[k])
    after = float(sa[k] / wa[k])
    before = float(cwe[j] / cw[j]) if free_before else 0.0
    return j, before, after


class BaroStepDetector:
    """Causal detector of steps in the barometer-minus-reference offset.

    Feed it every barometer sample in time order with the reference altitude at that time
    (the estimator's predicted altitude, or GNSS altitude *interpolated* to the sample) and
    the reference's sigma; each call sees only samples up to now.

    Rule: the innovation ``d = baro - ref`` is compared with a baseline ``b`` (the slowly
    varying baro bias), tracked by a robust filter: initialised as the median of the first
    ``init_s``, then ``b += alpha * clip(d - b, +-clip_sigma * sigma)``,
    ``alpha = dt / baseline_tau_s``, using only samples that do not exceed. A sample exceeds
    when ``|d - b| > max(n_sigma * sigma, min_step_m)`` (5 sigma, 3 m;
    ``sigma^2 = baro_sigma^2 + ref_sigma^2``). A step is declared when at least
    ``persist_fraction`` (90 %) of the samples of the last ``persist_s`` (1 s) exceed with
    the same sign. It is dated by the best single change point of the innovations in the
    last ``search_s`` (level ``b`` before, free after), its size is the mean innovation
    after it minus ``b``; it is declared once ``persist_s`` of samples follow the change
    point (the baseline is frozen meanwhile), then the detector re-baselines
    (``b += size``) so a second step is found the same way. With ``cusum_block_s`` set, a
    CUSUM on block means also raises alarms (for smaller steps; only valid when the
    reference error decorrelates within a block, see docs/faults.md).

    Detectable: steps beyond about ``max(5 sigma, 3 m)``, declared ``persist_s`` (1.0 s)
    after the step; smaller steps are absorbed into the baseline over ``baseline_tau_s``
    (and by the estimator's bias state). A 2 m step with a 5 m reference sigma is not
    detected. A step of the *reference* looks the same as a baro step.

    Attributes:
        steps: every :class:`StepEvent` so far. correction_m: sum of their sizes (subtract
        it from later baro samples to undo them).
    """

    def __init__(self, config: BaroStepConfig | None = None) -> None:
        self.cfg = config if config is not None else BaroStepConfig()
        self.steps: list[StepEvent] = []
        self.correction_m = 0.0
        self._b: float | None = None
        self._t_base = -math.inf          # time the current baseline started (init end / re-baseline)
        self._init: list[tuple[float, float]] = []
        self._last_t: float | None = None
        self._buf: deque[tuple[float, float, float]] = deque()   # (t, d, var) since the baseline segment
        self._win: deque[tuple[float, int]] = deque()            # (t, exceed sign) in the persistence window
        self._blk: list[tuple[float, float]] = []                # CUSUM block (e, ref_var)
        self._blk_k = 0
        self._cp = 0.0
        self._cm = 0.0
        self._pending: float | None = None    # time an alarm fired, until the step is declared

    @property
    def baseline(self) -> float | None:
        """Current baro-minus-reference baseline [m] (None during initialisation)."""
        return self._b

    def update(self, t: float, baro: float, ref: float, ref_sigma: float) -> StepEvent | None:
        """Process one sample; a :class:`StepEvent` when a step is declared now, else None.

        Samples with a non-finite value or a non-positive ``ref_sigma`` are ignored.
        """
        t, baro, ref, ref_sigma = float(t), float(baro), float(ref), float(ref_sigma)
        if not (math.isfinite(t) and math.isfinite(baro) and math.isfinite(ref) and math.isfinite(ref_sigma)
                and ref_sigma > 0):
            return None
        if self._last_t is not None and t < self._last_t:
            raise ValueError(f"BaroStepDetector: samples must come in time order ({t} < {self._last_t})")
        cfg = self.cfg
        dt = 0.0 if self._last_t is None else t - self._last_t
        self._last_t = t
        d = baro - ref
        ref_var = ref_sigma * ref_sigma
        var = cfg.baro_sigma ** 2 + ref_var
        self._buf.append((t, d, var))
        while self._buf and self._buf[0][0] < t - cfg.search_s - cfg.persist_s:
            self._buf.popleft()
        if self._b is None:
            self._init.append((t, d))
            if t - self._init[0][0] >= cfg.init_s and len(self._init) >= cfg.min_samples:
                self._b = float(np.median([x for _, x in self._init]))
                self._t_base = t
                self._init.clear()
            return None
        e = d - self._b
        sigma = math.sqrt(var)
        thr = max(cfg.n_sigma * sigma, cfg.min_step_m)
        sign = 1 if e > thr else (-1 if e < -thr else 0)
        self._win.append((t, sign))
        while self._win and self._win[0][0] < t - cfg.persist_s:
            self._win.popleft()
        if sign == 0 and self._pending is None:
            c = cfg.clip_sigma * sigma
            alpha = min(1.0, dt / cfg.baseline_tau_s)
            self._b += alpha * min(max(e, -c), c)
        fired = False
        if t - self._t_base >= cfg.persist_s and len(self._win) >= cfg.min_samples:
            s = sum(x for _, x in self._win)
            n_same = max(sum(1 for _, x in self._win if x > 0), sum(1 for _, x in self._win if x < 0))
            fired = n_same >= cfg.persist_fraction * len(self._win) and s != 0
        if cfg.cusum_block_s is not None:
            fired = self._cusum(t, e, ref_var) or fired
        if fired and self._pending is None:
            self._pending = t
        if self._pending is None:
            return None
        # an alarm is pending: date and size the step, declare once persist_s of samples follow it
        t_step, size, count = self._fit(t)
        if t - t_step < cfg.persist_s and t - self._pending < cfg.search_s:
            return None
        return self._declare(t, t_step, size, count)

    def _cusum(self, t: float, e: float, ref_var: float) -> bool:
        """Add a sample to the current block; on closing a block, update the CUSUM and test it."""
        cfg = self.cfg
        assert cfg.cusum_block_s is not None
        k = math.floor((t - self._t_base) / cfg.cusum_block_s)
        fired = False
        if self._blk and k != self._blk_k:
            n = len(self._blk)
            m = sum(x for x, _ in self._blk) / n
            sd = math.sqrt(cfg.baro_sigma ** 2 / n + sum(v for _, v in self._blk) / n)
            z = m / sd
            self._cp = max(0.0, self._cp + z - cfg.cusum_k)
            self._cm = max(0.0, self._cm - z - cfg.cusum_k)
            fired = max(self._cp, self._cm) > cfg.cusum_h
            self._blk = []
        self._blk_k = k
        self._blk.append((e, ref_var))
        return fired

    def _fit(self, t_now: float) -> tuple[float, float, int]:
        """Change point of the innovations of the last ``search_s`` (level ``b`` before it):
        (time of the first sample after it, size, samples after it)."""
        assert self._b is not None
        cfg = self.cfg
        seg = [x for x in self._buf if x[0] >= t_now - cfg.search_s]
        tt = np.array([x[0] for x in seg])
        e = np.array([x[1] for x in seg]) - self._b
        w = 1.0 / np.array([x[2] for x in seg])
        j, _, after = _change_point(tt, e, w, free_before=False, j_hi=tt.size - min(cfg.min_samples, tt.size))
        return float(tt[j]), after, int(tt.size - j)

    def _declare(self, t_now: float, t_step: float, size: float, count: int) -> StepEvent:
        assert self._b is not None
        ev = FaultEvent(kind="baro", t_start=t_step, t_end=t_now, count=count,
                        detail=f"barometer step {size:+.2f} m at t = {t_step:.3f} s (baro minus reference), "
                               f"detected at {t_now:.3f} s; re-baselined")
        step = StepEvent(t_step_estimate=t_step, size_m=size, t_detected=t_now, fault=ev)
        self.steps.append(step)
        self.correction_m += size
        self._b += size
        self._t_base = t_now
        self._pending = None
        self._win.clear()
        self._blk = []
        self._cp = self._cm = 0.0
        # samples before the step belong to the old level: drop them from the look-back
        while self._buf and self._buf[0][0] < t_step:
            self._buf.popleft()
        return step


def find_baro_steps(t: Any, baro: Any, ref: Any, ref_sigma: Any, config: BaroStepConfig | None = None,
                    *, window_s: float = 10.0) -> list[StepEvent]:
    """Non-causal barometer steps: the causal detector's steps, re-dated and re-sized with
    the samples on both sides.

    Each step the causal :class:`BaroStepDetector` declares is refined on the samples from
    ``window_s`` before to ``window_s`` after it (cut at the neighbouring steps): the best
    single change point with free levels on both sides (weighted least squares) gives the
    step time (the first sample carrying the step) and size (level after minus level
    before). ``t_detected`` and the fault's end stay the causal detection time. Detection
    limits are the causal detector's.

    Args:
        t: (N,) increasing sample times [s]; baro, ref: (N,) [m]; ref_sigma: (N,) or scalar [m].
    """
    tt = np.asarray(t, float).reshape(-1)
    b = np.asarray(baro, float).reshape(-1)
    r = np.asarray(ref, float).reshape(-1)
    s = np.broadcast_to(np.asarray(ref_sigma, float), tt.shape)
    if not (b.shape == tt.shape and r.shape == tt.shape):
        raise ValueError("t, baro and ref must have the same length")
    cfg = config if config is not None else BaroStepConfig()
    det = BaroStepDetector(cfg)
    for k in range(tt.size):
        det.update(tt[k], b[k], r[k], s[k])
    causal = det.steps
    if not causal:
        return []
    ok = np.isfinite(tt) & np.isfinite(b) & np.isfinite(r) & np.isfinite(s) & (s > 0)
    tt, d, var = tt[ok], (b - r)[ok], (cfg.baro_sigma ** 2 + s[ok] ** 2)
    out: list[StepEvent] = []
    prev_t = -math.inf
    for i, st in enumerate(causal):
        nxt = causal[i + 1].t_step_estimate if i + 1 < len(causal) else math.inf
        lo = max(st.t_step_estimate - window_s, prev_t)
        hi = min(st.t_detected + window_s, nxt)
        sel = (tt >= lo) & (tt < hi)
        ts, es, ws = tt[sel], d[sel], 1.0 / var[sel]
        if ts.size < 2:
            out.append(st)
            prev_t = st.t_step_estimate
            continue
        j, before, after = _change_point(ts, es, ws, free_before=True)
        t_step = float(ts[j])
        size = after - before
        ev = FaultEvent(kind="baro", t_start=min(t_step, st.t_detected), t_end=st.t_detected,
                        count=int(np.sum((tt >= t_step) & (tt <= st.t_detected))),
                        detail=f"barometer step {size:+.2f} m at t = {t_step:.3f} s (batch, from "
                               f"{ts.size} samples around it); causal detection at {st.t_detected:.3f} s")
        out.append(StepEvent(t_step_estimate=t_step, size_m=size, t_detected=st.t_detected, fault=ev))
        prev_t = t_step
    return out


# ============================================================ innovation gate and reset

@dataclass(frozen=True)
class Decision:
    """What to do with one fix.

    Attributes:
        accept: use it (False: rejected by the gate).
        reset: reset position and velocity to it (implies ``accept``).
        gate: the NIS threshold it was tested against.
        rejected_for_s: time since the last accepted fix while fixes are being rejected
            (0 when this one is accepted without a reset) [s].
    """

    accept: bool
    reset: bool
    gate: float
    rejected_for_s: float


class ResetMonitor:
    """Chi-square innovation gate for fixes with a PX4-EKF2-style timeout reset.

    Rule: a fix is rejected when its NIS exceeds the ``gate_quantile`` (0.999) quantile of
    chi-square(dof) (non-finite NIS: rejected); when a fix is rejected, at least
    ``min_rejected`` (2) fixes in a row have been rejected, and no fix has been accepted
    for ``reset_after_s`` (5 s; counted from the first fix seen when none has been
    accepted yet), the monitor answers ``reset=True, accept=True``: the driver resets
    position and velocity to this fix (new prior, covariance from the fix) and gating
    resumes against the reset estimate. Like EKF2 (docs/faults.md cites the source), the
    clock is the time since the last *accepted* fix, so fixes that resume after an outage
    and are rejected reset at the second of them.

    No starvation: while fixes keep arriving, the first rejected fix that comes at least
    ``reset_after_s`` after the last accepted one resets (or the next one, when it is the
    first of its run), so fixes are never rejected for longer than ``reset_after_s`` plus
    one fix interval (two for sparse streams).

    Pass ``t`` on a monotone clock (the fix's arrival time, or its capture time when fixes
    are processed in capture order).

    Attributes:
        resets: times of the resets (the driver sets the ``reset`` health flag from them).
    """

    def __init__(self, *, gate_quantile: float = 0.999, reset_after_s: float = 5.0, min_rejected: int = 2) -> None:
        if not (0.0 < gate_quantile < 1.0):
            raise ValueError("gate_quantile must be in (0, 1)")
        if not (math.isfinite(reset_after_s) and reset_after_s >= 0):
            raise ValueError("reset_after_s must be >= 0")
        if min_rejected < 1:
            raise ValueError("min_rejected must be >= 1")
        self.gate_quantile = float(gate_quantile)
        self.reset_after_s = float(reset_after_s)
        self.min_rejected = int(min_rejected)
        self.resets: list[float] = []
        self._gates: dict[int, float] = {}
        self._t_ok: float | None = None      # last accepted fix (or the first fix seen)
        self._streak: list[float] = []        # times of the current run of rejected fixes
        self._events: list[FaultEvent] = []

    def gate(self, dof: int) -> float:
        """NIS threshold for an innovation of ``dof`` dimensions."""
        g = self._gates.get(int(dof))
        if g is None:
            if int(dof) < 1:
                raise ValueError("dof must be >= 1")
            from scipy.stats import chi2
            g = self._gates[int(dof)] = float(chi2.ppf(self.gate_quantile, int(dof)))
        return g

    def _close(self, t_end: float, how: str) -> None:
        if self._streak:
            n = len(self._streak)
            self._events.append(FaultEvent(kind="fix_rejected", t_start=self._streak[0], t_end=t_end, count=n,
                                           detail=f"{n} fix(es) rejected by the chi-square gate "
                                                  f"(q = {self.gate_quantile:g}); {how}"))
            self._streak = []

    def update(self, t: float, nis: float, dof: int = 3) -> Decision:
        """Gate one fix with normalised innovation squared ``nis`` of ``dof`` dimensions."""
        t = float(t)
        g = self.gate(dof)
        if self._t_ok is None:
            self._t_ok = t
        if math.isfinite(nis) and nis <= g:
            self._close(self._streak[-1] if self._streak else t, f"accepted again at t = {t:.3f} s")
            self._t_ok = t
            return Decision(accept=True, reset=False, gate=g, rejected_for_s=0.0)
        self._streak.append(t)
        waited = t - self._t_ok
        if waited >= self.reset_after_s and len(self._streak) >= self.min_rejected:
            self._close(t, f"no fix accepted for {waited:.2f} s: reset to the fix at t = {t:.3f} s")
            self.resets.append(t)
            self._t_ok = t
            return Decision(accept=True, reset=True, gate=g, rejected_for_s=waited)
        return Decision(accept=False, reset=False, gate=g, rejected_for_s=waited)

    def update_innovation(self, inn: Innovation) -> Decision:
        """:meth:`update` with an :class:`~vgnav.estimation.health.Innovation` (its arrival, NIS, dof)."""
        t = inn.arrival if inn.arrival is not None and math.isfinite(inn.arrival) else inn.t
        return self.update(t, inn.nis, inn.dof)

    def events(self) -> tuple[FaultEvent, ...]:
        """Kind ``fix_rejected`` per run of rejected fixes (an open run included)."""
        ev = list(self._events)
        if self._streak:
            n = len(self._streak)
            ev.append(FaultEvent(kind="fix_rejected", t_start=self._streak[0], t_end=self._streak[-1], count=n,
                                 detail=f"{n} fix(es) rejected by the chi-square gate "
                                        f"(q = {self.gate_quantile:g}); still rejecting"))
        return tuple(ev)
