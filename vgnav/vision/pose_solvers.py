"""Camera pose from matched known landmarks: COPOSIT, IPPE, SQPnP or pycolmap, with checks.

:func:`solve_landmark_pose` turns N matches (world landmark <-> distorted pixel)
into a :class:`PoseSolution` (``world_T_cam`` with a 6x6 covariance) or a
:class:`PoseRejection` saying why no measurement should be made. The checks
answer failure modes measured on the AFRC helipad geometry:

* fewer than ``min_points`` (>= 4) matches: ``TOO_FEW`` (the filter dead-reckons);
* nearly collinear landmarks (lead-in cones alone) give silently wrong poses:
  ``DEGENERATE`` when the second singular value of the centred points is below
  ``min_conditioning`` times the first;
* the mirrored, upside-down planar pose (4 TLOF cones at ~300 m): with
  ``down_cam`` (the world down direction in the camera frame, predicted from the
  IMU attitude) every candidate of the solver (both COPOSIT branches, both IPPE
  solutions, ...) whose camera-frame down is more than
  ``gravity_max_angle_deg`` off is dropped before the lowest-error one is
  chosen; ``GRAVITY`` if none is left (SQPnP and pycolmap return one candidate:
  for them a mirrored answer becomes a ``GRAVITY`` rejection, never a wrong pose);
* one gross mismatch ruins an unrobust solve: with >= 6 points a residual above
  ``outlier_nsigma * pixel_sigma`` triggers leave-one-out (or RANSAC) and the
  point is flagged in ``inliers``; if that does not explain it, or the RMS is
  above ``max_rms_px``: ``RESIDUAL``.

The covariance is ``sigma^2 (J^T J)^-1`` with ``J`` the Jacobian of the
distorted pixel reprojections with respect to the right perturbation
``world_T_cam * Exp(xi)``, ``xi = [rot (rad), trans (m)]`` (GTSAM Pose3 tangent
order, camera frame), evaluated at the (by default LM-refined, i.e. maximum-
likelihood) pose on the inliers. :func:`body_pose_fix` moves pose and covariance to the
body frame as a :class:`~vgnav.estimation.measurements.LandmarkPoseFix`.

Frames: world ENU [m], camera OpenCV (x right, y down, z forward), body FLU.
Intrinsics: a 3x3 ``K`` [px] and radtan ``dist = (k1, k2, p1, p2)`` (OpenCV
order; a 5th coefficient k3 is accepted), pixels as OpenCV defines them.

The enums, :class:`SolverConfig`, :class:`PoseSolution` and :class:`PoseRejection` live
in :mod:`vgnav.vision.pose_solver_types`; projection, undistortion, Jacobians and the
covariance in :mod:`vgnav.vision.pose_geometry`. All are importable from here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from vgnav.estimation.measurements import LandmarkPoseFix
from vgnav.vision.pose_geometry import (
    _check_intrinsics, undistort_points, _undistort, _pixels, project_points, projection_jacobian, reprojection_jacobian, pose_covariance, _pose_covariance, adjoint,
)
from vgnav.vision.coposit import PlaneFrame, coposit_on_plane, plane_frame
from vgnav.vision.pose_solver_types import (PoseRejection, PoseSolution, PoseSolver, RejectReason, RobustMode,
                                            SolverConfig)

__all__ = [
    "PoseRejection",
    "PoseSolution",
    "PoseSolver",
    "RejectReason",
    "RobustMode",
    "SolverConfig",
    "adjoint",
    "body_pose_fix",
    "pose_covariance",
    "project_points",
    "projection_jacobian",
    "reprojection_jacobian",
    "solve_landmark_pose",
    "undistort_points",
]

_EYE3 = np.eye(3)


# --------------------------------------------------------------------------- camera model


def body_pose_fix(sol: PoseSolution, body_T_cam: np.ndarray, t: float,
                  arrival: float | None = None) -> LandmarkPoseFix:
    """The body pose measurement implied by a camera pose solution.

    ``world_T_body = world_T_cam @ inv(body_T_cam)``; since
    ``X Exp(xi) Y = X Y Exp(Ad_{Y^-1} xi)``, the camera-frame covariance becomes
    ``Ad_{body_T_cam} cov Ad_{body_T_cam}^T`` in the body tangent.

    Args:
        sol: the camera pose solution.
        body_T_cam: (4, 4) camera pose in the body frame (FLU body, OpenCV camera).
        t: capture time [s] (estimator clock).
        arrival: when the fix becomes available [s] (None: at capture).
    """
    bTc = np.asarray(body_T_cam, dtype=float)
    if bTc.shape != (4, 4):
        raise ValueError(f"body_T_cam must be 4x4, got shape {bTc.shape}")
    cTb = np.eye(4)
    cTb[:3, :3] = bTc[:3, :3].T
    cTb[:3, 3] = -bTc[:3, :3].T @ bTc[:3, 3]
    Ad = adjoint(bTc)
    cov = Ad @ sol.cov @ Ad.T
    return LandmarkPoseFix(t=float(t), world_T_body=sol.world_T_cam @ cTb,
                           cov=0.5 * (cov + cov.T), arrival=arrival)


# --------------------------------------------------------------------------- solving


@dataclass
class _Problem:
    """One solve's data (world points centred at their centroid for conditioning)."""

    Xc: np.ndarray        # (N, 3) world points minus centroid
    plane: PlaneFrame     # plane fit of Xc (centroid 0)
    uv: np.ndarray        # (N, 2) distorted pixels
    xn: np.ndarray        # (N, 2) normalised undistorted
    K: np.ndarray
    dist: np.ndarray
    fbar: float           # sqrt(fx fy) [px]
    cfg: SolverConfig
    down: np.ndarray | None


