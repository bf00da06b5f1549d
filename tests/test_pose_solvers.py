"""Landmark pose solvers (vgnav.vision.pose_solvers) on simulated AFRC helipad views.

Independent truth: camera poses built here (look-at), pixels from
``cv2.projectPoints`` (OpenCV's radtan model), perturbations and errors through
GTSAM's ``Pose3.Expmap``/``Logmap``/``AdjointMap``, chi-square bounds from scipy.
"""

from __future__ import annotations

import cv2
import gtsam
import numpy as np
import pytest
from scipy import stats

from vgnav.estimation.measurements import LandmarkPoseFix
from vgnav.geo import LocalFrame
from vgnav.landmarks import afrc_helipad_centre, afrc_landmarks, landmarks_enu, load_afrc_helipad
from vgnav.vision.pose_solvers import (
    PoseRejection,
    PoseSolution,
    PoseSolver,
    RejectReason,
    RobustMode,
    SolverConfig,
    body_pose_fix,
    pose_covariance,
    project_points,
    projection_jacobian,
    reprojection_jacobian,
    solve_landmark_pose,
    undistort_points,
)

W_PX, H_PX = 1280, 720
F_PX = 700.0                                   # ~85 deg horizontal field of view
K = np.array([[F_PX, 0.0, 639.5], [0.0, F_PX, 359.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.05, 0.01, 1e-4, -1e-4])    # radtan k1, k2, p1, p2


@pytest.fixture(scope="module")
def helipad() -> np.ndarray:
    return landmarks_enu(afrc_landmarks(), LocalFrame.from_origin(afrc_helipad_centre()))


@pytest.fixture(scope="module")
def table():
    return load_afrc_helipad()


def world_T_cam_looking_at(rng_m: float, elev_deg: float, az_deg: float, target=(0.0, 0.0, 0.0),
                           roll_deg: float = 0.0) -> np.ndarray:
    """Camera pose (OpenCV axes) at slant range/elevation/azimuth from ``target``, looking at it."""
    e, a = np.radians(elev_deg), np.radians(az_deg)
    tgt = np.asarray(target, dtype=float)
    pos = tgt + rng_m * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    z = tgt - pos
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z]) @ cv2.Rodrigues(np.array([0.0, 0.0, np.radians(roll_deg)]))[0]
    T[:3, 3] = pos
    return T


def view(X: np.ndarray, wTc: np.ndarray, margin: float = 5.0):
    """OpenCV pixels of the landmarks in front of the camera and inside the image."""
    cTw = np.linalg.inv(wTc)
    z = X @ cTw[2, :3] + cTw[2, 3]
    uv, _ = cv2.projectPoints(X, cv2.Rodrigues(cTw[:3, :3])[0], cTw[:3, 3].reshape(3, 1), K, DIST)
    uv = uv.reshape(-1, 2)
    keep = (z > 1.0) & (uv[:, 0] > margin) & (uv[:, 0] < W_PX - margin) \
        & (uv[:, 1] > margin) & (uv[:, 1] < H_PX - margin)
    return keep, uv


def down_in_cam(wTc: np.ndarray) -> np.ndarray:
    return wTc[:3, :3].T @ np.array([0.0, 0.0, -1.0])


def rot_err_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(R1 @ R2.T)[0])))


def solution(r) -> PoseSolution:
    assert isinstance(r, PoseSolution), r
    return r


# --------------------------------------------------------------------------- camera model


def test_projection_and_undistortion_match_opencv(helipad):
    wTc = world_T_cam_looking_at(60.0, 30.0, 20.0)
    cTw = np.linalg.inv(wTc)
    ref, _ = cv2.projectPoints(helipad, cv2.Rodrigues(cTw[:3, :3])[0], cTw[:3, 3].reshape(3, 1), K, DIST)
    uv = project_points(cTw, helipad, K, DIST)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-9)
    p_c = helipad @ cTw[:3, :3].T + cTw[:3, 3]
    np.testing.assert_allclose(undistort_points(uv, K, DIST), p_c[:, :2] / p_c[:, 2:], atol=1e-9)
    np.testing.assert_allclose(undistort_points(uv, K, None),
                               (uv - K[:2, 2]) / F_PX, atol=1e-12)


