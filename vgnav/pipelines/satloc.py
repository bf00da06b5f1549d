"""SatLoc: nadir frames -> Layers 1-3 -> estimator measurements (and the SatLoc KF baseline).

:class:`SatlocSource` runs the three layers of SatLoc-Fusion on each frame with
the estimator's causal prediction (attitude for de-rotation, camera height,
Layer 1's retrieval prior and its covariance):

* Layer 1 (:mod:`vgnav.satloc.absolute`) at most every ``layer1_period_s``
  (the paper: ~485 ms per query): a horizontal camera-centre fix, delivered
  ``layer1_latency_s`` after capture (the delay policy of the estimator places it);
* Layer 2 (:mod:`vgnav.satloc.vo`) every frame: the world (E, N) displacement
  between consecutive frames;
* Layer 3 (:mod:`vgnav.satloc.flow`) every frame: the world (E, N) velocity.

With ``adaptive=False`` (the paper's "static fusion" ablation) the layers'
confidence-derived covariances are replaced by fixed ones. Every layer output
is recorded (:class:`LayerRecord`), so the paper-faithful SatLoc KF
(:func:`run_satloc_kf_on_records`) consumes exactly the layer outputs the
vgnav estimator used on the same frames.
"""

from __future__ import annotations

import math

import time
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from vgnav.estimation.frontend import NavPrediction
from vgnav.estimation.measurements import HeadingFix, RelativePose, WorldDisplacement
from vgnav.flight import ns_to_s
from vgnav.maps.pyramid import MapPyramid
from vgnav.satloc.absolute import AbsoluteConfig, AbsoluteLocalizer
from vgnav.satloc.flow import FlowConfig, FlowVelocity
from vgnav.satloc.kf import (AbsoluteInput, FusionMode, Layer, SatlocKfConfig, VelocityInput, run_satloc_kf,
                             velocity_from_displacement)
from vgnav.satloc.vo import VisualOdometry, VoConfig
from vgnav.vision.frames import FrameSource

__all__ = ["LayerId", "LayerRecord", "SatlocFrontendInLoop", "SatlocPipelineConfig", "SatlocSource",
           "heading_fix", "run_satloc_kf_on_records"]


class LayerId(Enum):
    """The three SatLoc layers."""

    ABSOLUTE = 1
    VO = 2
    FLOW = 3