@dataclass
class _Fit:
    R: np.ndarray         # cam <- centred world
    t: np.ndarray         # (3,)
    idx: np.ndarray       # indices of the points used
    res: np.ndarray       # (N_all,) reprojection error of every point [px] (inf: behind)
    rms: float            # over idx
    gravity_deg: float | None


def solve_landmark_pose(world_pts: np.ndarray, uv: np.ndarray, K: np.ndarray,
                        dist: np.ndarray | None, cfg: SolverConfig = SolverConfig(),
                        down_cam: np.ndarray | None = None) -> PoseSolution | PoseRejection:
    """Camera pose from matched landmarks, or why there is none.

    Args:
        world_pts: (N, 3) landmark positions, world ENU [m].
        uv: (N, 2) matched detections, distorted pixels.
        K: (3, 3) camera matrix [px].
        dist: radtan (k1, k2, p1, p2) (None: no distortion).
        cfg: solver and checks.
        down_cam: world "down" (0, 0, -1) expressed in the camera frame, predicted
            from the attitude estimate (any length); None: no gravity check.

    Returns:
        :class:`PoseSolution` or :class:`PoseRejection`.

    Raises:
        ValueError: on malformed input (shapes, non-finite values, bad intrinsics).
    """
    X = np.asarray(world_pts, dtype=float)
    p = np.ascontiguousarray(uv, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"world_pts must be (N, 3), got shape {X.shape}")
    if p.shape != (X.shape[0], 2):
        raise ValueError(f"uv must be (N, 2) with N = {X.shape[0]} (one per landmark), "
                         f"got shape {p.shape}")
    if not math.isfinite(float(X.sum()) + float(p.sum())):
        raise ValueError("world_pts and uv must be finite")
    Km, d = _check_intrinsics(K, dist)
    down = None
    if down_cam is not None:
        dv = np.asarray(down_cam, dtype=float).reshape(-1)
        nrm = math.sqrt(float(dv @ dv)) if dv.shape == (3,) else 0.0
        if not (math.isfinite(nrm) and nrm > 0):
            raise ValueError(f"down_cam must be a non-zero finite 3-vector, got {down_cam!r}")
        down = dv / nrm
    n = X.shape[0]
    need = max(4, cfg.min_points)
    if n < need:
        return PoseRejection(RejectReason.TOO_FEW, f"{n} matches < {need}")
    pf = plane_frame(X)
    cond = pf.conditioning
    if not cond >= cfg.min_conditioning:
        return PoseRejection(RejectReason.DEGENERATE,
                             f"landmarks nearly collinear: singular value ratio {cond:.3g} "
                             f"< {cfg.min_conditioning:g}")
    if cfg.solver in (PoseSolver.COPOSIT, PoseSolver.IPPE):
        s0, s1, s2 = pf.singular_values.tolist()
        flat = s2 / math.hypot(s0, s1)
        if flat > cfg.max_out_of_plane:
            return PoseRejection(RejectReason.DEGENERATE,
                                 f"landmarks not coplanar ({flat:.3g} of their spread off the plane "
                                 f"> {cfg.max_out_of_plane:g}); {cfg.solver.name} needs a plane")
    centroid = pf.centroid
    prob = _Problem(Xc=X - centroid, plane=replace(pf, centroid=np.zeros(3)), uv=p,
                    xn=_undistort(p, Km, d), K=Km, dist=d,
                    fbar=math.sqrt(float(Km[0, 0] * Km[1, 1])), cfg=cfg, down=down)

    idx = np.arange(n)
    if cfg.robust is RobustMode.RANSAC and n >= cfg.robust_min_points:
        idx = _ransac_inliers(prob, idx)
        if idx.shape[0] < need:
            return PoseRejection(RejectReason.RESIDUAL,
                                 f"RANSAC kept {idx.shape[0]} of {n} matches (< {need})")
        if plane_frame(prob.Xc[idx]).conditioning < cfg.min_conditioning:
            return PoseRejection(RejectReason.DEGENERATE, "RANSAC inliers nearly collinear")
    fit = _solve(prob, idx, cfg.refine)
    thr = cfg.outlier_px
    if cfg.robust is not RobustMode.NONE and idx.shape[0] >= cfg.robust_min_points and \
            (isinstance(fit, PoseRejection) or float(fit.res[fit.idx].max()) > thr):
        loo = _leave_one_out(prob, idx, fit)
        if loo is not None:
            fit = loo
    if isinstance(fit, PoseRejection):
        return fit
    worst = float(fit.res[fit.idx].max())
    if worst > thr:
        return PoseRejection(RejectReason.RESIDUAL,
                             f"reprojection error {worst:.2f} px > {thr:.2f} px "
                             f"({cfg.outlier_nsigma:g} sigma); RMS {fit.rms:.2f} px")
    if fit.rms > cfg.max_rms_px:
        return PoseRejection(RejectReason.RESIDUAL, f"RMS reprojection error {fit.rms:.2f} px "
                             f"> {cfg.max_rms_px:g} px")

    world_T_cam = np.eye(4)
    world_T_cam[:3, :3] = fit.R.T
    world_T_cam[:3, 3] = centroid - fit.R.T @ fit.t
    try:
        # Centred points and a centred pose: same Jacobian, better conditioned.
        wTc_c = world_T_cam.copy()
        wTc_c[:3, 3] -= centroid
        cov = _pose_covariance(wTc_c, prob.Xc[fit.idx], Km, d, cfg.pixel_sigma)
    except ValueError as exc:
        return PoseRejection(RejectReason.DEGENERATE, str(exc))
    inliers = np.zeros(n, dtype=bool)
    inliers[fit.idx] = True
    for arr in (world_T_cam, cov, inliers):
        arr.setflags(write=False)
    return PoseSolution(world_T_cam=world_T_cam, cov=cov, rms_px=fit.rms, inliers=inliers,
                        solver=cfg.solver, n_points=int(fit.idx.shape[0]),
                        gravity_angle_deg=fit.gravity_deg)


