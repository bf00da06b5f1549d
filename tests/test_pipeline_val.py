"""VAL pipeline: landmark subsets, poses from rendered frames (tracking, acquisition by verified
shift hypotheses, unresolved far pads), and the VAL EKF closed loop."""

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
                                 run_val_ekf_loop, select_landmarks)
from vgnav.sim import FixParams, Scenario, SimConfig, default_sensors, simulate
from vgnav.sim.camera_sim import landing_camera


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
    """flight and frames of one simulated approach, per camera width (made once each)."""
    made = {}

    def get(width):
        if width not in made:
            cam = landing_camera(rate_hz=1.0, resolution=(width, width * 540 // 1024))
            fl = simulate(SimConfig(scenario=Scenario.LANDING, seed=2, duration=140.0),
                          sensors=default_sensors() + (cam,))
            made[width] = (fl, cam.frames(fl))
        return made[width]
    return get


def _predicted(T, off):
    """The true pose off by ``off`` of the range (along a fixed direction) and 20 * off deg of yaw."""
    T_pred = T.copy()
    T_pred[:3, 3] += off * np.linalg.norm(T[:3, 3]) * np.array([0.8, -0.5, 0.3])
    T_pred[:3, :3] = Rotation.from_euler("z", 20 * off, degrees=True).as_matrix() @ T[:3, :3]
    return T_pred


# Far out (60 s, ~250 m) at the paper's 4096 px the prediction is off by 0.5 % of the range and
# 0.1 deg of yaw; close in (120 s) the loop's predictions are cm-accurate (a metre there is
# ~7 px at 1024 and reaches the paint).
@pytest.mark.parametrize("t_frame, width, tol, off", [(60.0, 4096, 1.5, 0.005), (120.0, 1024, 1.0, 0.0)])
def test_landmark_pose_from_a_rendered_frame(landing, t_frame, width, tol, off):
    fl, frames = landing(width)
    gt = groundtruth_trajectory(fl)
    pts = landmarks_enu(fl.landmarks, LocalFrame.from_origin(fl.origin))
    src = LandmarkPoseSource(frames, fl.landmarks.names, pts, ValPipelineConfig(), fl.t0_ns)
    i = int(np.argmin(np.abs(src.frame_times - t_frame)))
    T = _pose(gt, src.frame_times[i])
    fix = src.solve(i, _predicted(T, off))
    rec: FrameRecord = src.records[-1]
    assert rec.status is FrameStatus.ACCEPTED and rec.n_matched >= 6, rec
    assert isinstance(fix, LandmarkPoseFix) and fix.robust
    err = np.linalg.norm(fix.world_T_body[:3, 3] - T[:3, 3])
    sd = np.sqrt(np.trace(fix.cov[3:, 3:]))
    assert err < tol and err < 4 * sd + 0.05, (err, sd)


def test_far_pad_at_low_resolution_gives_no_pose_rather_than_a_wrong_one(landing):
    # At 1024 px and ~250 m the cones along the TLOF sides and the lead-in line are under
    # 1.5 blob diameters apart: they merge, are left unmatched, and too few remain.
    fl, frames = landing(1024)
    gt = groundtruth_trajectory(fl)
    pts = landmarks_enu(fl.landmarks, LocalFrame.from_origin(fl.origin))
    src = LandmarkPoseSource(frames, fl.landmarks.names, pts, ValPipelineConfig(), fl.t0_ns)
    i = int(np.argmin(np.abs(src.frame_times - 60.0)))
    assert src.solve(i, _pose(gt, src.frame_times[i])) is None
    rec = src.records[-1]
    assert rec.status in (FrameStatus.TOO_FEW, FrameStatus.REJECTED) and rec.n_predicted >= 10, rec
    assert rec.n_matched < 8, rec


def test_innovation_gate_rejects_a_pose_the_prediction_rules_out(landing):
    # The same frame and prediction (1.5 m off): accepted when the prediction's covariance allows
    # the correction, rejected (GATE) when it claims 5 cm; no covariance: no gate.
    fl, frames = landing(1024)
    gt = groundtruth_trajectory(fl)
    pts = landmarks_enu(fl.landmarks, LocalFrame.from_origin(fl.origin))
    i = int(np.argmin(np.abs(frames_times(fl, frames) - 120.0)))
    T = _pose(gt, frames_times(fl, frames)[i])
    T_pred = T.copy()
    T_pred[:3, 3] += [1.2, -0.9, 0.0]
    out = {}
    for name, cov in (("loose", np.eye(3) * 2.0 ** 2), ("tight", np.eye(3) * 0.05 ** 2), ("none", None)):
        src = LandmarkPoseSource(frames, fl.landmarks.names, pts, ValPipelineConfig(), fl.t0_ns)
        out[name] = (src.solve(i, T_pred, cov), src.records[-1])
    for name in ("loose", "none"):
        fix, rec = out[name]
        assert rec.status is FrameStatus.ACCEPTED, rec
        assert np.linalg.norm(fix.world_T_body[:3, 3] - T[:3, 3]) < 0.3
    fix, rec = out["tight"]
    assert fix is None and rec.status is FrameStatus.REJECTED and rec.reason.startswith("GATE"), rec


def frames_times(fl, frames):
    return (np.asarray(frames.stamps_ns) - fl.t0_ns) / 1e9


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
