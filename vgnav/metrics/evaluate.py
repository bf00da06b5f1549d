"""One call that evaluates an estimated trajectory against ground truth.

``evaluate`` associates the two trajectories in time, computes the absolute
(unaligned) position errors — RMSE (SatLoc's MLE), mean, median, max, per-axis
values, SatLoc's success rate, the VAL paper's integrated squared error and,
with covariances, NEES — then fits the requested alignment and reports ATE,
RPE and the integrated squared error of the aligned estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from vgnav.metrics.align import Alignment, AlignmentResult, fit_alignment
from vgnav.metrics.associate import TIME_TOL, associate
from vgnav.metrics.stats import (SUCCESS_THRESHOLD_M, ErrorStats, NeesResult, RpeResult,
                                 error_stats, integrated_squared_error, nees,
                                 per_axis_mean_abs, per_axis_rmse, relative_pose_error,
                                 success_rate)
from vgnav.trajectory import Trajectory

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class EvalReport:
    """Result of :func:`evaluate`. Positions in the ground truth's world frame.

    Attributes:
        n_est, n_gt: samples in the inputs.
        n_matched: estimate samples matched with ground truth.
        n_dropped_outside: estimate samples outside the GT time span.
        n_dropped_gap: estimate samples in GT gaps longer than ``max_gap``.
        max_gap: the gap guard used [s] (inf: none).
        duration: time spanned by the matched samples [s].
        path_length: length of the matched ground-truth path [m].
        raw: statistics of the unaligned position error norms [m]
            (``raw.rmse`` is SatLoc's MLE).
        per_axis_rmse, per_axis_mean_abs: unaligned per-axis errors [m].
        success_threshold: threshold [m]; success_rate: share of path length
            with error below it at both segment ends (NaN for zero length).
        alignment: the fitted alignment.
        ate: statistics of the error norms after alignment [m].
        rpe: relative pose error after alignment.
        ise, ise_aligned: per-axis integrated squared error, unaligned and
            after alignment [m² s].
        nees: position NEES of the unaligned estimate, when covariances were given.
    """

    n_est: int
    n_gt: int
    n_matched: int
    n_dropped_outside: int
    n_dropped_gap: int
    max_gap: float
    duration: float
    path_length: float
    raw: ErrorStats
    per_axis_rmse: Vec3
    per_axis_mean_abs: Vec3
    success_threshold: float
    success_rate: float
    alignment: AlignmentResult
    ate: ErrorStats
    rpe: RpeResult
    ise: Vec3
    ise_aligned: Vec3
    nees: NeesResult | None = None

    @property
    def rmse(self) -> float:
        """Unaligned position RMSE [m] (SatLoc's MLE)."""
        return self.raw.rmse

    @property
    def ate_rmse(self) -> float:
        """Position RMSE after alignment [m]."""
        return self.ate.rmse

    def to_dict(self) -> dict:
        """A JSON-friendly nested dict (NaN and inf become ``None``)."""
        out = {
            "matching": {
                "n_est": self.n_est, "n_gt": self.n_gt, "n_matched": self.n_matched,
                "n_dropped_outside": self.n_dropped_outside,
                "n_dropped_gap": self.n_dropped_gap, "max_gap_s": self.max_gap,
                "duration_s": self.duration, "path_length_m": self.path_length,
            },
            "position_error_m": {
                "rmse": self.raw.rmse, "mean": self.raw.mean, "median": self.raw.median,
                "max": self.raw.max, "per_axis_rmse": list(self.per_axis_rmse),
                "per_axis_mean_abs": list(self.per_axis_mean_abs),
            },
            "success": {"threshold_m": self.success_threshold, "rate": self.success_rate},
            "alignment": self.alignment.to_dict(),
            "ate_m": {"rmse": self.ate.rmse, "mean": self.ate.mean,
                      "median": self.ate.median, "max": self.ate.max},
            "rpe": {"delta_s": self.rpe.delta, "n_pairs": self.rpe.n_pairs,
                    "trans_rmse_m": self.rpe.trans_rmse,
                    "rot_rmse_deg": self.rpe.rot_rmse_deg},
            "ise_m2s": {"raw": list(self.ise), "aligned": list(self.ise_aligned)},
            "nees": None if self.nees is None else {
                "n": self.nees.n, "mean": self.nees.mean,
                "share_in_bounds": self.nees.share_in_bounds,
                "bounds_95": list(self.nees.bounds),
                "mean_bounds_95": list(self.nees.mean_bounds),
            },
        }
        return _json_clean(out)


def _json_clean(x):
    if isinstance(x, dict):
        return {k: _json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _vec3(x: np.ndarray) -> Vec3:
    return (float(x[0]), float(x[1]), float(x[2]))


def _match_cov(t: np.ndarray, cov_t: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``t`` and ``cov`` of samples whose times agree within TIME_TOL."""
    cov_t = np.asarray(cov_t, dtype=float).reshape(-1)
    if cov_t.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    k = np.searchsorted(cov_t, t)
    k0 = np.clip(k - 1, 0, cov_t.size - 1)
    k1 = np.clip(k, 0, cov_t.size - 1)
    nearest = np.where(np.abs(cov_t[k0] - t) <= np.abs(cov_t[k1] - t), k0, k1)
    ok = np.abs(cov_t[nearest] - t) <= TIME_TOL
    return np.flatnonzero(ok), nearest[ok]


def evaluate(est: Trajectory, gt: Trajectory, align: Alignment = Alignment.SE3, *,
             max_gap: float | None = 1.0, rpe_delta: float = 1.0,
             success_threshold: float = SUCCESS_THRESHOLD_M,
             cov: tuple[np.ndarray, np.ndarray] | None = None) -> EvalReport:
    """Evaluate ``est`` against ``gt``.

    Args:
        est: estimated trajectory (world_T_body, world ENU).
        gt: ground truth on the same clock.
        align: alignment fitted before ATE/RPE.
        max_gap: drop estimate times inside ground-truth gaps longer than
            this [s]; ``None``/``inf`` disables the guard.
        rpe_delta: RPE time delta [s].
        success_threshold: success-rate threshold [m].
        cov: optional ``(t, cov)`` position covariances (N,), (N, 3, 3) [m²]
            of the estimate (e.g. from :func:`vgnav.io.tum.read_cov_csv`),
            matched to estimate samples by time (within 1 µs). When omitted,
            ``est.cov_p`` is used if present.

    Returns:
        The :class:`EvalReport`.

    Raises:
        VgnavError: fewer than 2 matched poses, or an undefined alignment.
    """
    assoc = associate(est, gt, max_gap=max_gap)
    e, g = assoc.est, assoc.gt
    err = e.p - g.p
    err_norm = np.linalg.norm(err, axis=1)

    result = fit_alignment(align, e.p, g.p)
    p_al = result.apply(e.p)
    err_al = p_al - g.p
    r_al = Rotation.from_matrix(result.rotation) * e.rotations
    rpe = relative_pose_error(e.t, p_al, r_al, g.p, g.rotations, delta=rpe_delta)

    nees_res = None
    if cov is not None:
        i_e, i_c = _match_cov(e.t, cov[0], np.asarray(cov[1]))
        nees_res = nees(err[i_e], np.asarray(cov[1], dtype=float)[i_c])
    elif e.cov_p is not None:
        nees_res = nees(err, e.cov_p)

    return EvalReport(
        n_est=len(est), n_gt=len(gt), n_matched=len(e),
        n_dropped_outside=assoc.n_outside, n_dropped_gap=assoc.n_gap,
        max_gap=float("inf") if max_gap is None else float(max_gap),
        duration=float(e.t[-1] - e.t[0]),
        path_length=float(np.sum(np.linalg.norm(np.diff(g.p, axis=0), axis=1))),
        raw=error_stats(err), per_axis_rmse=_vec3(per_axis_rmse(err)),
        per_axis_mean_abs=_vec3(per_axis_mean_abs(err)),
        success_threshold=float(success_threshold),
        success_rate=success_rate(g.p, err_norm, success_threshold),
        alignment=result, ate=error_stats(err_al), rpe=rpe,
        ise=_vec3(integrated_squared_error(e.t, err)),
        ise_aligned=_vec3(integrated_squared_error(e.t, err_al)),
        nees=nees_res,
    )


def _fmt(x: float, spec: str = ".3f") -> str:
    return "n/a" if not math.isfinite(x) else format(x, spec)


def _fmt3(v: Vec3, spec: str = ".3f") -> str:
    return "  ".join(_fmt(c, spec) for c in v)


def format_report(report: EvalReport) -> str:
    """A human-readable, multi-line table of ``report``."""
    r = report
    al = r.alignment
    lines: list[str] = []

    def row(label: str, value: str) -> None:
        lines.append(f"  {label:<22}{value}")

    lines.append(f"matched poses: {r.n_matched} of {r.n_est} (dropped {r.n_dropped_outside} "
                 f"outside the GT span, {r.n_dropped_gap} in GT gaps > {_fmt(r.max_gap, 'g')} s)")
    lines.append(f"duration {_fmt(r.duration)} s, GT path length {_fmt(r.path_length)} m")
    lines.append("position error (unaligned)")
    row("RMSE (MLE)", f"{_fmt(r.raw.rmse)} m")
    row("mean / median / max", f"{_fmt(r.raw.mean)} / {_fmt(r.raw.median)} / {_fmt(r.raw.max)} m")
    row("per-axis RMSE x y z", f"{_fmt3(r.per_axis_rmse)} m")
    row("per-axis mean |e|", f"{_fmt3(r.per_axis_mean_abs)} m")
    row(f"success (< {_fmt(r.success_threshold, 'g')} m)",
        f"{_fmt(100 * r.success_rate, '.1f')} % of path length")
    row("ISE x y z", f"{_fmt3(r.ise, '.4g')} m^2 s")
    lines.append(f"alignment: {al.mode.value}")
    if al.mode in (Alignment.SE3, Alignment.SIM3):
        angle = float(np.degrees(Rotation.from_matrix(al.rotation).magnitude()))
        row("rotation angle", f"{angle:.4f} deg")
    if al.mode is Alignment.SIM3:
        row("scale", f"{al.scale:.6f}")
    if al.mode in (Alignment.AFFINE, Alignment.AFFINE_AXIS):
        row("diag(A)", f"{_fmt3(_vec3(np.diag(al.linear)), '.6f')} (rank {al.rank})")
    if al.mode is not Alignment.NONE:
        row("offset", f"{_fmt3(_vec3(al.offset))} m")
    lines.append(f"ATE after {al.mode.value} alignment")
    row("RMSE", f"{_fmt(r.ate.rmse)} m")
    row("mean / median / max", f"{_fmt(r.ate.mean)} / {_fmt(r.ate.median)} / {_fmt(r.ate.max)} m")
    row("ISE x y z", f"{_fmt3(r.ise_aligned, '.4g')} m^2 s")
    lines.append(f"RPE over {_fmt(r.rpe.delta, 'g')} s ({r.rpe.n_pairs} pairs)")
    row("translation RMSE", f"{_fmt(r.rpe.trans_rmse)} m")
    row("rotation RMSE", f"{_fmt(r.rpe.rot_rmse_deg)} deg")
    if r.nees is not None:
        n = r.nees
        lines.append(f"NEES (position, 3 dof, {n.n} samples)")
        row("mean", f"{_fmt(n.mean)} (95 % interval of the mean: "
                    f"{_fmt(n.mean_bounds[0])} .. {_fmt(n.mean_bounds[1])})")
        row("inside 95 % bounds", f"{_fmt(100 * n.share_in_bounds, '.1f')} % "
                                  f"(per sample {_fmt(n.bounds[0])} .. {_fmt(n.bounds[1])})")
    return "\n".join(lines)
