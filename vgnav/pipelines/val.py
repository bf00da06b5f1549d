"""VAL: camera frames -> landmark matches -> COPOSIT/PnP pose -> estimator.

One :class:`LandmarkPoseSource` does the per-frame work for every estimator:
project the known landmarks from the predicted pose, detect and match them
(:mod:`vgnav.vision.landmarks_fe`), solve the pose (:mod:`vgnav.vision.pose_solvers`)
with the branch that agrees with the predicted gravity direction, and turn it
into a :class:`~vgnav.estimation.measurements.LandmarkPoseFix`. It is driven

* by the smoothers/filter through :class:`LandmarkFrontendInLoop` (the
  driver's :class:`~vgnav.estimation.frontend.FrameFrontend` protocol: the
  prediction comes from the factor graph), and
* by :func:`run_val_ekf_loop`, the paper's closed loop, where the 9-state EKF
  predicts the landmarks.

Acquisition: while no pose has been accepted for ``reacquire_after_s`` (at the
start, after an outage) the prediction may be off by tens of pixels (heading
from a short GNSS course). The source then votes for the common image shift
between predictions and detections in wide windows, rotates the predicted camera
by it, and matches with the normal gate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation

from vgnav.errors import VgnavError
from vgnav.estimation.factors import StatePrior
from vgnav.estimation.frontend import NavPrediction
from vgnav.estimation.measurements import LandmarkPoseFix
from vgnav.estimation.val_ekf import PAPER_TIMESTEP_S, ValEkf, ValEkfConfig
from vgnav.estimation.val_ekf_model import x0_from_pose
from vgnav.flight import ns_to_s
from vgnav.trajectory import Trajectory, xyzw_to_wxyz
from vgnav.vision.frames import FrameSource
from vgnav.vision.landmarks_fe import LandmarkFrontend, LandmarkFrontendConfig
from vgnav.vision.pose_solvers import (PoseRejection, PoseSolution, SolverConfig, body_pose_fix,
                                       solve_landmark_pose)

__all__ = ["LandmarkSelection", "select_landmarks", "FrameRecord", "FrameStatus", "LandmarkFrontendInLoop", "LandmarkPoseSource", "ValEkfLoopResult",
           "ValPipelineConfig", "image_shift_vote", "rotate_camera_by_shift", "run_val_ekf_loop"]


class LandmarkSelection(Enum):
    """Which known landmarks the pose is solved from."""

    ALL = "all"        # every landmark in the table (night: every one is a light)
    CONES = "cones"    # the point-like cones only (TLOF_*, LIC_*): by day the painted FATO/SA
                       # corners are seen at grazing angles, where Harris cannot localise them


def select_landmarks(names, points_enu: np.ndarray, selection: LandmarkSelection) -> tuple[tuple[str, ...], np.ndarray]:
    """The landmark subset used for the pose (raises VgnavError when it leaves none)."""
    names = tuple(names)
    pts = np.asarray(points_enu, float).reshape(-1, 3)
    if selection is LandmarkSelection.ALL:
        return names, pts
    keep = [i for i, n in enumerate(names) if n.upper().startswith(("TLOF", "LIC"))]
    if not keep:
        raise VgnavError("no cone landmarks (names TLOF_*, LIC_*) in the landmark table; use all landmarks")
    return tuple(names[i] for i in keep), pts[keep]


class FrameStatus(Enum):
    """Outcome of one frame."""

    NO_PRIOR = "no-prior"          # the estimator was not initialised yet
    NOT_IN_VIEW = "not-in-view"    # fewer than min_matches landmarks predicted in view
    TOO_FEW = "too-few-matches"    # fewer than min_matches matched
    REJECTED = "rejected"          # the solver refused (degenerate, gravity, residual, ...)
    ACCEPTED = "accepted"


@dataclass(frozen=True)
class ValPipelineConfig:
    """Options of the VAL front-end chain.

    Attributes:
        frontend: landmark detection and matching. The front-end's common-shift consensus
            stays off: with the equally spaced lead-in cones it can slide every cone onto
            its neighbour (measured: 7 m height bias on the AFRC approach).
        solver: pose solver (COPOSIT by default) and its checks; the pixel sigma
            (0.6 px) is what the simulated cone blobs achieve (residuals 0.1-0.4 px).
        landmarks: which landmarks the pose is solved from.
        min_matches: fewest matches for a pose (the paper: 4).
        reacquire_after_s: without an accepted pose for this long, vote for the
            image shift first [s].
        acquisition_radius_px: search radius of the shift vote [px at the frame's width].
        overlay_every: keep predicted/detected/matched pixels of every k-th frame
            for plots and Rerun (0: none).
    """

    frontend: LandmarkFrontendConfig = field(default_factory=LandmarkFrontendConfig)
    solver: SolverConfig = field(default_factory=lambda: SolverConfig(pixel_sigma=0.6))
    landmarks: LandmarkSelection = LandmarkSelection.CONES
    min_matches: int = 4
    reacquire_after_s: float = 1.0
    acquisition_radius_px: float = 120.0
    overlay_every: int = 0


@dataclass(frozen=True)
class FrameRecord:
    """What happened on one frame (for the paper's Fig. 21 and Table 6).

    Attributes:
        t: capture time [s]. status: outcome. reason: solver rejection detail.
        n_predicted: landmarks predicted in view. n_detections: candidate detections.
        n_matched: matches after the radial gate. shift_px: acquisition shift applied.
        time_detect_match: detection + correspondence wall time [s].
        time_solve: pose solve wall time [s].
        overlay: (predicted_uv, detected_uv, matched_pred_uv, matched_det_uv) or None.
    """

    t: float
    status: FrameStatus
    n_predicted: int = 0
    n_detections: int = 0
    n_matched: int = 0
    reason: str = ""
    shift_px: tuple[float, float] | None = None
    time_detect_match: float = float("nan")
    time_solve: float = float("nan")
    overlay: tuple | None = None


def image_shift_vote(pred_uv: np.ndarray, det_uv: np.ndarray, radius: float, bin_px: float = 6.0,
                     min_support: int = 3) -> tuple[np.ndarray, int] | None:
    """The common 2-D shift between predictions and detections, by voting.

    Every (prediction, detection) pair within ``radius`` votes for its offset in a
    2-D histogram of ``bin_px`` cells (each vote also counts in the neighbouring
    cells); the winning cell's votes are averaged, one vote per prediction.

    Returns:
        (shift (2,) [px], support) or None when fewer than ``min_support``
        predictions agree.
    """
    P = np.asarray(pred_uv, float).reshape(-1, 2)
    D = np.asarray(det_uv, float).reshape(-1, 2)
    if len(P) == 0 or len(D) == 0:
        return None
    off = D[None, :, :] - P[:, None, :]
    ok = np.linalg.norm(off, axis=2) <= radius
    pi, _ = np.nonzero(ok)
    o = off[ok]
    if len(o) == 0:
        return None
    cells = np.floor(o / bin_px).astype(int)
    votes: dict[tuple[int, int], set] = {}
    for (cx, cy), p in zip(cells, pi):
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                votes.setdefault((cx + dx, cy + dy), set()).add(int(p))
    best = max(votes, key=lambda k: len(votes[k]))
    support = len(votes[best])
    if support < min_support:
        return None
    centre = (np.asarray(best) + 0.5) * bin_px
    near = np.linalg.norm(o - centre, axis=1) <= 1.5 * bin_px
    # one vote per prediction: the offset closest to the winning cell
    shift = []
    for p in np.unique(pi[near]):
        cand = o[near & (pi == p)]
        shift.append(cand[np.argmin(np.linalg.norm(cand - centre, axis=1))])
    if len(shift) < min_support:
        return None
    return np.mean(shift, axis=0), support


def rotate_camera_by_shift(world_T_cam: np.ndarray, shift_uv: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Rotate the camera (about its centre) so that image points move by ``shift_uv`` near the centre."""
    a = -np.arctan2(shift_uv[0], fx)   # about camera y: moves points along +u for negative a
    b = np.arctan2(shift_uv[1], fy)    # about camera x
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    Ry = np.array([[ca, 0, sa], [0, 1, 0], [-sa, 0, ca]])
    Rx = np.array([[1, 0, 0], [0, cb, -sb], [0, sb, cb]])
    T = np.array(world_T_cam, float)
    T[:3, :3] = T[:3, :3] @ Ry @ Rx
    return T


class LandmarkPoseSource:
    """Per-frame landmark pose measurements from a frame source and a landmark table.

    Args:
        frames: camera frames (disk or simulator) with calibration and mount.
        names: landmark names. points_enu: (N, 3) landmark positions in world ENU [m].
        cfg: pipeline options.
        t0_ns: epoch of the estimator clock (the flight's first IMU stamp) [ns].
    """

    def __init__(self, frames: FrameSource, names, points_enu: np.ndarray, cfg: ValPipelineConfig,
                 t0_ns: int) -> None:
        self.frames = frames
        self.names, self.points = select_landmarks(names, points_enu, cfg.landmarks)
        self.cfg = cfg
        self.frame_times = ns_to_s(np.asarray(frames.stamps_ns), int(t0_ns))
        self.camera = frames.camera
        self.body_T_cam = np.asarray(frames.body_T_cam, float)
        self.frontend = LandmarkFrontend(cfg.frontend)
        # Front-end sizes are given for a 1024 px wide image (it scales them); the vote works in pixels.
        r_ref = cfg.acquisition_radius_px
        self._wide = LandmarkFrontend(replace(cfg.frontend, gate_px=r_ref, window_px=2.0 * r_ref,
                                              shift_consensus=False))
        self._acq_radius = cfg.frontend.pixel_scale(self.camera.width) * r_ref
        self.records: list[FrameRecord] = []
        self._last_ok: float = -np.inf

    def _record(self, rec: FrameRecord) -> None:
        self.records.append(rec)

    def _attempt(self, gray: np.ndarray, wTc: np.ndarray):
        """Match and solve from one predicted camera pose: (FrameMatches, solution or status, solve time)."""
        fm = self.frontend.process(gray, self.camera, wTc, self.names, self.points)
        if fm.n_visible < self.cfg.min_matches:
            return fm, FrameStatus.NOT_IN_VIEW, float("nan")
        if fm.n_matched < self.cfg.min_matches:
            return fm, FrameStatus.TOO_FEW, float("nan")
        down_cam = wTc[:3, :3].T @ np.array([0.0, 0.0, -1.0])
        t1 = time.perf_counter()
        sol = solve_landmark_pose(fm.points_enu, fm.uv_detected, self.camera.K, self.camera.dist_coeffs,
                                  self.cfg.solver, down_cam=down_cam)
        return fm, sol, time.perf_counter() - t1

    def solve(self, i: int, world_T_body_pred: np.ndarray | None) -> LandmarkPoseFix | None:
        """The landmark pose of frame i from the predicted body pose (None: no measurement).

        The prediction is tried first; only if that gives no pose while the source is
        (re)acquiring is the voted image shift applied and the frame tried again.
        """
        t = float(self.frame_times[i])
        if world_T_body_pred is None:
            self._record(FrameRecord(t=t, status=FrameStatus.NO_PRIOR))
            return None
        cfg = self.cfg
        wTc = np.asarray(world_T_body_pred, float) @ self.body_T_cam
        gray = self.frames.gray(i)
        t_start = time.perf_counter()
        fm, sol, t_solve = self._attempt(gray, wTc)
        shift = None
        if not isinstance(sol, PoseSolution) and t - self._last_ok > cfg.reacquire_after_s:
            wide = self._wide.process(gray, self.camera, wTc, self.names, self.points)
            vote = image_shift_vote(wide.uv_visible, wide.detections, self._acq_radius)
            if vote is not None:
                shift = vote[0]
                fm2, sol2, ts2 = self._attempt(gray, rotate_camera_by_shift(wTc, shift, self.camera.fx,
                                                                            self.camera.fy))
                if isinstance(sol2, PoseSolution) or not isinstance(sol, PoseRejection):
                    fm, sol, t_solve = fm2, sol2, ts2
                else:
                    shift = None
        t_dm = time.perf_counter() - t_start - (t_solve if np.isfinite(t_solve) else 0.0)
        overlay = None
        if cfg.overlay_every and len(self.records) % cfg.overlay_every == 0:
            overlay = (fm.uv_visible, fm.detections, fm.uv_predicted, fm.uv_detected)
        base = dict(t=t, n_predicted=fm.n_visible, n_detections=fm.n_detections, n_matched=fm.n_matched,
                    time_detect_match=t_dm, time_solve=t_solve,
                    shift_px=None if shift is None else (float(shift[0]), float(shift[1])), overlay=overlay)
        if isinstance(sol, FrameStatus):
            self._record(FrameRecord(status=sol, **base))
            return None
        if isinstance(sol, PoseRejection):
            self._record(FrameRecord(status=FrameStatus.REJECTED, reason=f"{sol.reason.name}: {sol.detail}", **base))
            return None
        self._last_ok = t
        self._record(FrameRecord(status=FrameStatus.ACCEPTED, **base))
        return replace(body_pose_fix(sol, self.body_T_cam, t), robust=True)


class LandmarkFrontendInLoop:
    """:class:`~vgnav.estimation.frontend.FrameFrontend` adapter: the factor graph predicts, the source solves."""

    wants_covariance = False

    def __init__(self, source: LandmarkPoseSource) -> None:
        self.source = source
        self.frame_times = source.frame_times

    def process(self, i: int, prediction: NavPrediction | None) -> list[LandmarkPoseFix]:
        fix = self.source.solve(i, None if prediction is None else prediction.world_T_body)
        return [] if fix is None else [fix]


@dataclass(frozen=True)
class ValEkfLoopResult:
    """The paper's closed loop over a flight.

    Attributes:
        trajectory: EKF state after each frame (t, p, q, v, cov_p), from the start on.
        records: one FrameRecord per frame (also in ``source.records``).
        time_ekf: EKF wall time per frame (propagation + update) [s].
        t_start: when the EKF started [s].
    """

    trajectory: Trajectory
    records: tuple[FrameRecord, ...]
    time_ekf: np.ndarray
    t_start: float


def run_val_ekf_loop(source: LandmarkPoseSource, imu_t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                     ekf_cfg: ValEkfConfig, t_start: float, prior: StatePrior, *,
                     update_period_s: float = PAPER_TIMESTEP_S, progress=None) -> ValEkfLoopResult:
    """Run the VAL EKF with the landmark front-end in its loop (the paper's Fig. 11).

    At each frame the EKF is propagated with the IMU to the capture time, its pose
    predicts the landmarks, and a pose from >= ``min_matches`` matches updates it
    (prediction only otherwise). As in the paper, the filter is corrected at most
    every ``update_period_s`` (its 2.38 s step; the velocity measurement is the
    finite difference of consecutive COPOSIT positions, which at camera rate would
    turn pose noise into huge velocity errors against R's 0.3 m/s); frames in
    between are not processed. 0 = try every frame.

    Args:
        source: the per-frame landmark pose chain.
        imu_t, gyro, accel: IMU on the estimator clock [s], body FLU.
        ekf_cfg: the filter's options.
        t_start: time of the initial state [s]; prior: its mean and sigmas.
        progress: optional callable(fraction).
    """
    x0 = x0_from_pose(prior.world_T_body, prior.v_world, ekf_cfg.euler)
    P0 = np.diag(np.concatenate([np.square(prior.sigma_pos), np.full(3, prior.sigma_vel ** 2),
                                 np.square(prior.sigma_rot)]))
    ekf = ValEkf(ekf_cfg, float(t_start), x0, P0)
    out_t, out_T, out_v, out_c, t_ekf = [], [], [], [], []
    n = len(source.frame_times)
    first = len(source.records)
    last_update = -np.inf
    for i, t in enumerate(source.frame_times):
        if t < t_start or t > imu_t[-1]:
            source.solve(i, None)
            continue
        c0 = time.perf_counter()
        ekf.propagate_to(float(t), imu_t, gyro, accel)
        dt_ekf = time.perf_counter() - c0
        fix = None
        if t - last_update >= update_period_s - 1e-9:
            fix = source.solve(i, ekf.world_T_body())
        if fix is not None:
            last_update = float(t)
            c1 = time.perf_counter()
            ekf.update_pose(float(t), fix.world_T_body)
            dt_ekf += time.perf_counter() - c1
        t_ekf.append(dt_ekf)
        out_t.append(float(t))
        out_T.append(ekf.world_T_body())
        out_v.append(ekf.x[3:6])
        out_c.append(ekf.position_cov())
        if progress is not None and i % 100 == 0:
            progress(i / max(n, 1))
    T = np.array(out_T).reshape(-1, 4, 4)
    q = np.array([xyzw_to_wxyz(Rotation.from_matrix(R).as_quat()) for R in T[:, :3, :3]]).reshape(-1, 4)
    traj = Trajectory(t=np.asarray(out_t), p=T[:, :3, 3], q_wxyz=q, v=np.array(out_v).reshape(-1, 3),
                      cov_p=np.array(out_c).reshape(-1, 3, 3))
    return ValEkfLoopResult(trajectory=traj, records=tuple(source.records[first:]), time_ekf=np.asarray(t_ekf),
                            t_start=float(t_start))
