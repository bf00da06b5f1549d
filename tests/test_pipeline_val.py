"""VAL pipeline: shift vote, camera rotation by a pixel shift, landmark subsets, poses from rendered frames,
and the VAL EKF closed loop."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.errors import VgnavError
from vgnav.estimation.measurements import LandmarkPoseFix
from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
from vgnav.estimation.val_ekf import ValEkfConfig
from vgnav.geo import LocalFrame
from vgnav.landmarks import landmarks_enu
from vgnav.pipelines.bootstrap import bootstrap_prior
from vgnav.pipelines.val import (FrameRecord, FrameStatus, LandmarkPoseSource, LandmarkSelection, ValPipelineConfig,
                                 image_shift_vote, rotate_camera_by_shift, run_val_ekf_loop, select_landmarks)
from vgnav.sim import FixParams, Scenario, SimConfig, default_sensors, simulate
from vgnav.sim.camera_sim import landing_camera
from vgnav.vision.camera import PinholeCamera
from vgnav.vision.render import project_world


def test_shift_vote_finds_the_common_offset_among_clutter():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 600, (10, 2))
    D = np.vstack([P + [20.0, -5.0] + rng.normal(0, 0.3, (10, 2)), rng.uniform(0, 600, (15, 2))])
    shift, support = image_shift_vote(P, D, 60.0)
    np.testing.assert_allclose(shift, [20.0, -5.0], atol=0.5)
    assert support >= 9
    assert image_shift_vote(P, rng.uniform(0, 600, (3, 2)), 5.0) is None  # no consensus
    assert image_shift_vote(P, np.zeros((0, 2)), 60.0) is None


def test_rotate_camera_moves_projections_by_the_shift():
    cam = PinholeCamera.from_fov(640, 480, 60.0)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.2, -0.1, 0.3]).as_matrix()
    p = (T[:3, :3] @ np.array([[0.5, 0.2, 40.0], [-1.0, 0.4, 60.0]]).T).T
    uv0, _ = project_world(cam, T, p)
    uv1, _ = project_world(cam, rotate_camera_by_shift(T, np.array([12.0, -7.0]), cam.fx, cam.fy), p)
    np.testing.assert_allclose(uv1 - uv0, [[12.0, -7.0]] * 2, atol=0.3)


def test_select_landmarks():
    names = ("TLOF_1", "LIC_2", "FATO_NE", "SA_SW")
    pts = np.arange(12.0).reshape(4, 3)
    n, p = select_landmarks(names, pts, LandmarkSelection.CONES)
    assert n == ("TLOF_1", "LIC_2") and p.shape == (2, 3)
    assert select_landmarks(names, pts, LandmarkSelection.ALL)[0] == names
    with pytest.raises(VgnavError):
        select_landmarks(("FATO_NE",), pts[:1], LandmarkSelection.CONES)


def _pose(gt, t):
    g = gt.interpolate(np.array([t]))
    T = np.eye(4)
    q = g.q_wxyz[0]
    T[:3, :3] = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    T[:3, 3] = g.p[0]
    return T


@pytest.fixture(scope="module")
def landing():
    cam = landing_camera(rate_hz=1.0, resolution=(1024, 540))
    fl = simulate(SimConfig(scenario=Scenario.LANDING, seed=2, duration=140.0), sensors=default_sensors() + (cam,))
    return fl, cam.frames(fl)


@pytest.mark.parametrize("t_frame, tol, off", [(60.0, 12.0, 0.005), (120.0, 1.0, 0.0)])
def test_landmark_pose_from_a_rendered_frame(landing, t_frame, tol, off):
    fl, frames = landing
    gt = groundtruth_trajectory(fl)
    pts = landmarks_enu(fl.landmarks, LocalFrame.from_origin(fl.origin))
    src = LandmarkPoseSource(frames, fl.landmarks.names, pts, ValPipelineConfig(), fl.t0_ns)
    i = int(np.argmin(np.abs(src.frame_times - t_frame)))
    T = _pose(gt, src.frame_times[i])
    # Far out the prediction is off by 0.5 % of the range (~4 px) and 0.1 deg of yaw; close in
    # the loop's predictions are cm-accurate (a metre there is ~7 px and reaches the paint).
    T_pred = T.copy()
    T_pred[:3, 3] += off * np.linalg.norm(T[:3, 3]) * np.array([0.8, -0.5, 0.3])
    T_pred[:3, :3] = Rotation.from_euler("z", 20 * off, degrees=True).as_matrix() @ T[:3, :3]
    fix = src.solve(i, T_pred)
    rec: FrameRecord = src.records[-1]
    assert rec.status is FrameStatus.ACCEPTED and rec.n_matched >= 6, rec
    assert isinstance(fix, LandmarkPoseFix) and fix.robust
    err = np.linalg.norm(fix.world_T_body[:3, 3] - T[:3, 3])
    sd = np.sqrt(np.trace(fix.cov[3:, 3:]))
    assert err < tol and err < 4 * sd + 0.05, (err, sd)


class _TruthPoseSource:
    """A stand-in for LandmarkPoseSource: noisy true poses every frame (tests the loop, not vision)."""

    def __init__(self, gt, times, sigma, rng):
        self.gt, self.frame_times, self.sigma, self.rng = gt, np.asarray(times), sigma, rng
        self.records: list = []
        self.calls: list[float] = []

    def solve(self, i, world_T_body_pred):
        t = float(self.frame_times[i])
        if world_T_body_pred is None:
            self.records.append(FrameRecord(t=t, status=FrameStatus.NO_PRIOR))
            return None
        self.calls.append(t)
        T = _pose(self.gt, t)
        T[:3, 3] += self.rng.normal(0.0, self.sigma, 3)
        self.records.append(FrameRecord(t=t, status=FrameStatus.ACCEPTED, n_matched=8))
        return LandmarkPoseFix(t=t, world_T_body=T, cov=np.eye(6))


def test_val_ekf_loop_updates_at_the_paper_step_and_tracks_the_truth():
    fl = simulate(SimConfig(scenario=Scenario.LANDING, seed=3, duration=60.0,
                            fix=replace(FixParams(), outages=((25.0, 100.0),))))
    stream = flight_stream(fl)
    gt = groundtruth_trajectory(fl)
    _ts, t_avail, prior = bootstrap_prior(stream)
    src = _TruthPoseSource(gt, np.arange(0.0, 59.0, 0.1), 1.0, np.random.default_rng(4))
    res = run_val_ekf_loop(src, stream.imu_t, stream.imu_gyro, stream.imu_accel, ValEkfConfig(), t_avail, prior)
    steps = np.diff(src.calls)
    assert steps.min() >= 2.38 - 1e-6 and steps.max() < 2.38 + 0.11  # one solve per 2.38 s step
    tr = res.trajectory
    late = tr.t > t_avail + 10.0
    err = np.linalg.norm(tr.p[late] - gt.interpolate(tr.t[late]).p, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 6.0  # 1 m pose noise, R = 5 m: a few metres
    assert np.all(np.isfinite(tr.cov_p[late]))