def _candidates(prob: _Problem, idx: np.ndarray
                ) -> tuple[list[tuple[np.ndarray, np.ndarray, float]], np.ndarray | None]:
    """Raw (R, t, rms) candidates (cam <- centred world) of the configured solver on ``idx``,
    and the solver's own inlier mask over ``idx`` (pycolmap's RANSAC; None otherwise).

    ``rms`` is the solver's own RMS error in undistorted pixels of the mean focal
    length (inf where the solver gives none): good enough to rank candidates.
    """
    cfg = prob.cfg
    full = idx.shape[0] == prob.Xc.shape[0]
    X = prob.Xc if full else prob.Xc[idx]
    xn = prob.xn if full else prob.xn[idx]
    out: list[tuple[np.ndarray, np.ndarray, float]] = []
    mask = None
    if cfg.solver is PoseSolver.COPOSIT:
        try:
            sols = coposit_on_plane(prob.plane if full else plane_frame(X), xn, cfg.coposit)
        except ValueError:
            return [], None
        for sol in sols:
            if sol.converged or cfg.refine:   # LM finishes an unconverged branch
                out.append((sol.R, sol.t, sol.rms * prob.fbar))
    elif cfg.solver in (PoseSolver.IPPE, PoseSolver.SQPNP):
        flag = cv2.SOLVEPNP_IPPE if cfg.solver is PoseSolver.IPPE else cv2.SOLVEPNP_SQPNP
        try:
            nsol, rvecs, tvecs, errs = cv2.solvePnPGeneric(np.ascontiguousarray(X),
                                                        np.ascontiguousarray(xn).reshape(-1, 1, 2),
                                                        _EYE3, None, flags=flag)
        except cv2.error:
            return [], None
        errs = np.asarray(errs, dtype=float).reshape(-1) * prob.fbar
        for k in range(int(nsol)):
            out.append((cv2.Rodrigues(rvecs[k])[0], np.asarray(tvecs[k], dtype=float).reshape(3),
                        float(errs[k]) if k < errs.shape[0] else math.inf))
    elif cfg.solver is PoseSolver.PYCOLMAP:
        import pycolmap  # heavy import, only when used

        # Undistorted pixels of an ideal pinhole with the mean focal length: the
        # RANSAC threshold stays in pixels and any K (skew) and distortion work.
        cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=2, height=2, params=[prob.fbar, 0.0, 0.0])
        opts = pycolmap.AbsolutePoseEstimationOptions()
        opts.ransac.max_error = cfg.outlier_px
        opts.ransac.random_seed = cfg.pycolmap_seed
        opts.ransac.max_num_trials = max(cfg.ransac_iterations, opts.ransac.min_num_trials)
        opts.ransac.confidence = cfg.ransac_confidence
        res = pycolmap.estimate_absolute_pose(xn * prob.fbar, np.ascontiguousarray(X), cam, opts)
        if res is not None:
            M = np.asarray(res["cam_from_world"].matrix(), dtype=float)
            out.append((M[:, :3].copy(), M[:, 3].copy(), math.inf))
            if cfg.robust is not RobustMode.NONE:
                mask = np.asarray(res["inlier_mask"], dtype=bool).reshape(-1)
    return out, mask


