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

Acquisition (hypothesise and verify): while no pose has been accepted for
``reacquire_after_s`` (at the start, after an outage) the prediction may be off
by tens of pixels (heading from a short GNSS course) — more than half the spacing
of a row of equally spaced cones, where plain nearest-neighbour assignment slides
every cone onto its neighbour and still gives a plausible, wrong pose. The source
then detects in wide windows, takes the unshifted prediction and the few
best-supported common image shifts
(:func:`~vgnav.vision.landmark_matching.shift_hypotheses`) as hypotheses,
matches and solves each, and keeps the pose that reprojects the most landmarks
onto a detection within ``verify_px`` (then the smaller RMS); the landmarks are then
detected again in the normal windows about that pose, matched and solved. While
tracking, the accepted pose is re-solved from the landmarks its own reprojection
matches within ``verify_px``.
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
from vgnav.vision.landmark_matching import shift_hypotheses, shift_tolerance
from vgnav.vision.landmarks_fe import FrameMatches, LandmarkFrontend, LandmarkFrontendConfig
from vgnav.vision.pose_solvers import (PoseRejection, PoseSolution, SolverConfig, body_pose_fix,
                                       solve_landmark_pose)

__all__ = ["LandmarkSelection", "select_landmarks", "FrameRecord", "FrameStatus", "LandmarkFrontendInLoop", "LandmarkPoseSource", "ValEkfLoopResult",
           "ValPipelineConfig", "run_val_ekf_loop"]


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
        reacquire_after_s: without an accepted pose for this long, (re)acquire:
            search wide and verify shift hypotheses [s].
        acquisition_radius_px: search radius while acquiring [px at 1024 px width,
            scaled with the frame's width].
        hypotheses: shift hypotheses tried while acquiring, besides the prediction.
        verify_px: a solved pose supports a landmark whose reprojection lies this close
            to a detection [actual px]; also the gate of the final re-match.
        gate_chi2: innovation gate: a pose whose position differs from the predicted one
            by more than this squared Mahalanobis distance (predicted plus measured
            position covariance, 3 DoF) is rejected (``GATE``) — the estimator's own
            uncertainty bounds how wrong a match can make it. 21.1 = chi-square(3) at
            0.9999. None: no gate (also when the estimator gives no covariance).
        overlay_every: keep predicted/detected/matched pixels of every k-th frame
            for plots and Rerun (0: none).
    """

    frontend: LandmarkFrontendConfig = field(default_factory=LandmarkFrontendConfig)
    solver: SolverConfig = field(default_factory=lambda: SolverConfig(pixel_sigma=0.6))
    landmarks: LandmarkSelection = LandmarkSelection.CONES
    min_matches: int = 4
    reacquire_after_s: float = 1.0
    acquisition_radius_px: float = 120.0
    hypotheses: int = 4
    verify_px: float = 3.0
    gate_chi2: float | None = 21.1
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
        # Front-end sizes are given for a 1024 px wide image (it scales them); so is the acquisition radius.
        r_ref = cfg.acquisition_radius_px
        self._wide = LandmarkFrontend(replace(cfg.frontend, gate_px=r_ref, window_px=2.0 * r_ref,
                                              shift_consensus=False))
        self._acq_radius = cfg.frontend.pixel_scale(self.camera.width) * r_ref
        self.records: list[FrameRecord] = []
        self._last_ok: float = -np.inf

    def _record(self, rec: FrameRecord) -> None:
        self.records.append(rec)

    def _solve(self, fm: FrameMatches, wTc: np.ndarray):
        """Pose from one set of matches: (PoseSolution or PoseRejection, solve time [s])."""
        down_cam = wTc[:3, :3].T @ np.array([0.0, 0.0, -1.0])
        t1 = time.perf_counter()
        sol = solve_landmark_pose(fm.points_enu, fm.uv_detected, self.camera.K, self.camera.dist_coeffs,
                                  self.cfg.solver, down_cam=down_cam)
        return sol, time.perf_counter() - t1

    def _verified(self, fm0: FrameMatches, sol: PoseSolution) -> FrameMatches:
        """The landmarks the solved pose reprojects onto a detection within ``verify_px``."""
        T = sol.world_T_cam
        p_cam = (self.points[fm0.visible] - T[:3, 3]) @ T[:3, :3]
        uv = self.camera.project(p_cam)
        behind = ~(p_cam[:, 2] > self.camera.near)
        uv = np.where(np.isfinite(uv) & ~behind[:, None], uv, -1e9)   # never matched
        return self.frontend.rematch(fm0, self.camera, self.names, self.points, uv, self.cfg.verify_px)

    def _hypotheses(self, fm0: FrameMatches) -> list[np.ndarray]:
        """Zero shift, then the best-supported common image shifts of the resolved predictions."""
        res = self.frontend.resolved(fm0.uv_visible, fm0.depth_visible, self.camera)
        P = fm0.uv_visible[res]
        cap = self.cfg.frontend.shift_tolerance_px * self.cfg.frontend.pixel_scale(self.camera.width)
        tol = shift_tolerance(P, cap)
        # The hypotheses are already more than 2 tol apart; only the zero shift can repeat one.
        return [np.zeros(2)] + [sh for sh, _ in shift_hypotheses(P, fm0.detections, self._acq_radius, tol,
                                                                  self.cfg.hypotheses)
                                if np.linalg.norm(sh) > tol]

    def solve(self, i: int, world_T_body_pred: np.ndarray | None,
              cov_p_pred: np.ndarray | None = None) -> LandmarkPoseFix | None:
        """The landmark pose of frame i from the predicted body pose (None: no measurement).

        ``cov_p_pred`` (3, 3) is the prediction's world position covariance [m^2]; with it
        (and ``gate_chi2``) the pose is gated against the prediction.

        Tracking (a pose accepted within ``reacquire_after_s``): match about the
        prediction and solve. Acquiring: wide windows and shift hypotheses, each
        matched, solved and verified (see the module docstring). Either way the
        accepted pose is re-solved from the matches its own reprojection verifies.
        """
        t = float(self.frame_times[i])
        if world_T_body_pred is None:
            self._record(FrameRecord(t=t, status=FrameStatus.NO_PRIOR))
            return None
        cfg = self.cfg
        wTb = np.asarray(world_T_body_pred, float)
        wTc = wTb @ self.body_T_cam
        gray = self.frames.gray(i)
        t_start = time.perf_counter()
        acquiring = t - self._last_ok > cfg.reacquire_after_s
        fm0 = (self._wide if acquiring else self.frontend).process(gray, self.camera, wTc, self.names, self.points)
        gated = _Gate(self, wTb, cov_p_pred, t)
        status, fm, shift, t_solve = self._best_pose(gray, fm0, wTc, acquiring, gated)
        t_dm = time.perf_counter() - t_start - t_solve
        overlay = None
        if cfg.overlay_every and len(self.records) % cfg.overlay_every == 0:
            overlay = (fm.uv_visible, fm.detections, fm.uv_predicted, fm.uv_detected)
        base = dict(t=t, n_predicted=fm.n_visible, n_detections=fm.n_detections, n_matched=fm.n_matched,
                    time_detect_match=t_dm, time_solve=t_solve if t_solve > 0 else float("nan"),
                    shift_px=None if shift is None else (float(shift[0]), float(shift[1])), overlay=overlay)
        if isinstance(status, FrameStatus):
            self._record(FrameRecord(status=status, **base))
            return None
        if isinstance(status, PoseRejection):
            self._record(FrameRecord(status=FrameStatus.REJECTED, reason=f"{status.reason.name}: {status.detail}",
                                     **base))
            return None
        if isinstance(status, str):
            self._record(FrameRecord(status=FrameStatus.REJECTED, reason=status, **base))
            return None
        self._last_ok = t
        self._record(FrameRecord(status=FrameStatus.ACCEPTED, **base))
        return status

    def _best_pose(self, gray, fm0: FrameMatches, wTc: np.ndarray, acquiring: bool, gated: _Gate):
        """Hypotheses -> matches -> pose -> gate -> support; the winner re-matched and re-solved.

        Returns (LandmarkPoseFix, or the FrameStatus / PoseRejection / gate reason (str) of
        the failure; the matches to report; the winning shift or None; solve time [s]).
        """
        cfg = self.cfg
        if fm0.n_visible < cfg.min_matches:
            return FrameStatus.NOT_IN_VIEW, fm0, None, 0.0
        gate = cfg.frontend.gate_for(self.camera.width)
        status: FrameStatus | PoseRejection | str = FrameStatus.TOO_FEW
        best = None                                   # (score, verified matches, solution, matches, shift)
        fm_shown, t_solve = None, 0.0
        for sh in self._hypotheses(fm0) if acquiring else [np.zeros(2)]:
            fm = fm0 if not acquiring else self.frontend.rematch(fm0, self.camera, self.names, self.points,
                                                               fm0.uv_visible + sh, gate)
            fm_shown = fm if fm_shown is None else fm_shown
            if fm.n_matched < cfg.min_matches:
                continue
            sol, dt = self._solve(fm, wTc)
            t_solve += dt
            if not isinstance(sol, PoseSolution):
                status = status if isinstance(status, str) else sol   # a gate reason says more
                continue
            why = gated.reason(sol)
            if why is not None:
                status = why
                continue
            fm_v = self._verified(fm0, sol)
            score = (fm_v.n_matched, -sol.rms_px)
            if best is None or score > best[0]:
                best = (score, fm_v, sol, fm, sh)
        if best is None:
            return status, fm_shown if fm_shown is not None else fm0, None, t_solve
        _, fm_v, sol, fm, sh = best
        if acquiring:
            # The wide windows' detections are thresholded against wider surroundings;
            # detect again in the tracking windows about the verified pose.
            fm_v = self.frontend.process(gray, self.camera, sol.world_T_cam, self.names, self.points)
        used = set(fm.index[sol.inliers].tolist())
        if fm_v.n_matched >= cfg.min_matches and (acquiring or set(fm_v.index.tolist()) != used):
            sol2, dt = self._solve(fm_v, wTc)
            t_solve += dt
            if isinstance(sol2, PoseSolution) and gated.reason(sol2) is None:
                sol, fm = sol2, fm_v
        return gated.fix(sol), fm, (sh if sh.any() else None), t_solve

class _Gate:
    """The innovation gate of one frame: pose solutions -> body fixes, checked against the prediction."""

    def __init__(self, source: LandmarkPoseSource, world_T_body_pred: np.ndarray, cov_p_pred, t: float) -> None:
        self.source, self.pred, self.t = source, world_T_body_pred, t
        P = None if cov_p_pred is None else np.asarray(cov_p_pred, float)
        ok = P is not None and P.shape == (3, 3) and np.isfinite(P).all() and source.cfg.gate_chi2 is not None
        self.P = P if ok else None

    def fix(self, sol: PoseSolution) -> LandmarkPoseFix:
        return replace(body_pose_fix(sol, self.source.body_T_cam, self.t), robust=True)

    def reason(self, sol: PoseSolution) -> str | None:
        """None when the pose passes (or there is no gate), else why it does not."""
        if self.P is None:
            return None
        fix = self.fix(sol)
        R = fix.world_T_body[:3, :3]
        S = self.P + R @ fix.cov[3:, 3:] @ R.T
        dp = fix.world_T_body[:3, 3] - self.pred[:3, 3]
        try:
            d2 = float(dp @ np.linalg.solve(S, dp))
        except np.linalg.LinAlgError:
            return None
        lim = self.source.cfg.gate_chi2
        if d2 <= lim:
            return None
        return f"GATE: position {d2:.1f} > {lim:g} (squared Mahalanobis distance from the prediction)"


class LandmarkFrontendInLoop:
    """:class:`~vgnav.estimation.frontend.FrameFrontend` adapter: the factor graph predicts, the source solves."""

    def __init__(self, source: LandmarkPoseSource) -> None:
        self.source = source
        self.frame_times = source.frame_times
        self.wants_covariance = source.cfg.gate_chi2 is not None

    def process(self, i: int, prediction: NavPrediction | None) -> list[LandmarkPoseFix]:
        if prediction is None:
            fix = self.source.solve(i, None)
        else:
            fix = self.source.solve(i, prediction.world_T_body, prediction.cov_p)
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
