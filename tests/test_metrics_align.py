"""Umeyama SE3/Sim3 and affine alignment against closed forms and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.errors import VgnavError
from vgnav.metrics.align import (Alignment, affine_axis_fit, affine_fit, fit_alignment,
                                 nearest_rotation, umeyama)


@pytest.mark.parametrize("seed", range(5))
def test_recovers_random_similarity_exactly(seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(scale=50.0, size=(40, 3))
    r_true = Rotation.random(random_state=seed).as_matrix()
    s_true = rng.uniform(0.2, 5.0)
    t_true = rng.normal(scale=100.0, size=3)
    dst = s_true * src @ r_true.T + t_true
    r, t, s = umeyama(src, dst, with_scale=True)
    np.testing.assert_allclose(r, r_true, atol=1e-9)
    np.testing.assert_allclose(t, t_true, atol=1e-9 * 100)
    assert s == pytest.approx(s_true, rel=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_recovers_rigid_transform_without_scale():
    rng = np.random.default_rng(10)
    src = rng.uniform(-20, 20, size=(30, 3))
    r_true = Rotation.from_euler("zyx", [170, -30, 45], degrees=True).as_matrix()
    t_true = np.array([5.0, -3.0, 100.0])
    r, t, s = umeyama(src, src @ r_true.T + t_true, with_scale=False)
    assert s == 1.0
    np.testing.assert_allclose(r, r_true, atol=1e-9)
    np.testing.assert_allclose(t, t_true, atol=1e-9)


def test_pure_translation_is_mean_difference():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(25, 3)) * [30, 20, 5]
    dst = src + [7.0, -2.0, 1.5]
    r, t, s = umeyama(src, dst, with_scale=False)
    np.testing.assert_allclose(r, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(t, (dst - src).mean(axis=0), atol=1e-12)


def test_sim3_scale_is_ratio_of_rms_spreads():
    # Exact case: dst is a rotated, scaled, shifted copy of src.
    rng = np.random.default_rng(4)
    src = rng.normal(size=(60, 3)) * [10, 3, 1]
    r_true = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    dst = 2.75 * src @ r_true.T - [1, 2, 3]

    def rms_spread(x):
        return np.sqrt(np.mean(np.sum((x - x.mean(axis=0)) ** 2, axis=1)))

    _, _, s = umeyama(src, dst, with_scale=True)
    assert s == pytest.approx(rms_spread(dst) / rms_spread(src), rel=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_rotation_matches_scipy_align_vectors_on_noisy_data(seed):
    rng = np.random.default_rng(100 + seed)
    src = rng.normal(scale=10.0, size=(80, 3))
    r_true = Rotation.random(random_state=seed + 7)
    dst = r_true.apply(src) + [3, 4, 5] + rng.normal(scale=0.8, size=src.shape)
    r, t, _ = umeyama(src, dst, with_scale=False)
    src_c, dst_c = src - src.mean(axis=0), dst - dst.mean(axis=0)
    r_ref, _ = Rotation.align_vectors(dst_c, src_c)  # dst_c ≈ R src_c
    np.testing.assert_allclose(r, r_ref.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(t, dst.mean(axis=0) - r @ src.mean(axis=0), atol=1e-9)


def test_reflected_data_gives_proper_rotation():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(20, 3)) * [10, 5, 2]
    dst = src * [1, 1, -1]  # a mirror image: best rotation must still have det +1
    r, _, _ = umeyama(src, dst, with_scale=False)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    r_ref, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    np.testing.assert_allclose(r, r_ref.as_matrix(), atol=1e-8)


def test_sim3_on_coincident_points_is_an_error():
    src = np.tile([1.0, 2.0, 3.0], (5, 1))
    with pytest.raises(VgnavError, match="Sim3"):
        umeyama(src, src + 1.0, with_scale=True)


def test_too_few_points():
    with pytest.raises(VgnavError, match="at least 2"):
        umeyama(np.zeros((1, 3)), np.zeros((1, 3)), with_scale=False)


def test_affine_recovers_random_affine_exactly():
    rng = np.random.default_rng(6)
    src = rng.normal(scale=20.0, size=(50, 3))
    a_true = rng.normal(size=(3, 3)) + 2 * np.eye(3)
    b_true = rng.normal(scale=30, size=3)
    a, b, rank = affine_fit(src, src @ a_true.T + b_true)
    assert rank == 3
    np.testing.assert_allclose(a, a_true, atol=1e-9)
    np.testing.assert_allclose(b, b_true, atol=1e-8)


def test_affine_matches_normal_equations_on_noisy_data():
    rng = np.random.default_rng(7)
    src = rng.normal(scale=5.0, size=(100, 3))
    dst = src @ np.diag([3.0, 0.5, 1.2]).T + rng.normal(size=src.shape) + 4.0
    a, b, _ = affine_fit(src, dst)
    # Independent: normal equations of dst ≈ [src 1] M.
    x = np.column_stack([src, np.ones(len(src))])
    m = np.linalg.solve(x.T @ x, x.T @ dst)
    np.testing.assert_allclose(a, m[:3].T, atol=1e-10)
    np.testing.assert_allclose(b, m[3], atol=1e-10)


def test_affine_on_planar_path_keeps_identity_out_of_plane():
    rng = np.random.default_rng(8)
    src = np.column_stack([rng.normal(size=(30, 2)) * 50, np.full(30, 10.0)])
    dst = np.column_stack([2 * src[:, 0] + 1, 0.5 * src[:, 1] - 3, np.full(30, 120.0)])
    a, b, rank = affine_fit(src, dst)
    assert rank == 2
    np.testing.assert_allclose(src @ a.T + b, dst, atol=1e-9)
    np.testing.assert_allclose(a[:, 2], [0, 0, 1], atol=1e-12)


def test_affine_axis_is_per_axis_regression():
    rng = np.random.default_rng(9)
    src = rng.normal(scale=10, size=(40, 3))
    dst = src * [2.0, -0.5, 3.0] + [1, 2, 3] + rng.normal(scale=0.1, size=src.shape)
    a, b, rank = affine_axis_fit(src, dst)
    assert rank == 3
    for k in range(3):
        slope, intercept = np.polyfit(src[:, k], dst[:, k], 1)
        assert a[k] == pytest.approx(slope, rel=1e-10)
        assert b[k] == pytest.approx(intercept, abs=1e-9)


def test_affine_axis_constant_axis_keeps_unit_scale():
    src = np.column_stack([np.arange(10.0), np.arange(10.0) ** 2, np.full(10, 5.0)])
    dst = src * [2, 3, 1] + [0, 0, 7.5]
    a, b, rank = affine_axis_fit(src, dst)
    assert rank == 2
    np.testing.assert_allclose(a, [2, 3, 1], atol=1e-12)
    np.testing.assert_allclose(b, [0, 0, 7.5], atol=1e-9)


def test_fit_alignment_modes_apply():
    rng = np.random.default_rng(11)
    src = rng.normal(scale=10, size=(30, 3))
    r_true = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix()
    dst = 1.5 * src @ r_true.T + [1, 2, 3]
    for mode in (Alignment.SIM3, Alignment.AFFINE):
        res = fit_alignment(mode, src, dst)
        np.testing.assert_allclose(res.apply(src), dst, atol=1e-9)
        np.testing.assert_allclose(res.rotation, r_true, atol=1e-9)
    none = fit_alignment(Alignment.NONE, src, dst)
    np.testing.assert_array_equal(none.apply(src), src)
    se3 = fit_alignment(Alignment.SE3, src, dst)
    assert se3.scale == 1.0 and set(se3.to_dict()) == {"mode", "R", "t"}
    assert fit_alignment(Alignment.SIM3, src, dst).to_dict()["s"] == pytest.approx(1.5)


def test_nearest_rotation_of_scaled_rotation():
    r = Rotation.from_rotvec([1.0, -0.5, 0.2]).as_matrix()
    np.testing.assert_allclose(nearest_rotation(3.0 * r), r, atol=1e-12)