def _refine(prob: _Problem, idx: np.ndarray, R: np.ndarray, t: np.ndarray):
    """One cv2.solvePnPRefineLM on the distorted pixels (tvec must be (3, 1): a 1-D tvec is misread)."""
    rvec = cv2.Rodrigues(R)[0]
    tvec = np.array(t, dtype=float).reshape(3, 1)
    full = idx.shape[0] == prob.Xc.shape[0]
    try:
        rvec, tvec = cv2.solvePnPRefineLM(prob.Xc if full else prob.Xc[idx],
                                          prob.uv if full else prob.uv[idx], prob.K, prob.dist,
                                          rvec, tvec)
    except cv2.error:
        return R, t
    if not math.isfinite(float(rvec.sum()) + float(tvec.sum())):
        return R, t
    return cv2.Rodrigues(rvec)[0], tvec.reshape(3)


def _evaluate(prob: _Problem, idx: np.ndarray, R: np.ndarray, t: np.ndarray):
    """(residuals of all points [px] (inf behind the camera), RMS over idx, gravity angle or None);
    None if a point of idx is behind the camera."""
    p_c = prob.Xc @ R.T + t
    z = p_c[:, 2]
    if not float(z[idx].min()) > 0.0:
        return None
    g = None
    if prob.down is not None:
        c = -float(R[:, 2] @ prob.down)                   # camera-frame down = R (0, 0, -1)
        g = math.degrees(math.acos(max(-1.0, min(1.0, c))))
    u, v = _pixels(p_c, prob.K, prob.dist)
    du = u - prob.uv[:, 0]
    dv = v - prob.uv[:, 1]
    res = np.sqrt(du * du + dv * dv)
    res[z <= 0] = np.inf
    r = res[idx]
    return res, math.sqrt(float(r @ r) / r.shape[0]), g