def test_projection_jacobian_matches_finite_differences(helipad):
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-30, 30, 10), rng.uniform(-15, 15, 10), rng.uniform(20, 60, 10)])
    Ks = K.copy()
    Ks[0, 1] = 2.0                                           # skew exercised too
    d5 = np.r_[DIST, 0.002]
    J = projection_jacobian(p, Ks, d5)
    h = 1e-5
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (project_points(np.eye(4), p + e, Ks, d5) - project_points(np.eye(4), p - e, Ks, d5)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, rtol=1e-6, atol=1e-6)


def test_reprojection_jacobian_matches_gtsam_expmap_differences(helipad):
    """J w.r.t. xi in world_T_cam * Exp(xi), xi = [rot, trans], against GTSAM's Expmap."""
    wTc = world_T_cam_looking_at(40.0, 25.0, 130.0, roll_deg=7.0)
    keep, _ = view(helipad, wTc)
    X = helipad[keep]
    J = reprojection_jacobian(wTc, X, K, DIST)
    assert J.shape == (2 * X.shape[0], 6)
    T0 = gtsam.Pose3(wTc)
    h = 1e-6
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = h
        plus = T0.compose(gtsam.Pose3.Expmap(xi)).inverse().matrix()
        minus = T0.compose(gtsam.Pose3.Expmap(-xi)).inverse().matrix()
        fd = (project_points(plus, X, K, DIST) - project_points(minus, X, K, DIST)) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd.reshape(-1), rtol=1e-5, atol=1e-4)


# --------------------------------------------------------------------------- exact recovery


VIEWS = [(r, e, az) for r in (10.0, 25.0, 60.0, 150.0, 400.0) for e, az in ((8.0, 20.0), (30.0, 200.0),
                                                                            (75.0, 290.0))]


@pytest.mark.parametrize("solver", list(PoseSolver))
def test_noise_free_views_are_recovered_by_every_solver(helipad, solver):
    cfg = SolverConfig(solver=solver)
    tested = 0
    for rng_m, elev, az in VIEWS:
        wTc = world_T_cam_looking_at(rng_m, elev, az)
        keep, uv = view(helipad, wTc)
        if keep.sum() < 4 or np.linalg.svd(helipad[keep] - helipad[keep].mean(0),
                                           compute_uv=False)[1:2].item() < 1.0:
            continue
        sol = solution(solve_landmark_pose(helipad[keep], uv[keep], K, DIST, cfg,
                                           down_cam=down_in_cam(wTc)))
        tested += 1
        assert rot_err_deg(sol.world_T_cam[:3, :3], wTc[:3, :3]) < 1e-4, (rng_m, elev)
        assert np.linalg.norm(sol.world_T_cam[:3, 3] - wTc[:3, 3]) < 1e-4 * max(rng_m, 10.0), (rng_m, elev)
        assert sol.rms_px < 1e-3
        assert sol.inliers.all() and sol.n_points == keep.sum() and sol.solver is solver
        assert sol.gravity_angle_deg < 1e-3
    assert tested >= 12


# --------------------------------------------------------------------------- accuracy under noise


def _position_errors(helipad, solver, refine, rng, n_trials=40):
    cfg = SolverConfig(solver=solver, refine=refine)
    errs = []
    for _ in range(n_trials):
        wTc = world_T_cam_looking_at(rng.uniform(60.0, 300.0), rng.uniform(5.0, 40.0),
                                     rng.uniform(0.0, 360.0), target=rng.normal(0, 3, 3) * [1, 1, 0])
        keep, uv = view(helipad, wTc)
        if keep.sum() < 12:
            continue
        noisy = uv[keep] + rng.normal(scale=1.0, size=(int(keep.sum()), 2))
        sol = solution(solve_landmark_pose(helipad[keep], noisy, K, DIST, cfg,
                                           down_cam=down_in_cam(wTc)))
        errs.append(np.linalg.norm(sol.world_T_cam[:3, 3] - wTc[:3, 3]))
    assert len(errs) >= 25
    return np.asarray(errs)


@pytest.mark.parametrize("refine", [False, True])
def test_coposit_is_as_accurate_as_ippe_and_sqpnp_under_1px_noise(helipad, refine):
    # The same views and noise (same seed) for every solver.
    errs = {s: _position_errors(helipad, s, refine, np.random.default_rng(99))
            for s in (PoseSolver.COPOSIT, PoseSolver.IPPE, PoseSolver.SQPNP)}
    med = {s: float(np.median(e)) for s, e in errs.items()}
    others = min(med[PoseSolver.IPPE], med[PoseSolver.SQPNP])
    assert med[PoseSolver.COPOSIT] < (1.3 if not refine else 1.05) * others
    # Metre-level at 60-300 m with 1 px noise and 12-20 points.
    assert med[PoseSolver.COPOSIT] < 2.0


