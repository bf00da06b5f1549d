"""COPOSIT (vgnav.vision.coposit) against simulated views of the AFRC helipad.

Truth is independent of the code under test: camera poses are built here by a
look-at construction, image points are projected with OpenCV
(``cv2.projectPoints`` on an identity camera), and reference poses come from
OpenCV's solvers.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vgnav.geo import LocalFrame
from vgnav.landmarks import afrc_helipad_centre, afrc_landmarks, landmarks_enu
from vgnav.vision.coposit import (
    CopositIteration,
    CopositOptions,
    coposit,
    coposit_on_plane,
    plane_frame,
)


@pytest.fixture(scope="module")
def helipad() -> np.ndarray:
    """AFRC landmarks in ENU about the helipad centre (on the ellipsoid: ~0.1 mm off a plane)."""
    return landmarks_enu(afrc_landmarks(), LocalFrame.from_origin(afrc_helipad_centre()))


@pytest.fixture(scope="module")
def flat(helipad) -> np.ndarray:
    """The same landmarks on the exact plane U = 0."""
    f = helipad.copy()
    f[:, 2] = 0.0
    return f


def cam_T_world_looking_at(rng_m: float, elev_deg: float, az_deg: float,
                           target=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Camera (OpenCV axes) at slant range/elevation/azimuth from ``target``, looking at it, no roll."""
    e, a = np.radians(elev_deg), np.radians(az_deg)
    tgt = np.asarray(target, dtype=float)
    pos = tgt + rng_m * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    z = tgt - pos
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_wc = np.column_stack([x, y, z])
    T = np.eye(4)
    T[:3, :3] = R_wc.T
    T[:3, 3] = -R_wc.T @ pos
    return T


def normalised_view(X: np.ndarray, cTw: np.ndarray, half_fov=(0.9, 0.5)):
    """OpenCV projection on an identity camera; only points in front and inside the field of view."""
    rvec = cv2.Rodrigues(cTw[:3, :3])[0]
    xn, _ = cv2.projectPoints(X, rvec, cTw[:3, 3].reshape(3, 1), np.eye(3), None)
    xn = xn.reshape(-1, 2)
    z = X @ cTw[2, :3] + cTw[2, 3]
    keep = (z > 1.0) & (np.abs(xn[:, 0]) < half_fov[0]) & (np.abs(xn[:, 1]) < half_fov[1])
    return X[keep], xn[keep]


def rot_err_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(R1 @ R2.T)[0])))


VIEWS = [(r, e) for r in (10.0, 30.0, 100.0, 400.0) for e in (10.0, 45.0, 85.0)]


@pytest.mark.parametrize("rng_m,elev", VIEWS)
def test_noise_free_views_are_recovered_exactly(flat, rng_m, elev):
    cTw = cam_T_world_looking_at(rng_m, elev, az_deg=37.0)
    X, xn = normalised_view(flat, cTw)
    assert X.shape[0] >= 4
    sols = coposit(X, xn)
    best = sols[0]
    assert best.converged
    assert rot_err_deg(best.R, cTw[:3, :3]) < 1e-7
    assert np.linalg.norm(best.t - cTw[:3, 3]) < 1e-8 * rng_m
    assert best.rms < 1e-12
    assert [s.rms for s in sols] == sorted(s.rms for s in sols)


def test_points_on_the_ellipsoid_are_accepted_and_nearly_exact(helipad):
    # ENU landmarks on the ellipsoid lie ~0.1 mm off a plane: within max_out_of_plane.
    cTw = cam_T_world_looking_at(150.0, 20.0, -60.0)
    X, xn = normalised_view(helipad, cTw)
    best = coposit(X, xn)[0]
    assert rot_err_deg(best.R, cTw[:3, :3]) < 1e-3
    assert np.linalg.norm(best.t - cTw[:3, 3]) < 1e-3


def test_any_plane_works_not_only_z0(flat):
    """Move the helipad and the camera by one rigid transform: the pose moves with them."""
    rng = np.random.default_rng(4)
    G = np.eye(4)
    G[:3, :3] = cv2.Rodrigues(rng.normal(size=3))[0]
    G[:3, 3] = rng.normal(scale=500.0, size=3)
    cTw = cam_T_world_looking_at(120.0, 30.0, 200.0)
    X, xn = normalised_view(flat, cTw)
    Xg = X @ G[:3, :3].T + G[:3, 3]
    cTg = cTw @ np.linalg.inv(G)        # same camera, new world frame
    best = coposit(Xg, xn)[0]
    assert rot_err_deg(best.R, cTg[:3, :3]) < 1e-7
    assert np.linalg.norm(best.t - cTg[:3, 3]) < 1e-6


def test_classic_iteration_agrees_on_oblique_far_views(flat):
    """The paper's plain substitution converges where the view is oblique and far."""
    for rng_m, elev, az in ((200.0, 10.0, 0.0), (400.0, 25.0, 120.0), (150.0, 15.0, 250.0)):
        cTw = cam_T_world_looking_at(rng_m, elev, az)
        X, xn = normalised_view(flat, cTw)
        classic = coposit(X, xn, CopositOptions(iteration=CopositIteration.CLASSIC))[0]
        newton = coposit(X, xn)[0]
        assert classic.converged
        assert rot_err_deg(classic.R, cTw[:3, :3]) < 1e-6
        assert rot_err_deg(classic.R, newton.R) < 1e-6
        assert classic.iterations > newton.iterations