def _solve(prob: _Problem, idx: np.ndarray, refine: bool) -> _Fit | PoseRejection:
    """Candidates on ``idx`` checked (depth, gravity), the promising ones refined, best by RMS.

    With ``refine``, candidates are first screened by the solver's own error
    (kept if within ``2 * best + pixel_sigma``: the mirror of a well-determined
    pose is far worse, an ambiguous pair is kept whole) and, with ``down``, by
    gravity with a 10 deg margin (LM does not move a pose that far); the survivors
    are refined and then judged exactly.
    """
    cfg = prob.cfg
    cands, mask = _candidates(prob, idx)
    if mask is not None and not mask.all() and int(mask.sum()) >= max(4, cfg.min_points) \
            and plane_frame(prob.Xc[idx[mask]]).conditioning >= cfg.min_conditioning:
        idx = idx[mask]
    if not cands:
        return PoseRejection(RejectReason.NO_CONVERGENCE,
                             f"{cfg.solver.name} gave no pose from {idx.shape[0]} points")
    if refine:
        pool = cands
        if prob.down is not None:
            lim = math.cos(math.radians(min(180.0, cfg.gravity_max_angle_deg + 10.0)))
            near = [c for c in pool if -float(c[0][:, 2] @ prob.down) >= lim]
            pool = near or pool          # all far off: keep them for the GRAVITY verdict
        best_raw = min(c[2] for c in pool)
        if math.isfinite(best_raw):
            pool = [c for c in pool if c[2] <= 2.0 * best_raw + cfg.pixel_sigma]
        cands = [_refine(prob, idx, R, t) + (r,) for R, t, r in pool]
    scored = []
    for R, t, _ in cands:
        ev = _evaluate(prob, idx, R, t)
        if ev is not None and math.isfinite(ev[1]):
            scored.append((ev[1], R, t, ev))
    if not scored:
        return PoseRejection(RejectReason.NO_CONVERGENCE,
                             f"{cfg.solver.name}: no candidate with the points in front")
    best: _Fit | None = None
    nearest_g = math.inf
    for rms, R, t, (res, _, g) in scored:
        if g is not None and g > cfg.gravity_max_angle_deg:
            nearest_g = min(nearest_g, g)
            continue
        if best is None or rms < best.rms:
            best = _Fit(R=R, t=t, idx=idx, res=res, rms=rms, gravity_deg=g)
    if best is None:
        return PoseRejection(RejectReason.GRAVITY,
                             f"every candidate's down is >= {nearest_g:.1f} deg from the "
                             f"predicted down (> {cfg.gravity_max_angle_deg:g})")
    return best


def _leave_one_out(prob: _Problem, idx: np.ndarray, fit: _Fit | PoseRejection) -> _Fit | None:
    """The fit without the one point whose removal explains a gross mismatch, or None.

    Points are left out in order of decreasing residual under ``fit`` (all in turn
    if the full solve failed); the first subset whose fit keeps every remaining
    point within the outlier threshold while the left-out point is beyond it is
    accepted (typically the first or second try).
    """
    cfg = prob.cfg
    thr = cfg.outlier_px
    order = np.argsort(-fit.res[idx], kind="stable") if isinstance(fit, _Fit) else range(idx.shape[0])
    for k in order:
        sub = np.delete(idx, k)
        if plane_frame(prob.Xc[sub]).conditioning < cfg.min_conditioning:
            continue
        f = _solve(prob, sub, cfg.refine)
        if isinstance(f, _Fit) and float(f.res[f.idx].max()) <= thr < float(f.res[idx[k]]):
            return f
    return None


def _ransac_inliers(prob: _Problem, idx: np.ndarray) -> np.ndarray:
    """Inliers of cv2.solvePnPRansac (normalised coordinates, threshold outlier_px / f)."""
    cfg = prob.cfg
    try:
        ok, _, _, inl = cv2.solvePnPRansac(np.ascontiguousarray(prob.Xc[idx]),
                                           np.ascontiguousarray(prob.xn[idx]).reshape(-1, 1, 2),
                                           _EYE3, None, iterationsCount=cfg.ransac_iterations,
                                           reprojectionError=cfg.outlier_px / prob.fbar,
                                           confidence=cfg.ransac_confidence, flags=cv2.SOLVEPNP_SQPNP)
    except cv2.error:
        return idx
    if not ok or inl is None:
        return idx
    return idx[np.sort(np.asarray(inl, dtype=int).reshape(-1))]