# --------------------------------------------------------------------------- failure modes


def _mirror_trials(helipad, table, solver, use_gravity, rng, n=60):
    """4 TLOF cones at ~300 m, 2 px noise: rotation errors of accepted poses, and rejections."""
    sel = [table.index(a) for a in ("TLOF_1", "TLOF_3", "TLOF_5", "TLOF_7")]
    fx = 2048.0 / np.tan(np.radians(42.0))                # the paper's 4096 px, 84 deg camera
    Kp = np.array([[fx, 0.0, 2047.5], [0.0, fx, 1079.5], [0.0, 0.0, 1.0]])
    errs, rejected = [], []
    for _ in range(n):
        wTc = world_T_cam_looking_at(300.0, rng.uniform(6.0, 30.0), rng.uniform(0.0, 360.0),
                                     target=rng.normal(0, 2, 3) * [1, 1, 0])
        X = helipad[sel]
        uv = project_points(np.linalg.inv(wTc), X, Kp, DIST) + rng.normal(scale=2.0, size=(4, 2))
        r = solve_landmark_pose(X, uv, Kp, DIST, SolverConfig(solver=solver),
                                down_cam=down_in_cam(wTc) if use_gravity else None)
        if isinstance(r, PoseRejection):
            rejected.append(r.reason)
        else:
            errs.append(rot_err_deg(r.world_T_cam[:3, :3], wTc[:3, :3]))
    return np.asarray(errs), rejected


@pytest.mark.parametrize("solver", list(PoseSolver))
def test_gravity_removes_the_mirrored_pose_of_four_far_cones(helipad, table, solver):
    errs_free, _ = _mirror_trials(helipad, table, solver, False, np.random.default_rng(5))
    assert (errs_free > 10.0).sum() >= 5            # the failure is real without gravity
    errs, rejected = _mirror_trials(helipad, table, solver, True, np.random.default_rng(5))
    assert errs.size == 0 or errs.max() < 10.0       # never a mirrored pose with gravity
    assert all(r is RejectReason.GRAVITY for r in rejected)
    if solver in (PoseSolver.COPOSIT, PoseSolver.IPPE):
        # Both branches are candidates: the right one is chosen, not rejected.
        assert len(rejected) == 0


def test_gravity_accepts_within_the_configured_angle(helipad):
    wTc = world_T_cam_looking_at(120.0, 20.0, 40.0)
    keep, uv = view(helipad, wTc)
    true_down = down_in_cam(wTc)
    tilt = cv2.Rodrigues(np.array([np.radians(15.0), 0.0, 0.0]))[0] @ true_down
    cfg = SolverConfig(gravity_max_angle_deg=20.0)
    sol = solution(solve_landmark_pose(helipad[keep], uv[keep], K, DIST, cfg, down_cam=5.0 * tilt))
    assert sol.gravity_angle_deg == pytest.approx(15.0, abs=1e-3)
    r = solve_landmark_pose(helipad[keep], uv[keep], K, DIST, SolverConfig(gravity_max_angle_deg=10.0),
                            down_cam=tilt)
    assert isinstance(r, PoseRejection) and r.reason is RejectReason.GRAVITY


@pytest.mark.parametrize("solver", list(PoseSolver))
def test_collinear_lead_in_cones_are_degenerate(helipad, table, solver):
    lic = [table.index(f"LIC_{k}") for k in range(1, 6)]
    wTc = world_T_cam_looking_at(150.0, 15.0, 30.0, target=helipad[lic].mean(0))
    keep, uv = view(helipad, wTc)
    assert keep[lic].all()
    r = solve_landmark_pose(helipad[lic], uv[lic], K, DIST, SolverConfig(solver=solver))
    assert isinstance(r, PoseRejection) and r.reason is RejectReason.DEGENERATE
    assert "collinear" in r.detail


