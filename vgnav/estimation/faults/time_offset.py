"""Clock offset of the position fixes against an IMU-driven trajectory (fault B8; docs/faults.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgnav.estimation.health import FaultEvent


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
