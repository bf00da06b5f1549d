"""SatLoc Layer 3: horizontal velocity from sparse optical flow, gyro de-rotation and baro height.

Pipeline per frame (``FlowVelocity.process``), for consecutive frames 1 (previous) and 2 (current):

1. Harris corners in frame 1, tracked into frame 2 with pyramidal Lucas-Kanade
   and back again (forward-backward error ``e_i = |p_i - back(fwd(p_i))|``).
   LK starts from the positions predicted by the gyro rotation and a velocity
   prior (the caller's or the last measured one). Tracks with ``e_i > fb_max_px``,
   that left the image, or whose patches do not correlate (NCC < ``min_ncc``:
   fog and sensor noise give tiny FB errors *and* tiny SSD, but no
   correlation) are not used in the fit.
2. De-rotation (mandatory for a nadir camera: a pitch of 1 deg shifts the image like
   a forward translation of ``h * tan(1 deg)``, 2.6 m at 150 m): frame-1 rays are rotated
   into the north-up virtual nadir view with the attitude ``world_R_cam(1)``
   and frame-2 rays with ``world_R_cam(1) @ d_R_gyro``, where ``d_R_gyro`` is the
   gyro-integrated ``cam1_R_cam2`` (see :func:`vgnav.satloc.nadir.body_to_cam_rotation`).
   After it, the flow of ground points is a pure zoom + translation
   (:mod:`vgnav.satloc.nadir`). With ``derotate=False`` the rotation is
   ignored (``d_R_gyro`` taken as identity) — for comparison only.
3. A 4-DoF similarity ``q2 = s R(theta) (q1 - c) + c + t`` in virtual-nadir
   pixels, centred at ``c`` = the virtual position of frame 1's principal point
   (RANSAC, ``cv2.estimateAffinePartial2D``). ``t`` is the de-rotated flow at
   the principal point; the scale absorbs climb / descent. It is rejected
   when ``s`` disagrees with the baro ratio ``h1 / h2`` or ``theta`` is large.
4. Camera displacement ``d = h1 en(c / f) - h2 en((c + t) / f)`` with
   ``en(m) = (m_x, -m_y)``, the barometric heights ``h1``, ``h2`` of the camera above
   the ground; velocity ``v = d / dt`` in world (E, N). This is the *mean*
   velocity over the interval; it is stamped at the later frame
   (``VelocityStamp.LATER_FRAME``, default: it coincides with Layer 2's
   ``t_to`` and so adds no estimator state; it lags by dt / 2) or at the
   mid-time (``VelocityStamp.MID_INTERVAL``: unbiased to second order).
   With a lever arm, the rotation-induced camera velocity is removed.
5. Confidence (paper Sec. 2.2.4, formulas lost in our copy; faithful
   versions). Forward-backward, over *all* N corners of frame 1 (a lost track
   -- LK failure either way, or out of the image -- counts at the cap):
   ``E_fb = mean_i min(e_i, fb_cap_px)``, ``C_fb = min(1, fb_thresh_px / E_fb)``.
   Photometric, over the tracked points: ``E_ssd = mean_i min(SSD_i, ssd_cap)``
   with ``SSD_i`` the sum of squared differences between the ``patch_px`` x
   ``patch_px`` patch at ``p_i`` in frame 1 and at its track in frame 2, divided
   by the patch area (intensities in [0, 1]), ``C_ssd = min(1, ssd_thresh / E_ssd)``.
   Combined ``C = C_fb * C_ssd``. (The threshold form of Layer 2's
   ``min(1, n / N_th)``, inverted for errors: 1 in nominal conditions.)
6. Confidence -> noise: per axis
   ``sigma_0 = sqrt((sigma_flow_px h / f)^2 + (sigma_rel_att_rad h)^2) / dt`` [m/s]
   (flow registration error at the ground sampling distance; gyro relative-rotation
   error times height) plus ``sigma_height_rel`` along the velocity;
   ``cov = (sigma_0^2 I + sigma_height_rel^2 v v^T) / C^2``. No measurement
   below ``min_confidence``.

Never raises on data: textureless / noise frames, too few tracks and
implausible fits return None and set :attr:`FlowVelocity.last_reason`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import cv2
import numpy as np

from vgnav.estimation.measurements import WorldVelocity
from vgnav.satloc.nadir import (
    repredict_previous,
    NADIR_BODY_R_CAM,
    RejectReason,
    focal_px,
    is_rotation,
    lever_arm_shift,
    normalized_to_vnadir,
    patch_similarity,
    predict_pixels,
    track_forward_backward,
    vnadir_pixels,
    vnadir_to_ground,
)


class VelocityStamp(Enum):
    """Which time a Layer 3 velocity (the mean over the frame interval) is attached to."""

    LATER_FRAME = "later"   #: capture time of the current frame (lags the true mean time by dt / 2)
    MID_INTERVAL = "mid"    #: (t_prev + t) / 2


@dataclass(frozen=True)
class FlowConfig:
    """Options of :class:`FlowVelocity` (defaults for 640x480 at 100-300 m, ~10 Hz).

    Attributes:
        max_corners, quality_level, min_distance_px, harris_k, block_size: Harris corners.
        lk_win_px, lk_levels: LK window [px] and pyramid levels above the base (the
            gyro + last-velocity prediction leaves little motion to search).
        lk_iters, lk_eps_px: LK stopping rule per level (iterations, step size [px]).
        fb_max_px: tracks with a larger forward-backward error are not fitted [px].
        fb_cap_px: truncation of e_i in the FB confidence (lost tracks count as this) [px].
        fb_thresh_px: FB error up to which C_fb = 1 [px].
        patch_px: side of the SSD / NCC patch [px].
        ssd_cap, ssd_thresh: truncation and threshold of the SSD confidence
            (mean squared difference, intensities in [0, 1]).
        min_ncc: tracks with less patch correlation are not fitted (-1: off).
        fit_thresh_px: RANSAC threshold of the similarity fit (virtual-nadir px).
        min_tracks, min_inliers: fewer -> TOO_FEW_TRACKS / DEGENERATE_MODEL.
        min_confidence: no measurement below this.
        max_scale_error: limit on |s / (h1 / h2) - 1|.
        max_rotation_deg: limit on the residual rotation after de-rotation [deg].
        max_dt_s: longer intervals are not measured [s].
        derotate: apply the gyro de-rotation (keep True; False only to show why).
        stamp: time stamp of the velocity.
        sigma_flow_px, sigma_rel_att_rad, sigma_height_rel: noise model (module docstring).
        cam_in_body: camera centre in the body frame [m]; body_R_cam: its mounting rotation.
    """

    max_corners: int = 300
    quality_level: float = 0.01
    min_distance_px: float = 15.0
    harris_k: float = 0.04
    block_size: int = 3
    lk_win_px: int = 15
    lk_levels: int = 2
    lk_iters: int = 10
    lk_eps_px: float = 0.05
    fb_max_px: float = 1.0
    fb_cap_px: float = 5.0
    fb_thresh_px: float = 0.5
    patch_px: int = 9
    ssd_cap: float = 0.05
    ssd_thresh: float = 0.002
    min_ncc: float = 0.6
    fit_thresh_px: float = 1.0
    min_tracks: int = 20
    min_inliers: int = 15
    min_confidence: float = 0.1
    max_scale_error: float = 0.1
    max_rotation_deg: float = 3.0
    max_dt_s: float = 1.0
    derotate: bool = True
    stamp: VelocityStamp = VelocityStamp.LATER_FRAME
    sigma_flow_px: float = 0.3
    sigma_rel_att_rad: float = 3e-4
    sigma_height_rel: float = 0.02
    cam_in_body: tuple[float, float, float] = (0.0, 0.0, 0.0)
    body_R_cam: tuple[tuple[float, ...], ...] = tuple(map(tuple, NADIR_BODY_R_CAM.tolist()))

    def __post_init__(self) -> None:
        if not isinstance(self.stamp, VelocityStamp):
            raise ValueError(f"stamp must be a VelocityStamp, got {self.stamp!r}")
        for name in ("max_corners", "min_distance_px", "lk_win_px", "fb_max_px", "fb_cap_px", "fb_thresh_px",
                     "patch_px", "ssd_cap", "ssd_thresh", "fit_thresh_px", "max_dt_s", "block_size", "lk_iters",
                     "lk_eps_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FlowConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.lk_levels < 0 or self.min_tracks < 3 or self.min_inliers < 3:
            raise ValueError("FlowConfig: lk_levels >= 0, min_tracks >= 3 and min_inliers >= 3 required")
        if not 0 < self.quality_level <= 1 or not -1 <= self.min_ncc < 1 or not 0 <= self.min_confidence < 1:
            raise ValueError("FlowConfig: quality_level in (0, 1], min_ncc in [-1, 1), min_confidence in [0, 1)")
        for name in ("sigma_flow_px", "sigma_rel_att_rad", "sigma_height_rel"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"FlowConfig.{name} must be >= 0")
        if self.sigma_flow_px == 0 and self.sigma_rel_att_rad == 0:
            raise ValueError("FlowConfig: sigma_flow_px and sigma_rel_att_rad cannot both be 0")
        if not is_rotation(np.array(self.body_R_cam, float)) or len(self.cam_in_body) != 3:
            raise ValueError("FlowConfig.body_R_cam must be a rotation and cam_in_body 3 numbers")


@dataclass(frozen=True)
class FlowResult:
    """One Layer 3 step: the velocity and its diagnostics.

    Attributes:
        measurement: body velocity in world (E, N).
        confidence: C = c_fb * c_ssd in (0, 1].
        c_fb, c_ssd: forward-backward and photometric confidences.
        fb_error_px: truncated mean FB error E_fb [px].
        ssd: truncated mean SSD E_ssd (mean squared difference, [0, 1] intensities).
        n_corners: Harris corners in the previous frame.
        n_tracks: tracks entering the fit; n_inliers: similarity inliers.
        dt: frame interval [s].
        sigma_mps: 1-sigma per axis [m/s] (sqrt of the mean diagonal).
        v_cam_world: camera-centre velocity (E, N) [m/s] (before the lever-arm correction).
        flow_px: de-rotated flow at the principal point (virtual-nadir px).
        scale_ratio: similarity scale / (h1 / h2); rotation_deg: its residual rotation [deg].
        gyro_attitude_diff_deg: angle between world_R_cam(1) @ d_R_gyro and world_R_cam(2) [deg].
        pts_from, pts_to: inlier pixel positions in the previous / current frame.
    """

    measurement: WorldVelocity
    confidence: float
    c_fb: float
    c_ssd: float
    fb_error_px: float
    ssd: float
    n_corners: int
    n_tracks: int
    n_inliers: int
    dt: float
    sigma_mps: float
    v_cam_world: np.ndarray
    flow_px: np.ndarray
    scale_ratio: float
    rotation_deg: float
    gyro_attitude_diff_deg: float
    pts_from: np.ndarray = field(repr=False)
    pts_to: np.ndarray = field(repr=False)


@dataclass
class _Frame:
    t: float
    gray: np.ndarray
    world_R_cam: np.ndarray
    height: float
    corners: np.ndarray


def _angle_deg(R: np.ndarray) -> float:
    """Rotation angle of R [deg] (atan2 form: accurate for small angles)."""
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(s, 0.5 * (np.trace(R) - 1.0))))


class FlowVelocity:
    """SatLoc Layer 3 (method, confidence and noise model in the module docstring).

    Args:
        cfg: options.
        K: 3x3 camera matrix [px].
        dist: radtan (k1, k2, p1, p2) distortion (None: none).

    Attributes:
        last_reason: why the last call returned None (None after a measurement).
        last_detail: human-readable detail.
    """

    def __init__(self, cfg: FlowConfig, K: np.ndarray, dist: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.K = np.asarray(K, np.float64).reshape(3, 3)
        self.dist = None if dist is None else np.asarray(dist, np.float64).reshape(-1)
        self.f = focal_px(self.K)
        self._body_R_cam = np.array(cfg.body_R_cam, float)
        self._cam_in_body = np.array(cfg.cam_in_body, float)
        self._prev: _Frame | None = None
        self._last_v: np.ndarray | None = None
        self.last_reason: RejectReason | None = None
        self.last_detail: str = ""

    def reset(self) -> None:
        """Forget the reference frame."""
        self._prev = None
        self._last_v = None

    def process(self, t: float, gray: np.ndarray, world_R_cam: np.ndarray, height_m: float,
                d_R_gyro: np.ndarray | None, v_prior_world: np.ndarray | None = None, *,
                world_R_cam_prev: np.ndarray | None = None, height_prev_m: float | None = None
                ) -> FlowResult | None:
        """Velocity over the interval since the previous frame.

        Args:
            t: capture time [s].
            gray: (H, W) uint8 frame.
            world_R_cam: camera attitude at ``t`` (estimator / IMU).
            height_m: camera height above the ground at ``t`` (barometer) [m].
            d_R_gyro: gyro-integrated ``cam_prev_R_cam_cur`` (rotation of the
                current camera frame in the previous one) over the interval;
                ignored on the first frame (may be None there).
            v_prior_world: optional predicted camera velocity (E, N) [m/s] (e.g. the
                estimator's); it only seeds the LK search. None: the last measured
                velocity (zero after a failure).

        Returns:
            :class:`FlowResult` or None (see :attr:`last_reason`).
        """
        if not isinstance(gray, np.ndarray) or gray.ndim != 2 or gray.dtype != np.uint8:
            raise ValueError("gray must be a 2-D uint8 numpy array (grayscale frame)")
        if not (np.isfinite(t) and np.isfinite(height_m) and height_m > 0 and is_rotation(world_R_cam, 1e-5)):
            self.reset()
            return self._reject(RejectReason.BAD_INPUT, f"t={t!r}, height={height_m!r} or attitude invalid")
        prev = self._prev
        res = None
        reason = (RejectReason.FIRST_FRAME, "")
        if prev is not None and gray.shape != prev.gray.shape:
            prev = None
        if prev is not None:
            repredict_previous(prev, world_R_cam_prev, height_prev_m)
        if prev is not None and not 0 < t - prev.t <= self.cfg.max_dt_s:
            reason = (RejectReason.TIME_GAP, f"dt = {t - prev.t:.3f} s")
            prev = None
        if prev is not None and (d_R_gyro is None or not is_rotation(d_R_gyro, 1e-5)):
            reason = (RejectReason.BAD_INPUT, "d_R_gyro missing or not a rotation")
            prev = None
        cur = _Frame(float(t), gray, np.asarray(world_R_cam, np.float64), float(height_m),
                     np.zeros((0, 2), np.float32))
        if prev is not None:
            try:
                res = self._step(prev, cur, np.asarray(d_R_gyro, np.float64), v_prior_world)
            except cv2.error as e:  # never raise on data
                self.last_reason, self.last_detail = RejectReason.DEGENERATE_MODEL, f"OpenCV: {e}".splitlines()[0]
        c = cv2.goodFeaturesToTrack(gray, self.cfg.max_corners, self.cfg.quality_level, self.cfg.min_distance_px,
                                    blockSize=self.cfg.block_size, useHarrisDetector=True, k=self.cfg.harris_k)
        cur.corners = np.zeros((0, 2), np.float32) if c is None else c.reshape(-1, 2).astype(np.float32)
        self._prev = cur
        if prev is None:
            self._last_v = None
            return self._reject(*reason)
        if res is None:
            self._last_v = None
            return None
        self._last_v = res.v_cam_world
        self.last_reason, self.last_detail = None, ""
        return res

    def _reject(self, reason: RejectReason, detail: str = "") -> None:
        self.last_reason, self.last_detail = reason, detail
        return None

    def _step(self, prev: _Frame, cur: _Frame, d_R: np.ndarray, v_prior: np.ndarray | None) -> FlowResult | None:
        cfg = self.cfg
        p1 = prev.corners
        n = len(p1)
        if n < cfg.min_tracks:
            return self._reject(RejectReason.TEXTURELESS, f"{n} Harris corners in the reference frame")
        dt = cur.t - prev.t
        R1 = prev.world_R_cam
        R2 = R1 @ d_R if cfg.derotate else R1
        h1, h2 = prev.height, cur.height
        if v_prior is None:
            v_prior = np.zeros(2) if self._last_v is None else self._last_v
        d_prior = np.asarray(v_prior, float).reshape(2) * dt
        guess = predict_pixels(p1, self.K, self.dist, R1, R2, h1, h2, d_prior)
        p2, fb, ok = track_forward_backward(prev.gray, cur.gray, p1, guess, cfg.lk_win_px, cfg.lk_levels,
                                          cfg.lk_iters, cfg.lk_eps_px)
        hh, ww = cur.gray.shape
        ok &= (p2[:, 0] >= 0) & (p2[:, 0] <= ww - 1) & (p2[:, 1] >= 0) & (p2[:, 1] <= hh - 1)
        # confidences over all corners (lost tracks at the caps)
        e = np.full(n, cfg.fb_cap_px)
        e[ok] = np.minimum(fb[ok], cfg.fb_cap_px)
        idx = np.flatnonzero(ok)
        if len(idx) < cfg.min_tracks:
            return self._reject(RejectReason.TOO_FEW_TRACKS, f"{len(idx)} of {n} corners tracked")
        ssd, ncc = patch_similarity(prev.gray, p1[idx], cur.gray, p2[idx], cfg.patch_px)
        e_fb, e_ssd = float(e.mean()), float(np.minimum(ssd, cfg.ssd_cap).mean())
        c_fb = min(1.0, cfg.fb_thresh_px / max(e_fb, 1e-12))
        c_ssd = min(1.0, cfg.ssd_thresh / max(e_ssd, 1e-12))
        use = idx[(fb[idx] <= cfg.fb_max_px) & (ncc >= cfg.min_ncc)]
        if len(use) < cfg.min_tracks:
            return self._reject(RejectReason.TOO_FEW_TRACKS, f"{len(use)} of {n} tracks usable")
        q1, ok1 = vnadir_pixels(p1[use], self.K, self.dist, R1)
        q2, ok2 = vnadir_pixels(p2[use], self.K, self.dist, R2)
        good = ok1 & ok2
        use, q1, q2 = use[good], q1[good], q2[good]
        if len(use) < cfg.min_tracks:
            return self._reject(RejectReason.TOO_FEW_TRACKS, f"{len(use)} tracks below the horizon")
        c_pp, okc = normalized_to_vnadir(np.zeros((1, 2)), R1)
        if not okc[0]:
            return self._reject(RejectReason.BAD_INPUT, "principal ray above the horizon")
        c = self.f * c_pp[0]
        M, mask = cv2.estimateAffinePartial2D(q1 - c, q2 - c, method=cv2.RANSAC,
                                              ransacReprojThreshold=cfg.fit_thresh_px, maxIters=2000,
                                              confidence=0.999, refineIters=10)
        if M is None or mask is None or not np.all(np.isfinite(M)):
            return self._reject(RejectReason.DEGENERATE_MODEL, "no similarity fit")
        inl = mask.reshape(-1).astype(bool)
        n_inl = int(inl.sum())
        if n_inl < cfg.min_inliers:
            return self._reject(RejectReason.DEGENERATE_MODEL, f"{n_inl} similarity inliers")
        s = float(np.hypot(M[0, 0], M[1, 0]))
        rot = float(np.degrees(np.arctan2(M[1, 0], M[0, 0])))
        scale_ratio = s / (h1 / h2)
        if abs(scale_ratio - 1.0) > cfg.max_scale_error:
            return self._reject(RejectReason.DEGENERATE_MODEL, f"similarity scale {scale_ratio:.3f} x the baro ratio")
        if abs(rot) > cfg.max_rotation_deg:
            return self._reject(RejectReason.DEGENERATE_MODEL, f"residual rotation {rot:.2f} deg")
        conf = c_fb * c_ssd
        if conf < cfg.min_confidence or conf <= 0:
            return self._reject(RejectReason.LOW_CONFIDENCE,
                                f"confidence {conf:.3f} (C_fb {c_fb:.2f}, C_ssd {c_ssd:.2f})")
        tr = M[:, 2].copy()
        d_cam = (vnadir_to_ground((c / self.f)[None], h1) - vnadir_to_ground(((c + tr) / self.f)[None], h2))[0]
        v_cam = d_cam / dt
        v_body = v_cam.copy()
        if np.any(self._cam_in_body):
            v_body -= lever_arm_shift(R1, R2, self._body_R_cam, self._cam_in_body)[:2] / dt
        cov = velocity_covariance(v_body, 0.5 * (h1 + h2), self.f, dt, conf, cfg)
        t_meas = cur.t if cfg.stamp is VelocityStamp.LATER_FRAME else 0.5 * (prev.t + cur.t)
        meas = WorldVelocity(t=t_meas, v_world=v_body, cov=cov, axes=(0, 1))
        sel = use[inl]
        return FlowResult(measurement=meas, confidence=float(conf), c_fb=float(c_fb), c_ssd=float(c_ssd),
                          fb_error_px=e_fb, ssd=e_ssd, n_corners=n, n_tracks=int(len(use)), n_inliers=n_inl,
                          dt=float(dt), sigma_mps=float(np.sqrt(np.trace(cov) / 2)), v_cam_world=v_cam,
                          flow_px=tr, scale_ratio=scale_ratio, rotation_deg=rot,
                          gyro_attitude_diff_deg=_angle_deg((R1 @ d_R).T @ cur.world_R_cam),
                          pts_from=p1[sel].copy(), pts_to=p2[sel].copy())


def velocity_covariance(v_en: np.ndarray, height_m: float, f_px: float, dt: float, confidence: float,
                        cfg: FlowConfig) -> np.ndarray:
    """Covariance of a Layer 3 velocity [m^2/s^2] (module docstring, step 6)."""
    s0_sq = ((cfg.sigma_flow_px * height_m / f_px) ** 2 + (cfg.sigma_rel_att_rad * height_m) ** 2) / dt ** 2
    v = np.asarray(v_en, float).reshape(2)
    return (s0_sq * np.eye(2) + cfg.sigma_height_rel ** 2 * np.outer(v, v)) / confidence ** 2