@pytest.mark.parametrize("solver", list(PoseSolver))
@pytest.mark.parametrize("robust", [RobustMode.LEAVE_ONE_OUT, RobustMode.RANSAC])
def test_a_single_gross_mismatch_is_flagged_or_rejected(helipad, solver, robust):
    rng = np.random.default_rng(17)
    cfg = SolverConfig(solver=solver, robust=robust)
    flagged = 0
    for trial in range(6):
        wTc = world_T_cam_looking_at(rng.uniform(60.0, 200.0), rng.uniform(8.0, 35.0), rng.uniform(0, 360))
        keep, uv = view(helipad, wTc)
        idx = np.flatnonzero(keep)
        assert idx.size >= 6
        noisy = uv[idx] + rng.normal(scale=1.0, size=(idx.size, 2))
        bad = int(rng.integers(idx.size))
        noisy[bad] += rng.choice([-1, 1], size=2) * rng.uniform(25.0, 60.0, size=2)
        r = solve_landmark_pose(helipad[idx], noisy, K, DIST, cfg, down_cam=down_in_cam(wTc))
        if isinstance(r, PoseRejection):
            assert r.reason is RejectReason.RESIDUAL
            continue
        assert not r.inliers[bad] and r.inliers.sum() == idx.size - 1 == r.n_points
        assert np.linalg.norm(r.world_T_cam[:3, 3] - wTc[:3, 3]) < 0.05 * np.linalg.norm(wTc[:3, 3])
        flagged += 1
    assert flagged >= 4                      # mostly repaired, not just refused


def test_without_outlier_search_a_mismatch_is_rejected(helipad):
    wTc = world_T_cam_looking_at(100.0, 20.0, 80.0)
    keep, uv = view(helipad, wTc)
    z = uv[keep].copy()
    z[2] += [40.0, -30.0]
    r = solve_landmark_pose(helipad[keep], z, K, DIST, SolverConfig(robust=RobustMode.NONE))
    assert isinstance(r, PoseRejection) and r.reason is RejectReason.RESIDUAL


def test_too_few_points(helipad):
    wTc = world_T_cam_looking_at(100.0, 20.0, 80.0)
    keep, uv = view(helipad, wTc)
    idx = np.flatnonzero(keep)
    for n, cfg in ((3, SolverConfig()), (0, SolverConfig()), (5, SolverConfig(min_points=6))):
        r = solve_landmark_pose(helipad[idx[:n]], uv[idx[:n]], K, DIST, cfg)
        assert isinstance(r, PoseRejection) and r.reason is RejectReason.TOO_FEW, n
    assert isinstance(solve_landmark_pose(helipad[idx[:4]], uv[idx[:4]], K, DIST), PoseSolution)


def test_non_coplanar_points_need_a_general_solver(helipad):
    wTc = world_T_cam_looking_at(80.0, 25.0, 10.0)
    X = helipad.copy()
    X[::3, 2] += 6.0                                           # a few landmarks on poles
    keep, uv = view(X, wTc)
    for solver in (PoseSolver.COPOSIT, PoseSolver.IPPE):
        r = solve_landmark_pose(X[keep], uv[keep], K, DIST, SolverConfig(solver=solver))
        assert isinstance(r, PoseRejection) and r.reason is RejectReason.DEGENERATE
    sol = solution(solve_landmark_pose(X[keep], uv[keep], K, DIST, SolverConfig(solver=PoseSolver.SQPNP)))
    assert np.linalg.norm(sol.world_T_cam[:3, 3] - wTc[:3, 3]) < 1e-4


# --------------------------------------------------------------------------- covariance


@pytest.mark.parametrize("rng_m,elev", [(100.0, 20.0), (30.0, 45.0)])
def test_covariance_is_consistent_monte_carlo_nees(helipad, rng_m, elev):
    rng = np.random.default_rng(2024)
    sigma = 1.5
    wTc = world_T_cam_looking_at(rng_m, elev, 60.0)
    keep, uv = view(helipad, wTc)
    T_true = gtsam.Pose3(wTc)
    cfg = SolverConfig(pixel_sigma=sigma)
    n_trials = 200
    nees = []
    for _ in range(n_trials):
        z = uv[keep] + rng.normal(scale=sigma, size=(int(keep.sum()), 2))
        sol = solution(solve_landmark_pose(helipad[keep], z, K, DIST, cfg, down_cam=down_in_cam(wTc)))
        xi = gtsam.Pose3.Logmap(T_true.between(gtsam.Pose3(sol.world_T_cam)))
        nees.append(xi @ np.linalg.solve(sol.cov, xi))
    lo, hi = stats.chi2.ppf([0.001, 0.999], 6 * n_trials) / n_trials
    assert lo < np.mean(nees) < hi


