"""evaluate(): end to end on simulated trajectories with known answers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.errors import VgnavError
from vgnav.metrics import Alignment, evaluate, format_report
from vgnav.metrics.stats import error_stats
from vgnav.trajectory import Trajectory


def _flight(n=400, dt=0.1, t0=1000.0) -> Trajectory:
    """A 3-D lawnmower-ish path with yaw following the heading."""
    t = t0 + np.arange(n) * dt
    s = t - t0
    p = np.column_stack([200 * np.sin(0.05 * s), 20 * s, 50 + 10 * np.sin(0.3 * s)])
    yaw = np.unwrap(np.arctan2(np.gradient(p[:, 1]), np.gradient(p[:, 0])))
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()[:, [3, 0, 1, 2]]
    return Trajectory(t=t, p=p, q_wxyz=q)


def _transformed(traj: Trajectory, r: Rotation, s: float, b: np.ndarray) -> Trajectory:
    """The same motion expressed in another world frame: p' = s R p + b, R' = R R_body."""
    q = (r * traj.rotations).as_quat()[:, [3, 0, 1, 2]]
    return Trajectory(t=traj.t, p=s * r.apply(traj.p) + b, q_wxyz=q)


def test_constant_offset():
    gt = _flight()
    d = np.array([3.0, -4.0, 12.0])  # |d| = 13
    est = Trajectory(t=gt.t, p=gt.p + d, q_wxyz=gt.q_wxyz)
    rep = evaluate(est, gt, Alignment.NONE)
    assert rep.rmse == pytest.approx(13.0) and rep.raw.max == pytest.approx(13.0)
    assert rep.raw.median == pytest.approx(13.0)
    np.testing.assert_allclose(rep.per_axis_rmse, np.abs(d))
    np.testing.assert_allclose(rep.per_axis_mean_abs, np.abs(d))
    assert rep.success_rate == 1.0
    assert rep.ate_rmse == pytest.approx(13.0)
    np.testing.assert_allclose(rep.ise, d ** 2 * (gt.t[-1] - gt.t[0]), rtol=1e-9)
    assert rep.rpe.trans_rmse == pytest.approx(0.0, abs=1e-9)
    # SE3 alignment removes a pure offset
    rep3 = evaluate(est, gt, Alignment.SE3)
    assert rep3.ate_rmse == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(rep3.alignment.offset, -d, atol=1e-9)
    assert rep3.rmse == pytest.approx(13.0)  # unaligned metrics do not depend on alignment
    np.testing.assert_allclose(rep3.ise_aligned, 0.0, atol=1e-12)


def test_success_rate_over_the_path():
    gt = _flight()
    err = np.zeros((len(gt), 3))
    err[200:, 0] = 30.0  # beyond 25 m from sample 200 on
    est = Trajectory(t=gt.t, p=gt.p + err, q_wxyz=gt.q_wxyz)
    rep = evaluate(est, gt, Alignment.NONE)
    seg = np.linalg.norm(np.diff(gt.p, axis=0), axis=1)
    assert rep.success_rate == pytest.approx(seg[:199].sum() / seg.sum())
    assert rep.path_length == pytest.approx(seg.sum())


@pytest.mark.parametrize("mode, scale", [(Alignment.SE3, 1.0), (Alignment.SIM3, 0.37),
                                         (Alignment.AFFINE, 0.37)])
def test_alignment_removes_frame_change(mode, scale):
    gt = _flight()
    r = Rotation.from_rotvec([0.05, -0.1, 1.3])
    est = _transformed(gt, r, scale, np.array([500.0, -20.0, 7.0]))
    rep = evaluate(est, gt, mode)
    assert rep.rmse > 100.0
    assert rep.ate_rmse == pytest.approx(0.0, abs=1e-6)
    assert rep.rpe.trans_rmse == pytest.approx(0.0, abs=1e-6)
    assert rep.rpe.rot_rmse_deg == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(rep.alignment.rotation, r.inv().as_matrix(), atol=1e-8)
    if mode is Alignment.SIM3:
        assert rep.alignment.scale == pytest.approx(1 / scale, rel=1e-9)


def test_se3_cannot_fix_scale_but_sim3_can():
    gt = _flight()
    est = _transformed(gt, Rotation.identity(), 2.0, np.zeros(3))
    assert evaluate(est, gt, Alignment.SE3).ate_rmse > 10.0
    assert evaluate(est, gt, Alignment.SIM3).ate_rmse == pytest.approx(0.0, abs=1e-6)


def test_affine_axis_undoes_per_axis_scaling():
    gt = _flight()
    p = gt.p * [0.5, 2.0, 0.1] + [10.0, 0.0, -3.0]
    est = Trajectory(t=gt.t, p=p, q_wxyz=gt.q_wxyz)
    rep = evaluate(est, gt, Alignment.AFFINE_AXIS)
    assert rep.ate_rmse == pytest.approx(0.0, abs=1e-8)
    np.testing.assert_allclose(np.diag(rep.alignment.linear), [2.0, 0.5, 10.0], rtol=1e-9)
    assert evaluate(est, gt, Alignment.SIM3).ate_rmse > 1.0


def test_ate_matches_independent_computation_with_noise():
    gt = _flight()
    rng = np.random.default_rng(3)
    noise = rng.normal(scale=2.0, size=gt.p.shape)
    est = Trajectory(t=gt.t, p=gt.p + noise, q_wxyz=gt.q_wxyz)
    rep = evaluate(est, gt, Alignment.NONE)
    norms = np.linalg.norm(noise, axis=1)
    assert rep.rmse == pytest.approx(np.sqrt(np.mean(norms ** 2)))
    assert rep.raw.median == pytest.approx(np.median(norms))
    rep_se3 = evaluate(est, gt, Alignment.SE3)
    assert rep_se3.ate_rmse <= rep.rmse  # least squares can only reduce the error
    ref = error_stats(rep_se3.alignment.apply(est.p) - gt.p)
    assert rep_se3.ate == ref


def test_interpolated_ground_truth_and_drops():
    gt = _flight(n=400, dt=0.1)
    t_est = np.arange(gt.t[0] - 1.0, gt.t[-1] + 1.0, 0.3) + 0.05  # between GT samples
    inside = (t_est >= gt.t[0]) & (t_est <= gt.t[-1])
    gi = gt.interpolate(t_est[inside])
    est = Trajectory(t=t_est[inside], p=gi.p + [1.0, 0, 0], q_wxyz=gi.q_wxyz)
    rep = evaluate(est, gt, Alignment.NONE)
    assert rep.rmse == pytest.approx(1.0)
    assert rep.n_matched == inside.sum() and rep.n_dropped_outside == 0
    full = Trajectory(t=t_est, p=np.zeros((t_est.size, 3)),
                      q_wxyz=np.tile([1.0, 0, 0, 0], (t_est.size, 1)))
    rep2 = evaluate(full, gt, Alignment.NONE)
    assert rep2.n_dropped_outside == (~inside).sum() and rep2.n_est == t_est.size
    assert rep2.n_matched == inside.sum()


def test_nees_from_cov_argument_and_from_trajectory():
    gt = _flight(n=300)
    rng = np.random.default_rng(77)
    sig = np.array([2.0, 3.0, 5.0])
    err = rng.normal(size=gt.p.shape) * sig
    est = Trajectory(t=gt.t, p=gt.p + err, q_wxyz=gt.q_wxyz)
    cov = np.tile(np.diag(sig ** 2), (len(gt), 1, 1))
    expected = np.mean(np.sum((err / sig) ** 2, axis=1))
    # covariance file covering only every other sample: NEES uses the 150 matches
    rep = evaluate(est, gt, Alignment.NONE, cov=(gt.t[::2], cov[::2]))
    assert rep.nees.n == 150
    assert rep.nees.mean == pytest.approx(np.mean(np.sum((err[::2] / sig) ** 2, axis=1)))
    est_c = Trajectory(t=gt.t, p=est.p, q_wxyz=gt.q_wxyz, cov_p=cov)
    assert evaluate(est_c, gt, Alignment.NONE).nees.mean == pytest.approx(expected)
    assert evaluate(est, gt, Alignment.NONE).nees is None


def test_to_dict_is_json_and_text_mentions_numbers():
    gt = _flight(n=50)
    est = Trajectory(t=gt.t, p=gt.p + [0.0, 0.0, 2.0], q_wxyz=gt.q_wxyz)
    rep = evaluate(est, gt, Alignment.SIM3, rpe_delta=100.0)  # no RPE pair: NaN -> null
    d = json.loads(json.dumps(rep.to_dict(), allow_nan=False))
    assert d["position_error_m"]["rmse"] == pytest.approx(2.0)
    assert d["rpe"]["trans_rmse_m"] is None and d["rpe"]["n_pairs"] == 0
    assert d["alignment"]["mode"] == "sim3" and "s" in d["alignment"]
    assert d["nees"] is None
    text = format_report(rep)
    assert "2.000 m" in text and "sim3" in text and "n/a" in text


def test_too_few_matches():
    gt = _flight(n=50)
    est = Trajectory(t=gt.t + 1e4, p=gt.p, q_wxyz=gt.q_wxyz)
    with pytest.raises(VgnavError, match="same clock"):
        evaluate(est, gt)