@dataclass(frozen=True)
class SatlocPipelineConfig:
    """Options of the SatLoc front-end chain.

    Attributes:
        vo, flow, absolute: per-layer options.
        layer1, layer2, layer3: which layers run (the ablation switches them off).
        adaptive: confidence-derived noise (True) or the fixed ``static_*`` sigmas.
        static_sigma_fix, static_sigma_disp, static_sigma_vel: fixed sigmas [m, m, m/s].
        layer1_period_s: Layer 1 runs at most this often [s].
        layer1_latency_s: a Layer 1 fix arrives this long after capture [s].
        ground_height: U of the (flat) ground [m].
        prior_sigma_min: floor of the retrieval prior's per-axis sigma [m].
        vertical_sigma: sigma of the (uninformative) vertical part of Layer 1 fixes [m].
        robust_fixes: Huber kernel on Layer 1 fixes.
        body_frame_odometry: give Layers 2 and 3 to the estimator as relative poses
            whose translation is in the body frame of the earlier frame (BetweenFactor;
            rotation uninformative, ``odometry_rot_sigma``) instead of world-frame
            displacement/velocity. The layers rotate their image motion into the world
            with the *predicted* attitude; in world axes the factor cannot see that, so
            a heading error would be locked in. In body axes the heading stays observable.
        odometry_rot_sigma: rotation sigma of those relative poses [rad] (loose: the
            rotation comes from the IMU, not from the images).
        odometry_up_sigma: sigma of their vertical component [m] (from the prediction).
        layer1_heading: also give the estimator Layer 1's heading: the homography's
            rotation is the heading error of the predicted attitude the view was
            ortho-normalised with, so each fix comes with an absolute yaw measurement
            (a :class:`~vgnav.estimation.measurements.HeadingFix`, :func:`heading_fix`). Without it
            the heading is observable only through the drift between position fixes.
        static_sigma_heading_deg: fixed heading sigma of the static-fusion ablation [deg].
    """

    vo: VoConfig = field(default_factory=VoConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    absolute: AbsoluteConfig = field(default_factory=AbsoluteConfig)
    layer1: bool = True
    layer2: bool = True
    layer3: bool = True
    adaptive: bool = True
    static_sigma_fix: float = 8.0
    static_sigma_disp: float = 0.5
    static_sigma_vel: float = 1.0
    layer1_period_s: float = 0.5
    layer1_latency_s: float = 0.485
    ground_height: float = 0.0
    prior_sigma_min: float = 8.0
    vertical_sigma: float = 1000.0
    robust_fixes: bool = True
    body_frame_odometry: bool = True
    odometry_rot_sigma: float = 0.5
    odometry_up_sigma: float = 5.0
    layer1_heading: bool = True
    static_sigma_heading_deg: float = 1.0


@dataclass(frozen=True)
class LayerRecord:
    """One layer output (or failure) on one frame.

    Attributes:
        t: capture time [s]. layer: which layer. ok: a measurement was produced.
        reason: why not (empty when ok). confidence: the layer's confidence in [0, 1].
        value: (2,) E/N fix [m], displacement [m] or velocity [m/s] (NaN if none).
        cov: (2, 2) covariance used (NaN if none). t_from: start of a VO interval [s].
        arrival: when the output reaches the estimator [s]. cost_s: wall time [s].
        extra: a few diagnostics (inliers, window, ...).
    """

    t: float
    layer: LayerId
    ok: bool
    reason: str = ""
    confidence: float = float("nan")
    value: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    cov: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    t_from: float = float("nan")
    arrival: float = float("nan")
    cost_s: float = float("nan")
    extra: dict = field(default_factory=dict)


def _reason(obj) -> str:
    r = getattr(obj, "last_reason", None)
    return "" if r is None else getattr(r, "name", str(r))


class SatlocSource:
    """Layers 1-3 on the frames of a nadir camera.

    Args:
        frames: the camera frames (disk or simulator).
        pyramid: the satellite map (None: Layer 1 off).
        cfg: options.
        t0_ns: epoch of the estimator clock [ns].
        keep_views: keep Layer 1's inputs/matches of every k-th query for display (0: none).
    """

    def __init__(self, frames: FrameSource, pyramid: MapPyramid | None, cfg: SatlocPipelineConfig, t0_ns: int,
                 keep_views: int = 0, prior_fn=None) -> None:
        self.frames = frames
        self.cfg = cfg
        self.frame_times = ns_to_s(np.asarray(frames.stamps_ns), int(t0_ns))
        cam = frames.camera
        self.K, self.dist = cam.K, cam.dist_coeffs
        self.body_T_cam = np.asarray(frames.body_T_cam, float)
        self.vo = VisualOdometry(cfg.vo, self.K, self.dist) if cfg.layer2 else None
        self.flow = FlowVelocity(cfg.flow, self.K, self.dist) if cfg.layer3 else None
        self.l1 = AbsoluteLocalizer(pyramid, cfg.absolute) if (cfg.layer1 and pyramid is not None) else None
        self.records: list[LayerRecord] = []
        self.views: list[tuple[float, np.ndarray, object]] = []
        self._keep_views = int(keep_views)
        self._n_l1 = 0
        self._last_l1 = -np.inf
        self._prev_R: np.ndarray | None = None
        self.prior_fn = prior_fn  # t -> (prior_en (2,), prior_cov (2, 2)) for Layer 1; None: the prediction's

    # -- per frame ------------------------------------------------------------
    def process(self, i: int, pred: NavPrediction | None) -> list:
        """Measurements of frame i (none before the estimator is initialised)."""
        if pred is None:
            self._prev_R = None
            return []
        cfg = self.cfg
        t = float(self.frame_times[i])
        wTc = np.asarray(pred.world_T_body, float) @ self.body_T_cam
        R = wTc[:3, :3]
        height = float(wTc[2, 3] - cfg.ground_height)
        if not height > 1.0:
            return []
        gray = self.frames.gray(i)
        prev = None
        if pred.previous is not None:
            wTc_prev = np.asarray(pred.previous.world_T_body, float) @ self.body_T_cam
            prev = (wTc_prev[:3, :3], float(wTc_prev[2, 3] - cfg.ground_height))
        out: list = []
        if self.vo is not None:
            out += self._odometry(self._layer2(t, gray, R, height, prev), pred)
        if self.flow is not None:
            out += self._odometry(self._layer3(t, gray, R, height, prev), pred)
        if self.l1 is not None and t - self._last_l1 >= cfg.layer1_period_s - 1e-9:
            self._last_l1 = t
            out += self._layer1(t, gray, R, height, wTc, pred)
        self._prev_R = R
        return out

    def _odometry(self, ms: list, pred: NavPrediction) -> list:
        """World displacement / velocity -> relative pose in the earlier body frame (see config)."""
        if not ms or not self.cfg.body_frame_odometry or pred.previous is None:
            return ms
        m = ms[0]
        if isinstance(m, WorldDisplacement):
            d2, c2, t_from = np.asarray(m.d_world), np.asarray(m.cov), m.t_from
        else:  # WorldVelocity over the frame interval
            dt = float(m.t - pred.previous.t)
            d2, c2, t_from = np.asarray(m.v_world) * dt, np.asarray(m.cov) * dt * dt, pred.previous.t
        if abs(t_from - pred.previous.t) > 1e-6:
            return ms
        Ti = np.asarray(pred.previous.world_T_body, float)
        Tj = np.asarray(pred.world_T_body, float)
        Ri = Ti[:3, :3]
        d = np.array([d2[0], d2[1], Tj[2, 3] - Ti[2, 3]])
        cw = np.zeros((3, 3))
        cw[:2, :2] = c2
        cw[2, 2] = self.cfg.odometry_up_sigma ** 2
        rel = np.eye(4)
        rel[:3, :3] = Ri.T @ Tj[:3, :3]
        rel[:3, 3] = Ri.T @ d
        cov = np.zeros((6, 6))
        cov[:3, :3] = np.eye(3) * self.cfg.odometry_rot_sigma ** 2
        cov[3:, 3:] = Ri.T @ cw @ Ri
        return [RelativePose(t_from=float(t_from), t_to=float(m.t), from_T_to=rel, cov=cov, robust=True)]

    def _layer2(self, t, gray, R, h, prev) -> list:
        c0 = time.perf_counter()
        kw = {} if prev is None else {"world_R_cam_prev": prev[0], "height_prev_m": prev[1]}
        res = self.vo.process(t, gray, R, h, **kw)
        dt = time.perf_counter() - c0
        if res is None:
            self.records.append(LayerRecord(t, LayerId.VO, False, _reason(self.vo), cost_s=dt))
            return []
        m = res.measurement
        if not self.cfg.adaptive:
            m = replace(m, cov=np.eye(2) * self.cfg.static_sigma_disp ** 2)
        self.records.append(LayerRecord(t, LayerId.VO, True, confidence=res.confidence, value=m.d_world,
                                        cov=m.cov, t_from=m.t_from, arrival=t, cost_s=dt,
                                        extra={"inliers": res.n_inliers, "grid_share": res.grid_share}))
        return [m]

    def _layer3(self, t, gray, R, h, prev) -> list:
        R_prev = self._prev_R if prev is None else prev[0]
        dR = None if R_prev is None else R_prev.T @ R
        kw = {} if prev is None else {"world_R_cam_prev": prev[0], "height_prev_m": prev[1]}
        c0 = time.perf_counter()
        res = self.flow.process(t, gray, R, h, dR, **kw)
        dt = time.perf_counter() - c0
        if res is None:
            self.records.append(LayerRecord(t, LayerId.FLOW, False, _reason(self.flow), cost_s=dt))
            return []
        m = res.measurement
        if not self.cfg.adaptive:
            m = replace(m, cov=np.eye(2) * self.cfg.static_sigma_vel ** 2)
        self.records.append(LayerRecord(t, LayerId.FLOW, True, confidence=res.confidence, value=m.v_world,
                                        cov=m.cov, t_from=t - res.dt, arrival=t, cost_s=dt,
                                        extra={"fb_error_px": res.fb_error_px, "tracks": res.n_tracks}))
        return [m]

    def _layer1(self, t, gray, R, h, wTc, pred: NavPrediction) -> list:
        cfg = self.cfg
        if self.prior_fn is not None:
            prior_en, cov = self.prior_fn(t)
        else:
            prior_en = wTc[:2, 3]
            cov = np.eye(2) * 50.0 ** 2 if pred.cov_p is None else np.asarray(pred.cov_p)[:2, :2]
        cov = np.asarray(cov, float) + np.eye(2) * cfg.prior_sigma_min ** 2
        c0 = time.perf_counter()
        res = self.l1.localize(gray, self.K, self.dist, R, h, np.asarray(prior_en, float), cov, t)
        dt = time.perf_counter() - c0
        self._n_l1 += 1
        if self._keep_views and (self._n_l1 - 1) % self._keep_views == 0:
            self.views.append((t, gray, res))
        if res.fix is None:
            self.records.append(LayerRecord(t, LayerId.ABSOLUTE, False, getattr(res.reason, "name", ""),
                                            cost_s=dt))
            return []
        fx = res.fix
        arrival = t + cfg.layer1_latency_s
        m = fx.to_position_fix(up=float(wTc[2, 3]), var_up=cfg.vertical_sigma ** 2, arrival=arrival,
                               lever_arm_body=self.body_T_cam[:3, 3], robust=cfg.robust_fixes)
        if not cfg.adaptive:
            c = np.diag([cfg.static_sigma_fix ** 2, cfg.static_sigma_fix ** 2, cfg.vertical_sigma ** 2])
            m = replace(m, cov=c)
        self.records.append(LayerRecord(t, LayerId.ABSOLUTE, True, confidence=fx.confidence, value=fx.p_en,
                                        cov=m.cov[:2, :2], arrival=arrival, cost_s=dt,
                                        extra={"inliers": fx.n_inliers, "rank": fx.candidate_rank,
                                               "rotation_deg": fx.rotation_deg,
                                               "rotation_sigma_deg": fx.rotation_sigma_deg}))
        out: list = [m]
        if cfg.layer1_heading and np.isfinite(fx.rotation_sigma_deg):
            sig = fx.rotation_sigma_deg if cfg.adaptive else cfg.static_sigma_heading_deg
            out.append(heading_fix(t, np.asarray(pred.world_T_body, float), fx.rotation_deg, sig,
                                   arrival=arrival, robust=cfg.robust_fixes))
        return out


def heading_fix(t: float, world_T_body_pred: np.ndarray, heading_error_deg: float, sigma_deg: float, *,
                arrival: float | None = None, robust: bool = True) -> HeadingFix:
    """An absolute-yaw measurement from the heading error of a view made with a predicted pose.

    The true heading is the predicted one minus the error (a rotation of
    ``-heading_error`` about world up), so the measured yaw is
    ``yaw(world_R_body_pred) - heading_error`` (:class:`~vgnav.estimation.measurements.HeadingFix`:
    yaw of the body x axis, counter-clockwise from east).

    Args:
        t: capture time [s].
        world_T_body_pred: (4, 4) the predicted body pose the measurement was made with.
        heading_error_deg: predicted minus true heading (counter-clockwise about world up) [deg]
            (:attr:`~vgnav.satloc.absolute.AbsoluteFix.rotation_deg`).
        sigma_deg: its standard deviation [deg].
        arrival: availability time [s]. robust: Huber kernel.
    """
    R = np.asarray(world_T_body_pred, float)[:3, :3]
    yaw = math.atan2(R[1, 0], R[0, 0]) - math.radians(float(heading_error_deg))
    return HeadingFix(t=float(t), yaw=yaw, sigma=math.radians(float(sigma_deg)), arrival=arrival, robust=robust)


class SatlocFrontendInLoop:
    """:class:`~vgnav.estimation.frontend.FrameFrontend` adapter over :class:`SatlocSource`."""

    wants_covariance = True
    wants_previous = True

    def __init__(self, source: SatlocSource) -> None:
        self.source = source
        self.frame_times = source.frame_times

    def process(self, i: int, prediction: NavPrediction | None) -> list:
        return self.source.process(i, prediction)


def run_satloc_kf_on_records(records: list[LayerRecord], t0: float, p0_en: np.ndarray, P0: np.ndarray,
                             cfg: SatlocKfConfig = SatlocKfConfig(), *, adaptive: bool = True,
                             out_rate_hz: float = 10.0, t_end: float | None = None
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper-faithful SatLoc KF over recorded layer outputs (same frames as vgnav).

    Layer 2 displacements become velocities (d / dt); Layer 3 velocities and Layer 1
    fixes go in with their confidences (the KF maps confidence to noise itself).
    Returns (t, p_en, cov) at ``out_rate_hz`` from ``t0``.
    """
    cfg = replace(cfg, fusion=FusionMode.ADAPTIVE if adaptive else FusionMode.STATIC)
    vel: list[VelocityInput] = []
    fixes: list[AbsoluteInput] = []
    for r in records:
        if not r.ok or r.t < t0:
            continue
        conf = float(np.clip(r.confidence, 0.0, 1.0))
        if r.layer is LayerId.VO:
            vel.append(velocity_from_displacement(r.t_from, r.t, r.value, conf))
        elif r.layer is LayerId.FLOW:
            vel.append(VelocityInput(t=r.t, v_en=r.value, confidence=conf, source=Layer.FLOW, dt=r.t - r.t_from))
        else:
            fixes.append(AbsoluteInput(t=r.t, arrival=r.arrival, p_en=r.value, cov=r.cov, confidence=conf))
    vel.sort(key=lambda v: v.t)
    return run_satloc_kf(vel, fixes, cfg, t0, p0_en, P0, out_rate_hz=out_rate_hz, t_end=t_end)



class SatlocKfInLoop:
    """The paper-faithful SatLoc KF with its own front-end loop.

    Run as a :class:`~vgnav.estimation.frontend.FrameFrontend` of a vgnav estimator
    that gets *no* vision measurements (IMU, barometer and the fixes before the
    denial only): that estimator plays the flight controller's INS and supplies
    what SatLoc-Fusion takes from it, the attitude and height for the layers. The
    KF's own state is Layer 1's retrieval prior, Layers 2/3 drive its prediction
    and Layer 1 fixes update it at arrival (``cfg.delay``). Nothing is returned to
    the INS. :attr:`trajectory` holds the KF's online estimate after each frame.
    """

    wants_covariance = False
    wants_previous = True

    def __init__(self, frames: FrameSource, pyramid: MapPyramid | None, cfg: SatlocPipelineConfig, t0_ns: int,
                 t_start: float, p0_en: np.ndarray, P0: np.ndarray, kf_cfg: SatlocKfConfig = SatlocKfConfig()
                 ) -> None:
        from vgnav.satloc.kf import SatlocKf

        kf_cfg = replace(kf_cfg, fusion=FusionMode.ADAPTIVE if cfg.adaptive else FusionMode.STATIC)
        self.kf = SatlocKf(kf_cfg, float(t_start), np.asarray(p0_en, float), np.asarray(P0, float))
        self.source = SatlocSource(frames, pyramid, replace(cfg, body_frame_odometry=False), t0_ns,
                                   prior_fn=self._prior)
        self.frame_times = self.source.frame_times
        self.t_start = float(t_start)
        self._pending_fixes: list[AbsoluteInput] = []
        self.out_t: list[float] = []
        self.out_p: list[np.ndarray] = []
        self.out_cov: list[np.ndarray] = []

    def _prior(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self.kf.state(), self.kf.cov()

    def _deliver(self, t: float) -> None:
        self._pending_fixes.sort(key=lambda f: f.arrival)
        while self._pending_fixes and self._pending_fixes[0].arrival <= t + 1e-9:
            self.kf.add_absolute(self._pending_fixes.pop(0))

    def process(self, i: int, prediction: NavPrediction | None) -> list:
        t = float(self.frame_times[i])
        if prediction is None or t < self.t_start:
            self.source.process(i, None)
            return []
        self._deliver(t)
        n0 = len(self.source.records)
        self.source.process(i, prediction)
        for r in self.source.records[n0:]:
            if not r.ok:
                continue
            conf = float(np.clip(r.confidence, 0.0, 1.0))
            if r.layer is LayerId.VO:
                self.kf.add_velocity(velocity_from_displacement(r.t_from, r.t, r.value, conf))
            elif r.layer is LayerId.FLOW:
                self.kf.add_velocity(VelocityInput(t=r.t, v_en=r.value, confidence=conf, source=Layer.FLOW,
                                                   dt=r.t - r.t_from))
            else:
                self._pending_fixes.append(AbsoluteInput(t=r.t, arrival=r.arrival, p_en=r.value, cov=r.cov,
                                                         confidence=conf))
        if self.kf.t < t:
            self.kf.advance(t)
        self.out_t.append(t)
        self.out_p.append(self.kf.state())
        self.out_cov.append(self.kf.cov())
        return []

    @property
    def records(self) -> list[LayerRecord]:
        return self.source.records