def test_pose_covariance_scales_with_sigma_and_refuses_too_few_points(helipad):
    wTc = world_T_cam_looking_at(100.0, 20.0, 60.0)
    keep, _ = view(helipad, wTc)
    c1 = pose_covariance(wTc, helipad[keep], K, DIST, 1.0)
    c2 = pose_covariance(wTc, helipad[keep], K, DIST, 2.0)
    np.testing.assert_allclose(c2, 4.0 * c1, rtol=1e-10)
    np.testing.assert_allclose(c1, c1.T)
    assert np.linalg.eigvalsh(c1).min() > 0
    with pytest.raises(ValueError, match="determine"):
        pose_covariance(wTc, helipad[np.flatnonzero(keep)[:2]], K, DIST, 1.0)


def test_body_pose_fix_moves_pose_and_covariance_to_the_body(helipad):
    wTc = world_T_cam_looking_at(100.0, 20.0, 60.0)
    keep, uv = view(helipad, wTc)
    sol = solution(solve_landmark_pose(helipad[keep], uv[keep], K, DIST))
    # A forward camera 0.43 m below the body origin, pitched down 5 deg (body FLU -> OpenCV).
    R_bc0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    pitch = cv2.Rodrigues(np.array([0.0, np.radians(5.0), 0.0]))[0]
    bTc = np.eye(4)
    bTc[:3, :3] = pitch @ R_bc0
    bTc[:3, 3] = [0.1, 0.0, -0.43]
    fix = body_pose_fix(sol, bTc, t=12.5, arrival=12.6)
    assert isinstance(fix, LandmarkPoseFix) and fix.t == 12.5 and fix.arrival == 12.6
    np.testing.assert_allclose(fix.world_T_body @ bTc, sol.world_T_cam, atol=1e-9)
    Ad = gtsam.Pose3(bTc).AdjointMap()
    np.testing.assert_allclose(fix.cov, Ad @ sol.cov @ Ad.T, rtol=1e-9, atol=1e-15)
    # Monte Carlo through GTSAM: perturb the camera, read the body perturbation.
    rng = np.random.default_rng(8)
    cov_c = np.diag([1e-6, 2e-6, 1.5e-6, 1e-4, 4e-4, 2e-4]) + 1e-7
    sol_small = PoseSolution(world_T_cam=sol.world_T_cam, cov=cov_c, rms_px=0.0, inliers=sol.inliers,
                             solver=sol.solver, n_points=sol.n_points)
    fix2 = body_pose_fix(sol_small, bTc, t=0.0)
    Tc, cTb = gtsam.Pose3(sol.world_T_cam), gtsam.Pose3(bTc).inverse()
    Tb0 = Tc.compose(cTb)
    L = np.linalg.cholesky(cov_c)
    xs = np.array([gtsam.Pose3.Logmap(Tb0.between(Tc.compose(gtsam.Pose3.Expmap(L @ rng.normal(size=6)))
                                                  .compose(cTb)))
                   for _ in range(4000)])
    emp = np.cov(xs.T)
    sd = np.sqrt(np.diag(fix2.cov))
    np.testing.assert_allclose(emp / np.outer(sd, sd), fix2.cov / np.outer(sd, sd), atol=0.08)


# --------------------------------------------------------------------------- input checks


def test_malformed_input_raises(helipad):
    uv = np.zeros((helipad.shape[0], 2))
    with pytest.raises(ValueError, match="uv must be"):
        solve_landmark_pose(helipad, uv[:-1], K, DIST)
    with pytest.raises(ValueError, match="world_pts must be"):
        solve_landmark_pose(helipad[:, :2], uv, K, DIST)
    with pytest.raises(ValueError, match="finite"):
        solve_landmark_pose(helipad, np.full_like(uv, np.inf), K, DIST)
    with pytest.raises(ValueError, match="K must be"):
        solve_landmark_pose(helipad, uv, np.eye(2), DIST)
    with pytest.raises(ValueError, match="dist must be"):
        solve_landmark_pose(helipad, uv, K, [0.1, 0.2])
    with pytest.raises(ValueError, match="down_cam"):
        solve_landmark_pose(helipad, uv, K, DIST, down_cam=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="pixel_sigma"):
        SolverConfig(pixel_sigma=0.0)
    with pytest.raises(ValueError, match="min_points"):
        SolverConfig(min_points=3)
    with pytest.raises(ValueError, match="solver"):
        SolverConfig(solver="coposit")
