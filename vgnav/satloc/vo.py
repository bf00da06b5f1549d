"""SatLoc Layer 2: frame-to-frame homography visual odometry for a nadir camera.

Pipeline per frame (``VisualOdometry.process``):

1. Correspondences between the previous and the current frame: by default
   Shi-Tomasi corners tracked with pyramidal Lucas-Kanade and a
   forward-backward check (:attr:`FeatureType.LK`); ORB with a ratio test as
   the fast fallback (:attr:`FeatureType.ORB`). LK starts from a prediction:
   the known attitudes plus a displacement prior (the caller's, or the last
   measured displacement scaled to the new interval). Tracks are carried to
   the next frame and topped up with fresh corners. LK tracks whose 9x9
   patches do not correlate (NCC < ``min_ncc``) are dropped: fog and sensor
   noise otherwise "track" with tiny forward-backward errors and yield a
   confident zero displacement.
2. De-rotation: every point is undistorted and its ray rotated into the
   north-up *virtual nadir view* of its frame using the known attitude
   ``world_R_cam`` (see :mod:`vgnav.satloc.nadir`). In virtual nadir
   coordinates ``m`` (scaled by the focal length ``f`` to "virtual pixels"
   ``q = f m``) two views of the ground plane are related by
   ``H = [[s, 0, tx], [0, s, ty], [0, 0, 1]]`` with ``s = h1 / h2`` and
   ``(tx, ty) = -f (d_E, -d_N) / h2``: the paper's normalised homography
   ``H = R + t n^T / d`` with ``R = I`` (attitudes removed) and ``n`` = up.
3. A full 8-DoF homography ``q1 -> q2`` is fitted with ``cv2.USAC_MAGSAC``
   (outlier rejection; it also absorbs small attitude errors). It is rejected
   as degenerate when it is far from the expected form: scale off ``h1 / h2``,
   residual rotation, anisotropy or perspective beyond the config limits.
4. Decomposition with the barometric heights ``h1``, ``h2``: the displacement
   of the camera centre in world (E, N) is the mean over inliers of
   ``h1 en(m1_i) - h2 en(H(m1_i))`` where ``en(m) = (m_x, -m_y)`` is the ground
   offset per metre of height. The heights are the camera heights above the
   ground at the two capture times.
5. Confidence (paper Sec. 2.2.3, formulas lost in our copy; faithful
   versions): inlier confidence ``C_n = min(1, n_inl / N_th)``; distribution
   confidence ``C_d = n_cells / k^2``, the share of a k x k grid over the
   current image holding at least one inlier; combined ``C = C_n * C_d``
   (product: both must be good).
6. Confidence -> noise: the nominal per-axis standard deviation
   ``sigma_0 = sqrt((sigma_reg_px * h / f)^2 + (sigma_rel_att * h)^2)`` (registration error at
   the ground sampling distance ``h / f``, relative attitude error times height;
   ``h`` = mean height) plus a height-scale term along the displacement,
   ``cov = (sigma_0^2 I + sigma_h_rel^2 d d^T) / C^2``; i.e. sigma scales as
   ``1 / C``. Below ``min_confidence`` no measurement is produced.

The output :class:`~vgnav.estimation.measurements.WorldDisplacement` is of the
*body* origin: with a non-zero ``cam_in_body`` lever arm the rotation-induced
part is removed (:func:`vgnav.satloc.nadir.lever_arm_shift`).

No step raises on data: textureless or noise frames, too few tracks and
degenerate fits return ``None`` and set :attr:`VisualOdometry.last_reason`.
Wrongly typed images (not 2-D uint8) are programming errors and raise
``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import cv2
import numpy as np

from vgnav.estimation.measurements import WorldDisplacement
from vgnav.satloc.nadir import (
    repredict_previous,
    NADIR_BODY_R_CAM,
    WORLD_R_VNADIR,
    RejectReason,
    focal_px,
    grid_occupancy,
    is_rotation,
    lever_arm_shift,
    patch_similarity,
    predict_pixels,
    track_forward_backward,
    vnadir_pixels,
    vnadir_to_ground,
)


class FeatureType(Enum):
    """Correspondence front-end of Layer 2."""

    LK = "lk"    #: Shi-Tomasi corners + pyramidal LK with forward-backward check (default)
    ORB = "orb"  #: ORB keypoints + brute-force Hamming matching with a ratio test


@dataclass(frozen=True)
class VoConfig:
    """Options of :class:`VisualOdometry` (units in the names; defaults for 640x480 at 100-300 m).

    Attributes:
        feature: correspondence front-end.
        max_corners: Shi-Tomasi corners kept per frame (LK).
        quality_level: Shi-Tomasi quality relative to the strongest corner.
        min_distance_px: minimum corner spacing [px].
        redetect_ratio: LK tracks are carried to the next frame; fresh corners
            are added when fewer than ``redetect_ratio * max_corners`` survive.
        lk_win_px, lk_levels: LK window size [px] and pyramid levels above the base
            (LK starts from a prediction, so little motion is left to search).
        lk_iters, lk_eps_px: LK stopping rule per level (iterations, step size [px]).
        fb_max_px: forward-backward error above which a track is dropped [px].
        min_ncc: LK tracks whose ``patch_px`` x ``patch_px`` patches correlate less
            (NCC) are dropped: fog / sensor noise tracks "perfectly" (tiny FB
            error and SSD) but does not correlate; -1 disables the check.
        orb_features: ORB keypoints per frame; orb_levels: its pyramid levels
            (consecutive nadir frames barely change scale); orb_ratio: Lowe ratio test.
        ransac_thresh_px: MAGSAC threshold in virtual-nadir pixels (~image px).
        ransac_max_iters, ransac_confidence: MAGSAC stopping rules.
        min_tracks: fewer correspondences than this -> TOO_FEW_TRACKS.
        min_inliers: fewer homography inliers than this -> DEGENERATE_MODEL.
        inlier_threshold: N_th of the inlier confidence ``min(1, n / N_th)``.
        grid_k: k of the k x k distribution grid.
        min_confidence: no measurement below this combined confidence.
        max_scale_error: limit on ``|s / (h1 / h2) - 1|`` of the homography.
        max_rotation_deg: limit on the homography's residual rotation [deg].
        max_anisotropy: limit on ``sv1 / sv2 - 1`` of its linear part.
        max_perspective: limit on ``f * |H[2, :2]|`` (relative scale change per focal length).
        max_dt_s: longer intervals are not measured (the reference is reset) [s].
        sigma_reg_px: registration error of the fitted motion at the image centre [px].
        sigma_rel_att_rad: error of the relative attitude between the two frames [rad].
        sigma_height_rel: relative error of the baro height (scale) [-].
        cam_in_body: camera centre in the body frame [m] (lever arm).
        body_R_cam: camera mounting rotation (rows), used with the lever arm only.
    """

    feature: FeatureType = FeatureType.LK
    max_corners: int = 500
    quality_level: float = 0.01
    min_distance_px: float = 12.0
    redetect_ratio: float = 0.8
    lk_win_px: int = 15
    lk_levels: int = 2
    lk_iters: int = 10
    lk_eps_px: float = 0.05
    fb_max_px: float = 1.0
    min_ncc: float = 0.6
    patch_px: int = 9
    orb_features: int = 500
    orb_levels: int = 3
    orb_ratio: float = 0.8
    ransac_thresh_px: float = 2.0
    ransac_max_iters: int = 2000
    ransac_confidence: float = 0.999
    min_tracks: int = 20
    min_inliers: int = 15
    inlier_threshold: int = 100
    grid_k: int = 4
    min_confidence: float = 0.1
    max_scale_error: float = 0.1
    max_rotation_deg: float = 3.0
    max_anisotropy: float = 0.1
    max_perspective: float = 0.1
    max_dt_s: float = 1.0
    sigma_reg_px: float = 0.3
    sigma_rel_att_rad: float = 3e-4
    sigma_height_rel: float = 0.02
    cam_in_body: tuple[float, float, float] = (0.0, 0.0, 0.0)
    body_R_cam: tuple[tuple[float, ...], ...] = tuple(map(tuple, NADIR_BODY_R_CAM.tolist()))

    def __post_init__(self) -> None:
        if not isinstance(self.feature, FeatureType):
            raise ValueError(f"feature must be a FeatureType, got {self.feature!r}")
        positive = ("max_corners", "min_distance_px", "lk_win_px", "orb_features", "ransac_thresh_px",
                    "ransac_max_iters", "inlier_threshold", "grid_k", "max_dt_s", "fb_max_px", "orb_levels",
                    "patch_px", "lk_iters", "lk_eps_px")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"VoConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.lk_levels < 0 or self.min_tracks < 4 or self.min_inliers < 4:
            raise ValueError("VoConfig: lk_levels >= 0, min_tracks >= 4 and min_inliers >= 4 required")
        for name in ("quality_level", "orb_ratio", "ransac_confidence", "redetect_ratio"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"VoConfig.{name} must be in (0, 1], got {getattr(self, name)!r}")
        if not -1 <= self.min_ncc < 1:
            raise ValueError("VoConfig.min_ncc must be in [-1, 1)")
        if not 0 <= self.min_confidence < 1:
            raise ValueError("VoConfig.min_confidence must be in [0, 1)")
        for name in ("sigma_reg_px", "sigma_rel_att_rad", "sigma_height_rel"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"VoConfig.{name} must be >= 0")
        if self.sigma_reg_px == 0 and self.sigma_rel_att_rad == 0:
            raise ValueError("VoConfig: sigma_reg_px and sigma_rel_att_rad cannot both be 0")
        if not is_rotation(np.array(self.body_R_cam, float)) or len(self.cam_in_body) != 3:
            raise ValueError("VoConfig.body_R_cam must be a rotation and cam_in_body 3 numbers")


@dataclass(frozen=True)
class VoResult:
    """One Layer 2 step: the measurement and its diagnostics.

    Attributes:
        measurement: body displacement in world (E, N) between the two capture times.
        confidence: combined confidence C = c_inliers * grid_share, in (0, 1].
        c_inliers: inlier confidence min(1, n_inliers / N_th).
        grid_share: share of the k x k grid cells holding an inlier (the distribution confidence).
        n_matches: correspondences entering the homography fit.
        n_inliers: MAGSAC inliers.
        sigma_m: 1-sigma per axis of the measurement [m] (sqrt of the mean diagonal).
        d_cam_world: camera-centre displacement (E, N) [m] (before the lever-arm correction).
        scale_ratio: homography scale divided by the baro ratio h1 / h2 (1 when consistent).
        rotation_deg: residual rotation of the homography [deg] (0 when the attitudes are right).
        homography_vnadir: 3x3 homography virtual-nadir pixels (frame 1 -> frame 2), H[2,2] = 1.
        homography_px: the same as a map between undistorted pixels of the two frames.
        pts_from, pts_to: (n_inliers, 2) inlier pixel positions in the previous / current frame.
    """

    measurement: WorldDisplacement
    confidence: float
    c_inliers: float
    grid_share: float
    n_matches: int
    n_inliers: int
    sigma_m: float
    d_cam_world: np.ndarray
    scale_ratio: float
    rotation_deg: float
    homography_vnadir: np.ndarray
    homography_px: np.ndarray
    pts_from: np.ndarray = field(repr=False)
    pts_to: np.ndarray = field(repr=False)


@dataclass
class _Frame:
    t: float
    gray: np.ndarray
    world_R_cam: np.ndarray
    height: float
    pts: np.ndarray | None = None          # LK: points to track from this frame
    kps: np.ndarray | None = None          # ORB: keypoint positions
    desc: np.ndarray | None = None         # ORB: descriptors


def _check_gray(gray: np.ndarray) -> None:
    if not isinstance(gray, np.ndarray) or gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError("gray must be a 2-D uint8 numpy array (grayscale frame)")


def check_homography(H: np.ndarray, f: float, expected_scale: float,
                     cfg: VoConfig) -> tuple[str | None, float, float]:
    """Plausibility of a virtual-nadir homography.

    Returns:
        ``(problem, scale_ratio, rotation_deg)``: ``problem`` is None when the
        homography passes every limit of ``cfg``, else a short description.
    """
    if H is None or H.shape != (3, 3) or not np.all(np.isfinite(H)) or abs(H[2, 2]) < 1e-12:
        return "no homography", np.nan, np.nan
    H = H / H[2, 2]
    A = H[:2, :2]
    det = float(np.linalg.det(A))
    if not det > 0:
        return "orientation-reversing homography", np.nan, np.nan
    sv = np.linalg.svd(A, compute_uv=False)
    scale_ratio = float(np.sqrt(det)) / expected_scale
    rot = float(np.degrees(np.arctan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1])))
    if abs(scale_ratio - 1.0) > cfg.max_scale_error:
        return f"homography scale {scale_ratio:.3f} x the baro ratio", scale_ratio, rot
    if abs(rot) > cfg.max_rotation_deg:
        return f"residual rotation {rot:.2f} deg", scale_ratio, rot
    if sv[0] / sv[1] - 1.0 > cfg.max_anisotropy:
        return f"anisotropy {sv[0] / sv[1]:.3f}", scale_ratio, rot
    if f * float(np.hypot(H[2, 0], H[2, 1])) > cfg.max_perspective:
        return "strong perspective term", scale_ratio, rot
    return None, scale_ratio, rot


class VisualOdometry:
    """SatLoc Layer 2 (see the module docstring for the method and the noise model).

    Args:
        cfg: options.
        K: 3x3 camera matrix [px].
        dist: radtan (k1, k2, p1, p2) distortion (None: none).

    Attributes:
        last_reason: why the last call returned None (None after a measurement).
        last_detail: human-readable detail of ``last_reason``.
    """

    def __init__(self, cfg: VoConfig, K: np.ndarray, dist: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.K = np.asarray(K, np.float64).reshape(3, 3)
        self.dist = None if dist is None else np.asarray(dist, np.float64).reshape(-1)
        self.f = focal_px(self.K)
        self._body_R_cam = np.array(cfg.body_R_cam, float)
        self._cam_in_body = np.array(cfg.cam_in_body, float)
        self._prev: _Frame | None = None
        self._last_d: np.ndarray | None = None
        self._last_dt: float | None = None
        self._orb = self._bf = None
        if cfg.feature is FeatureType.ORB:
            self._orb = cv2.ORB_create(nfeatures=cfg.orb_features, nlevels=cfg.orb_levels)
            self._bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.last_reason: RejectReason | None = None
        self.last_detail: str = ""

    def reset(self) -> None:
        """Forget the reference frame (the next call starts a new sequence)."""
        self._prev = None
        self._last_d = None

    # -- per-frame -----------------------------------------------------------
    def process(self, t: float, gray: np.ndarray, world_R_cam: np.ndarray, height_m: float,
                d_prior_world: np.ndarray | None = None, *, world_R_cam_prev: np.ndarray | None = None,
                height_prev_m: float | None = None) -> VoResult | None:
        """Measure the displacement since the previous frame.

        Args:
            t: capture time [s].
            gray: (H, W) uint8 frame.
            world_R_cam: camera attitude at ``t`` (from the estimator / IMU).
            height_m: camera height above the ground at ``t`` (barometer) [m].
            d_prior_world: optional predicted camera displacement (E, N) since the
                previous frame [m] (e.g. estimator velocity x dt); it only seeds
                the LK search. None: the last measured displacement rescaled.
            world_R_cam_prev, height_prev_m: the previous frame's attitude and height
                re-predicted from the *same* estimate as ``world_R_cam`` (an estimator
                in the loop updates between frames: using the stored, older attitude
                would turn each update's attitude change into a false displacement,
                height x angle). None: the values given with the previous frame.

        Returns:
            The :class:`VoResult`, or None (see :attr:`last_reason`).
        """
        _check_gray(gray)
        if not (np.isfinite(t) and np.isfinite(height_m) and height_m > 0 and is_rotation(world_R_cam, 1e-5)):
            self.reset()
            return self._reject(RejectReason.BAD_INPUT, f"t={t!r}, height={height_m!r} or attitude invalid")
        cur = _Frame(float(t), gray, np.asarray(world_R_cam, np.float64), float(height_m))
        prev = self._prev
        if prev is not None and gray.shape != prev.gray.shape:
            prev = None
        if prev is not None:
            repredict_previous(prev, world_R_cam_prev, height_prev_m)
        if prev is not None and not 0 < cur.t - prev.t <= self.cfg.max_dt_s:
            prev = None
            self._last_d = None
            reason = (RejectReason.TIME_GAP, f"dt = {cur.t - self._prev.t:.3f} s")
        else:
            reason = (RejectReason.FIRST_FRAME, "")
        try:
            if self.cfg.feature is FeatureType.LK:
                res = self._step_lk(prev, cur, d_prior_world) if prev is not None else None
            else:
                res = self._step_orb(prev, cur) if prev is not None else None
        except cv2.error as e:  # never raise on data
            res = None
            self.last_reason, self.last_detail = RejectReason.DEGENERATE_MODEL, f"OpenCV: {e}".splitlines()[0]
        if self.cfg.feature is FeatureType.LK:
            self._prepare_lk(cur)
        elif cur.kps is None:
            self._prepare_orb(cur)
        self._prev = cur
        if prev is None:
            return self._reject(*reason)
        if res is None:
            self._last_d = None
            return None
        self._last_d, self._last_dt = res.d_cam_world, cur.t - prev.t
        self.last_reason, self.last_detail = None, ""
        return res

    def _reject(self, reason: RejectReason, detail: str = "") -> None:
        self.last_reason, self.last_detail = reason, detail
        return None

    # -- front-ends ------------------------------------------------------------
    def _detect(self, gray: np.ndarray, n: int, mask: np.ndarray | None = None) -> np.ndarray:
        c = cv2.goodFeaturesToTrack(gray, n, self.cfg.quality_level, self.cfg.min_distance_px, mask=mask)
        return np.zeros((0, 2), np.float32) if c is None else c.reshape(-1, 2).astype(np.float32)

    def _prepare_lk(self, cur: _Frame) -> None:
        """Points to track from ``cur``: carried tracks, topped up with fresh corners."""
        cfg = self.cfg
        carried = cur.pts if cur.pts is not None else np.zeros((0, 2), np.float32)
        if len(carried) >= cfg.redetect_ratio * cfg.max_corners:
            return
        if len(carried) == 0:
            cur.pts = self._detect(cur.gray, cfg.max_corners)
            return
        mask = np.full(cur.gray.shape, 255, np.uint8)
        r = max(1, int(round(cfg.min_distance_px)))
        for x, y in np.round(carried).astype(int):
            cv2.circle(mask, (int(x), int(y)), r, 0, -1)
        fresh = self._detect(cur.gray, cfg.max_corners - len(carried), mask)
        cur.pts = np.vstack([carried, fresh]).astype(np.float32)

    def _step_lk(self, prev: _Frame, cur: _Frame, d_prior: np.ndarray | None) -> VoResult | None:
        cfg = self.cfg
        p1 = prev.pts if prev.pts is not None else np.zeros((0, 2), np.float32)
        if len(p1) < cfg.min_tracks:
            return self._reject(RejectReason.TEXTURELESS, f"{len(p1)} corners in the reference frame")
        if d_prior is None:
            d_prior = (np.zeros(2) if self._last_d is None
                       else self._last_d * (cur.t - prev.t) / self._last_dt)
        guess = predict_pixels(p1, self.K, self.dist, prev.world_R_cam, cur.world_R_cam, prev.height,
                               cur.height, np.asarray(d_prior, float))
        p2, fb, ok = track_forward_backward(prev.gray, cur.gray, p1, guess, cfg.lk_win_px, cfg.lk_levels,
                                          cfg.lk_iters, cfg.lk_eps_px)
        h, w = cur.gray.shape
        ok &= (fb <= cfg.fb_max_px) & (p2[:, 0] >= 0) & (p2[:, 0] <= w - 1) & (p2[:, 1] >= 0) & (p2[:, 1] <= h - 1)
        if cfg.min_ncc > -1 and np.any(ok):
            idx = np.flatnonzero(ok)
            _, ncc = patch_similarity(prev.gray, p1[idx], cur.gray, p2[idx], cfg.patch_px)
            ok[idx[ncc < cfg.min_ncc]] = False
        res = self._solve(prev, cur, p1[ok], p2[ok])
        cur.pts = res.pts_to.astype(np.float32) if res is not None else p2[ok].astype(np.float32)
        return res

    def _prepare_orb(self, cur: _Frame) -> None:
        kps, desc = self._orb.detectAndCompute(cur.gray, None)
        cur.kps = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
        cur.desc = desc

    def _step_orb(self, prev: _Frame, cur: _Frame) -> VoResult | None:
        cfg = self.cfg
        self._prepare_orb(cur)
        if prev.desc is None or len(prev.kps) < cfg.min_tracks:
            return self._reject(RejectReason.TEXTURELESS, "too few ORB keypoints in the reference frame")
        if cur.desc is None or len(cur.kps) < cfg.min_tracks:
            return self._reject(RejectReason.TEXTURELESS, "too few ORB keypoints in the current frame")
        pairs = self._bf.knnMatch(prev.desc, cur.desc, k=2)
        i1, i2 = [], []
        for m in pairs:
            if len(m) == 2 and m[0].distance < cfg.orb_ratio * m[1].distance:
                i1.append(m[0].queryIdx)
                i2.append(m[0].trainIdx)
        return self._solve(prev, cur, prev.kps[i1].reshape(-1, 2), cur.kps[i2].reshape(-1, 2))

    # -- geometry --------------------------------------------------------------
    def _solve(self, prev: _Frame, cur: _Frame, p1: np.ndarray, p2: np.ndarray) -> VoResult | None:
        cfg = self.cfg
        if len(p1) < cfg.min_tracks:
            return self._reject(RejectReason.TOO_FEW_TRACKS, f"{len(p1)} correspondences")
        q1, ok1 = vnadir_pixels(p1, self.K, self.dist, prev.world_R_cam)
        q2, ok2 = vnadir_pixels(p2, self.K, self.dist, cur.world_R_cam)
        ok = ok1 & ok2
        p1, p2, q1, q2 = p1[ok], p2[ok], q1[ok], q2[ok]
        if len(p1) < cfg.min_tracks:
            return self._reject(RejectReason.TOO_FEW_TRACKS, f"{len(p1)} correspondences below the horizon")
        H, mask = cv2.findHomography(q1.astype(np.float64), q2.astype(np.float64), cv2.USAC_MAGSAC,
                                     cfg.ransac_thresh_px, maxIters=cfg.ransac_max_iters,
                                     confidence=cfg.ransac_confidence)
        if H is None or mask is None:
            return self._reject(RejectReason.DEGENERATE_MODEL, "MAGSAC found no homography")
        inl = mask.reshape(-1).astype(bool)
        n_inl = int(inl.sum())
        if n_inl < cfg.min_inliers:
            return self._reject(RejectReason.DEGENERATE_MODEL, f"{n_inl} inliers")
        h1, h2 = prev.height, cur.height
        problem, scale_ratio, rot = check_homography(H, self.f, h1 / h2, cfg)
        if problem is not None:
            return self._reject(RejectReason.DEGENERATE_MODEL, problem)
        H = H / H[2, 2]
        q1i = q1[inl]
        q2h = np.column_stack([q1i, np.ones(n_inl)]) @ H.T
        q2h = q2h[:, :2] / q2h[:, 2:3]
        d_cam = np.mean(vnadir_to_ground(q1i / self.f, h1) - vnadir_to_ground(q2h / self.f, h2), axis=0)
        c_n = min(1.0, n_inl / cfg.inlier_threshold)
        h_img, w_img = cur.gray.shape
        share = grid_occupancy(p2[inl], w_img, h_img, cfg.grid_k)
        conf = c_n * share
        if conf < cfg.min_confidence or conf <= 0:
            return self._reject(RejectReason.LOW_CONFIDENCE,
                                f"confidence {conf:.3f} (C_n {c_n:.2f}, grid {share:.2f})")
        d_body = d_cam.copy()
        if np.any(self._cam_in_body):
            d_body -= lever_arm_shift(prev.world_R_cam, cur.world_R_cam, self._body_R_cam, self._cam_in_body)[:2]
        cov = displacement_covariance(d_body, 0.5 * (h1 + h2), self.f, conf, cfg)
        meas = WorldDisplacement(t_from=prev.t, t_to=cur.t, d_world=d_body, cov=cov, axes=(0, 1))
        Hpx = self._pixel_homography(H, prev.world_R_cam, cur.world_R_cam)
        return VoResult(measurement=meas, confidence=float(conf), c_inliers=float(c_n), grid_share=float(share),
                        n_matches=int(len(p1)), n_inliers=n_inl, sigma_m=float(np.sqrt(np.trace(cov) / 2)),
                        d_cam_world=d_cam, scale_ratio=scale_ratio, rotation_deg=rot, homography_vnadir=H,
                        homography_px=Hpx, pts_from=p1[inl].astype(np.float32), pts_to=p2[inl].astype(np.float32))

    def _pixel_homography(self, H: np.ndarray, R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
        """Virtual-nadir homography -> homography between undistorted pixels of the two frames."""
        Kv = np.diag([self.f, self.f, 1.0])
        Kinv = np.linalg.inv(self.K)
        M1 = Kv @ WORLD_R_VNADIR.T @ R1 @ Kinv
        M2 = Kv @ WORLD_R_VNADIR.T @ R2 @ Kinv
        Hp = np.linalg.inv(M2) @ H @ M1
        return Hp / Hp[2, 2]


def displacement_covariance(d_en: np.ndarray, height_m: float, f_px: float, confidence: float,
                            cfg: VoConfig) -> np.ndarray:
    """Covariance of a Layer 2 displacement [m^2] (module docstring, step 6)."""
    s0_sq = (cfg.sigma_reg_px * height_m / f_px) ** 2 + (cfg.sigma_rel_att_rad * height_m) ** 2
    d = np.asarray(d_en, float).reshape(2)
    return (s0_sq * np.eye(2) + cfg.sigma_height_rel ** 2 * np.outer(d, d)) / confidence ** 2