def test_newton_converges_where_plain_substitution_is_unstable(flat):
    """Nearly face-on at 100 m: the true fixed point repels plain substitution."""
    cTw = cam_T_world_looking_at(100.0, 85.0, 57.3)
    X, xn = normalised_view(flat, cTw)
    newton = coposit(X, xn)[0]
    assert rot_err_deg(newton.R, cTw[:3, :3]) < 1e-7
    classic = coposit(X, xn, CopositOptions(iteration=CopositIteration.CLASSIC))[0]
    assert rot_err_deg(classic.R, cTw[:3, :3]) > 1.0


def test_rms_is_the_reprojection_error(flat):
    rng = np.random.default_rng(11)
    cTw = cam_T_world_looking_at(80.0, 30.0, 10.0)
    X, xn = normalised_view(flat, cTw)
    noisy = xn + rng.normal(scale=1e-3, size=xn.shape)
    for s in coposit(X, noisy):
        proj, _ = cv2.projectPoints(X, cv2.Rodrigues(s.R)[0], s.t.reshape(3, 1), np.eye(3), None)
        rms = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - noisy) ** 2, axis=1)))
        assert s.rms == pytest.approx(rms, rel=1e-9)
        np.testing.assert_allclose(s.cam_T_world[:3, :3], s.R)
        assert np.allclose(s.R @ s.R.T, np.eye(3), atol=1e-9) and np.linalg.det(s.R) > 0


def test_two_branches_far_away_are_mirror_candidates(flat):
    """4 TLOF cones far away: both branches explain the image almost equally well."""
    cTw = cam_T_world_looking_at(300.0, 20.0, 75.0)
    X, xn = normalised_view(flat[[0, 2, 4, 6]], cTw)
    rng = np.random.default_rng(2)
    noisy = xn + rng.normal(scale=1e-3, size=xn.shape)
    sols = coposit(X, noisy)
    assert len(sols) == 2
    assert rot_err_deg(sols[0].R, sols[1].R) > 5.0             # really different poses
    assert sols[1].rms < 3e-3                                  # both consistent with the noise
    ref = min(rot_err_deg(s.R, cTw[:3, :3]) for s in sols)
    assert ref < 5.0                                           # one of them is the truth


def test_accuracy_matches_opencv_ippe_under_noise(flat):
    """Oblique approach views, 1 px-like noise: COPOSIT's errors are IPPE's (statistically)."""
    rng = np.random.default_rng(123)
    f = 700.0
    e_cop, e_ippe = [], []
    for _ in range(60):
        cTw = cam_T_world_looking_at(rng.uniform(60.0, 300.0), rng.uniform(5.0, 40.0),
                                     rng.uniform(0.0, 360.0), target=rng.normal(0, 3, 3) * [1, 1, 0])
        X, xn = normalised_view(flat, cTw)
        if X.shape[0] < 8:
            continue
        noisy = xn + rng.normal(scale=1.0 / f, size=xn.shape)
        pos_true = -cTw[:3, :3].T @ cTw[:3, 3]
        best = coposit(X, noisy)[0]
        e_cop.append(np.linalg.norm(-best.R.T @ best.t - pos_true))
        _, rvecs, tvecs, errs = cv2.solvePnPGeneric(X, noisy.reshape(-1, 1, 2), np.eye(3), None,
                                                    flags=cv2.SOLVEPNP_IPPE)
        k = int(np.argmin(np.asarray(errs).ravel()))
        R = cv2.Rodrigues(rvecs[k])[0]
        e_ippe.append(np.linalg.norm(-R.T @ tvecs[k].ravel() - pos_true))
    assert len(e_cop) >= 40
    assert np.median(e_cop) < 1.3 * np.median(e_ippe)
    assert np.percentile(e_cop, 90) < 1.5 * np.percentile(e_ippe, 90)


def test_on_plane_entry_point_matches(flat):
    cTw = cam_T_world_looking_at(90.0, 35.0, 300.0)
    X, xn = normalised_view(flat, cTw)
    a = coposit(X, xn)[0]
    b = coposit_on_plane(plane_frame(X), xn)[0]
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.t, b.t)


def test_plane_frame_is_a_right_handed_fit(flat):
    pf = plane_frame(flat + [10.0, -5.0, 3.0])
    np.testing.assert_allclose(pf.basis @ pf.basis.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(pf.basis) == pytest.approx(1.0)
    assert abs(abs(pf.basis[2, 2]) - 1.0) < 1e-12                 # normal = +-U
    np.testing.assert_allclose(pf.centroid, flat.mean(axis=0) + [10.0, -5.0, 3.0])
    assert np.abs(pf.out_of_plane).max() < 1e-9
    # Lead-in cones are nearly on a line.
    assert plane_frame(flat[7:12]).conditioning < 0.05 < plane_frame(flat).conditioning


def test_bad_input_is_refused(flat):
    xn = np.zeros((flat.shape[0], 2))
    with pytest.raises(ValueError, match="at least 4"):
        coposit(flat[:3], xn[:3])
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        coposit(flat, xn[:-1])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        coposit(flat[:, :2], xn)
    with pytest.raises(ValueError, match="finite"):
        coposit(flat, np.full_like(xn, np.nan))
    line = np.column_stack([np.arange(6.0), 2.0 * np.arange(6.0), np.zeros(6)])
    with pytest.raises(ValueError, match="collinear"):
        coposit(line, np.zeros((6, 2)))
    cube = np.array([[x, y, z] for x in (0, 10) for y in (0, 10) for z in (0, 10)], dtype=float)
    with pytest.raises(ValueError, match="not coplanar"):
        coposit(cube, np.zeros((8, 2)))
