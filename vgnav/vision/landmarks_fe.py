"""Landmark front-end: predicted landmark pixels, windowed detection, gated optimal matching.

One call per frame (the VAL paper's "Compute Predicted Landing Lights" and
"Estimate Detected Landing Lights" blocks, its Figs. 11 and 18-21):

1. **Predict.** Every known landmark (ENU world points) is projected with the
   filter's predicted ``world_T_cam`` by :func:`vgnav.vision.render.project_world`;
   landmarks outside the frustum (near/far planes, image bounds inset by
   ``cull_margin_px``) are culled.
2. **Detect** only in square windows around the predictions (that is what makes
   it fast). Overlapping windows are first merged into one rectangle, and a
   detection is kept only inside its own (un-padded) rectangle, so no pixel is
   searched twice and no detection is counted twice.

   * ``Detector.HARRIS`` (day), for painted-marking corners and cone blobs alike:
     Harris corners (local maxima of ``cv2.cornerHarris`` above ``quality`` x the
     window's strongest and above the response of an ideal 90-degree corner of
     contrast ``min_contrast``), refined by ``cv2.cornerSubPix`` in a window kept
     clear of neighbouring candidates; and blob centres (bright or dark): extrema of
     a difference of Gaussians at the scale each landmark should have
     (``blob_size_m`` at its predicted depth), above an ideal-disc floor and
     ``blob_snr`` robust sigmas of the window's texture, edge responses rejected
     (Hessian ratio), located by a quadratic fit of the DoG peak, and kept only where
     the image is roughly point-symmetric about them. Reconciliation: Harris points
     on the rim of a large round blob are that blob (dropped); a non-round blob with
     a corner 2-3.5 sigma away is the inside of a painted corner or dash (dropped,
     the corner stays); whatever remains closer than ``min_distance_px`` to a blob
     is merged into the blob.
   * ``Detector.BLOBS`` (night): pixels brighter than ``max(night_threshold,
     window median + min_contrast)``, 8-connected components, centroid weighted by
     intensity above the window median.
   * ``Detector.HOUGH`` (night, the paper's references): ``cv2.HoughCircles``
     (gradient method) with radii about the expected blob size, centres refined by
     the same weighted centroid.
3. **Match** the *resolved* predictions (``min_separation``: landmarks predicted closer
   than 1.4 blob diameters to another are left out — they merge in the image) to
   the detections by the optimal bipartite assignment
   (``scipy.optimize.linear_sum_assignment``) on pixel distances with the radial
   gate Δp_r (``gate_px``): pairs farther apart than the gate are excluded before
   the solve (so they cannot distort it) and never reported; each landmark gets at
   most one detection and each detection at most one landmark. Among gated pairs the
   assignment maximises the number of matches first, then minimises the summed
   distance. Optionally (``shift_consensus``, off by default = the paper) the image
   shift common to all predictions is estimated first and the shifted predictions
   are assigned with a tighter gate, which keeps clutter near a landmark from
   stealing its match when the predicted pose is off by more than the clutter's
   distance.

Pixel sizes. ``gate_px``, ``window_px``, ``shift_tolerance_px`` and ``max_blob_sigma_px`` are given for
an image ``reference_width`` (1024 px) wide and are multiplied by
``width / reference_width`` for the actual camera: at the same field of view a
pose error moves a landmark by a number of pixels proportional to the focal
length, i.e. to the width, so the paper's 4096 x 2160 camera gets 4x (gate 12 px at
1024 -> 48 px at 4096). ``max_blob_area_px`` scales with the square of that
factor. ``min_distance_px``, ``cull_margin_px``, ``subpix_half_px``,
``min_blob_sigma_px`` and the Harris aperture are in actual pixels (they describe
the detector, not the pose uncertainty). Blob scales follow from ``blob_size_m``
and the predicted depth, so they are resolution-independent by construction.

All pixel coordinates are distorted pixels of the real image, OpenCV convention
(the centre of the top-left pixel is (0, 0)).

The detectors live in :mod:`vgnav.vision.landmark_detectors`, the pure matching
functions in :mod:`vgnav.vision.landmark_matching`; this module holds the options,
the per-frame result, the orchestration and :meth:`LandmarkFrontend.rematch`
(assignment to new predictions without detecting again).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vgnav.errors import VgnavError
from vgnav.vision.camera import PinholeCamera
from vgnav.vision.landmark_detectors import Detector, WindowDetector
from vgnav.vision.landmark_matching import consensus_shift, match_gated, resolved_mask
from vgnav.vision.render import project_world

__all__ = ["Detector", "LandmarkFrontendConfig", "FrontendTimings", "FrameMatches",
           "LandmarkFrontend", "match_gated", "resolved_mask", "consensus_shift", "REFERENCE_WIDTH_PX"]

REFERENCE_WIDTH_PX = 1024


@dataclass(frozen=True)
class LandmarkFrontendConfig:
    """Options of :class:`LandmarkFrontend` (pixel sizes: see the module docstring).

    Attributes:
        detector: which detector runs in the windows.
        gate_px: radial gate Δp_r at ``reference_width`` [px]; pairs farther apart are pruned.
        window_px: side of the square search window around each prediction at
            ``reference_width`` [px]; at least ``2 * gate_px``.
        min_distance_px: non-maximum suppression radius [actual px].
        reference_width: image width the scaled pixel sizes refer to [px].
        cull_margin_px: predictions must lie this far inside the image [actual px];
            negative values keep predictions up to that far outside.
        harris_block, harris_ksize, harris_k: ``cv2.cornerHarris`` block size,
            Sobel aperture and k.
        quality: Harris threshold relative to the window's strongest response, in [0, 1).
        min_contrast: weakest feature contrast accepted [grey levels]: the Harris
            floor is an ideal 90-degree corner of this contrast, the DoG floor an
            ideal disc, the night threshold at least the window median plus this.
        subpix: refine positions (cornerSubPix, quadratic DoG peak, centroid for Hough).
        subpix_half_px: cornerSubPix half window for Harris corners [actual px].
        blob_centres: with HARRIS, also detect blob centres.
        blob_size_m: expected landmark blob diameter on the ground [m] (0.7 m: a 28-inch traffic cone;
            lights); with the predicted depth it sets the blob scale.
        min_blob_sigma_px: smallest DoG sigma [actual px].
        max_blob_sigma_px: largest DoG sigma at ``reference_width`` [px].
        night_threshold: absolute brightness threshold of BLOBS [grey levels].
        max_blob_area_px: largest night blob at ``reference_width`` [px^2].
        hough_canny: upper Canny threshold of ``cv2.HoughCircles``.
        hough_votes: accumulator threshold of ``cv2.HoughCircles``.
        max_per_window: most candidates of one kind kept per merged window (strongest).
        max_blob_asymmetry: largest point-asymmetry of a DoG blob (0 = symmetric about
            its centre, ~1 = noise or a disc beside a line, >1.15 inside a right-angled
            corner); rejects DoG extrema inside painted corners.
        blob_snr: a DoG blob must also exceed this many robust standard deviations
            (1.4826 MAD) of the window's DoG response, so ground texture is not a blob.
        shift_consensus: before the assignment, estimate the image shift common to the
            predictions (a pose error moves distant landmarks nearly alike) as the one
            most pairs agree on, and assign the shifted predictions with the tighter
            ``shift_tolerance_px`` gate (pairs must still lie within ``gate_px``). Off =
            the paper's matching.
        shift_tolerance_px: gate about the shifted predictions, at ``reference_width`` [px].
        shift_min_support: landmarks that must agree on a shift before it is used.
        min_separation: a landmark predicted closer than this many blob diameters to
            another visible landmark is *unresolved* and not matched: at long range
            neighbouring cones merge into one blob or a bar whose ends are offset by a
            pixel or more, and the detections there belong to no single landmark
            (measured on the AFRC approach at 1024 px: 1.5-10 px residuals and 10 m
            pose errors). The blob diameter is the larger of ``blob_size_m`` at the
            predicted depth and the smallest DoG blob (``2 sqrt(2) min_blob_sigma_px``).
            0 disables the check.
    """

    detector: Detector = Detector.HARRIS
    gate_px: float = 12.0
    window_px: float = 32.0
    min_distance_px: float = 3.0
    reference_width: int = REFERENCE_WIDTH_PX
    cull_margin_px: float = 0.0
    harris_block: int = 3
    harris_ksize: int = 3
    harris_k: float = 0.04
    quality: float = 0.02
    min_contrast: float = 20.0
    subpix: bool = True
    subpix_half_px: int = 7
    blob_centres: bool = True
    blob_size_m: float = 0.7
    min_blob_sigma_px: float = 1.0
    max_blob_sigma_px: float = 8.0
    night_threshold: float = 100.0
    max_blob_area_px: float = 400.0
    hough_canny: float = 60.0
    hough_votes: float = 6.0
    max_per_window: int = 64
    max_blob_asymmetry: float = 1.1
    blob_snr: float = 5.0
    shift_consensus: bool = False
    shift_tolerance_px: float = 3.0
    shift_min_support: int = 3
    min_separation: float = 1.4

    def __post_init__(self) -> None:
        if not isinstance(self.detector, Detector):
            raise VgnavError(f"landmark front-end: detector must be a Detector, got {self.detector!r}")
        positive = {"gate_px": self.gate_px, "window_px": self.window_px,
                    "min_distance_px": self.min_distance_px, "reference_width": self.reference_width,
                    "harris_k": self.harris_k, "min_contrast": self.min_contrast,
                    "blob_size_m": self.blob_size_m, "min_blob_sigma_px": self.min_blob_sigma_px,
                    "max_blob_sigma_px": self.max_blob_sigma_px, "max_blob_area_px": self.max_blob_area_px,
                    "hough_canny": self.hough_canny, "hough_votes": self.hough_votes,
                    "max_per_window": self.max_per_window, "harris_block": self.harris_block,
                    "subpix_half_px": self.subpix_half_px, "max_blob_asymmetry": self.max_blob_asymmetry,
                    "blob_snr": self.blob_snr, "shift_tolerance_px": self.shift_tolerance_px}
        for name, v in positive.items():
            if not (math.isfinite(v) and v > 0):
                raise VgnavError(f"landmark front-end: {name} must be positive, got {v}")
        if self.window_px < 2.0 * self.gate_px:
            raise VgnavError(f"landmark front-end: window_px ({self.window_px}) must be at least "
                             f"2 * gate_px ({2 * self.gate_px}) so the window holds the whole gate")
        if self.harris_ksize not in (1, 3, 5, 7):
            raise VgnavError(f"landmark front-end: harris_ksize must be 1, 3, 5 or 7, got {self.harris_ksize}")
        if not 0.0 <= self.quality < 1.0:
            raise VgnavError(f"landmark front-end: quality must be in [0, 1), got {self.quality}")
        if self.max_blob_sigma_px < self.min_blob_sigma_px:
            raise VgnavError("landmark front-end: max_blob_sigma_px must be >= min_blob_sigma_px")
        if not (math.isfinite(self.min_separation) and self.min_separation >= 0):
            raise VgnavError(f"landmark front-end: min_separation must be >= 0, got {self.min_separation}")
        if not math.isfinite(self.cull_margin_px) or not math.isfinite(self.night_threshold):
            raise VgnavError("landmark front-end: cull_margin_px and night_threshold must be finite")

    def pixel_scale(self, width: int) -> float:
        """Factor applied to the scaled pixel sizes for an image ``width`` px wide."""
        return float(width) / float(self.reference_width)

    def gate_for(self, width: int) -> float:
        """Effective radial gate Δp_r [px] for an image ``width`` px wide."""
        return self.gate_px * self.pixel_scale(width)


@dataclass(frozen=True)
class FrontendTimings:
    """Wall time of each stage of one frame [s]."""

    predict_s: float
    detect_s: float
    match_s: float

    @property
    def total_s(self) -> float:
        return self.predict_s + self.detect_s + self.match_s


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class FrameMatches:
    """Result of one frame. Arrays are read-only; pixels are distorted image pixels.

    Attributes:
        index: (M,) rows of the matched landmarks in the landmark table.
        names: (M,) their names.
        points_enu: (M, 3) their world (ENU) positions [m].
        uv_predicted: (M, 2) their predicted pixels.
        uv_detected: (M, 2) the detections assigned to them.
        visible: (V,) rows of every landmark predicted inside the frustum.
        uv_visible: (V, 2) their predicted pixels.
        depth_visible: (V,) their predicted camera-z depth [m].
        detections: (D, 2) every detection found in the windows.
        windows: (K, 4) merged search rectangles, int [x0, y0, x1, y1) [px].
        gate_px: the effective radial gate used [px].
        image_shift_px: (2,) common shift applied to the predictions before the
            assignment (zero unless ``shift_consensus`` found one) [px].
        timings: per-stage wall times.
    """

    index: np.ndarray
    names: tuple[str, ...]
    points_enu: np.ndarray
    uv_predicted: np.ndarray
    uv_detected: np.ndarray
    visible: np.ndarray
    uv_visible: np.ndarray
    depth_visible: np.ndarray
    detections: np.ndarray
    windows: np.ndarray
    gate_px: float
    image_shift_px: np.ndarray
    timings: FrontendTimings

    @property
    def n_matched(self) -> int:
        """Matched landmarks (what COPOSIT gets; needs >= 4)."""
        return int(self.index.size)

    @property
    def n_visible(self) -> int:
        return int(self.visible.size)

    @property
    def n_detections(self) -> int:
        """All detections in the windows (the paper's Fig. 21 counts)."""
        return int(self.detections.shape[0])

    @property
    def residual_px(self) -> np.ndarray:
        """(M,) detected minus predicted distance [px]."""
        return np.linalg.norm(self.uv_detected - self.uv_predicted, axis=1)


class LandmarkFrontend:
    """Predict, detect in windows and match known landmarks, one frame at a time."""

    def __init__(self, cfg: LandmarkFrontendConfig | None = None) -> None:
        self.cfg = LandmarkFrontendConfig() if cfg is None else cfg

    # -- the frame ------------------------------------------------------------------
    def process(self, gray: np.ndarray, camera: PinholeCamera, world_T_cam: np.ndarray,
                names: Sequence[str], points_enu: np.ndarray) -> FrameMatches:
        """Match the landmark table against one grey image.

        Args:
            gray: (height, width) uint8 image of ``camera``.
            camera: the camera (intrinsics, distortion, near/far planes).
            world_T_cam: (4, 4) predicted camera pose (OpenCV camera axes, ENU world).
            names: (N,) landmark names. points_enu: (N, 3) landmark positions [m, ENU].

        Returns:
            The matches, visible landmarks, detections and stage timings.

        Raises:
            VgnavError: on an image of the wrong size/type or a malformed landmark table.
        """
        cfg = self.cfg
        g = np.asarray(gray)
        if g.ndim != 2 or g.dtype != np.uint8:
            raise VgnavError(f"landmark front-end: gray must be a (H, W) uint8 image, got {g.dtype} {g.shape}")
        if g.shape != (camera.height, camera.width):
            raise VgnavError(f"landmark front-end: gray is {g.shape[1]}x{g.shape[0]} but the camera is "
                             f"{camera.width}x{camera.height}")
        pts = np.asarray(points_enu, float)
        names = tuple(str(n) for n in names)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] != len(names) or not np.isfinite(pts).all():
            raise VgnavError(f"landmark front-end: points_enu must be finite (N, 3) with one row per name "
                             f"({len(names)} names), got shape {pts.shape}")
        s = cfg.pixel_scale(camera.width)
        gate = cfg.gate_px * s

        t0 = time.perf_counter()
        T = np.asarray(world_T_cam, float)
        uv_all, ok = project_world(camera, T, pts, margin_px=cfg.cull_margin_px)
        vis = np.flatnonzero(ok)
        uv_vis = uv_all[vis]
        depth = ((pts[vis] - T[:3, 3]) @ T[:3, :3])[:, 2]
        t1 = time.perf_counter()

        windows, members = self._windows(uv_vis, camera, s)
        detector = WindowDetector(cfg)
        sig = detector.blob_sigmas(depth, camera, s)
        found = [detector.detect(g, rect, uv_vis[m], sig[m], s) for rect, m in zip(windows, members)]
        det = np.concatenate(found, axis=0) if found else np.zeros((0, 2))
        t2 = time.perf_counter()

        shift = np.zeros(2)
        res = np.flatnonzero(self.resolved(uv_vis, depth, camera))
        if cfg.shift_consensus:
            shift, support = consensus_shift(uv_vis[res], det, gate, cfg.shift_tolerance_px * s)
            if support < cfg.shift_min_support:
                shift = np.zeros(2)
        i_p, i_d = self._assign(uv_vis, res, det, gate, shift, cfg.shift_tolerance_px * s)
        t3 = time.perf_counter()
        return self._result(names, pts, vis, uv_vis, depth, det, i_p, i_d, windows, gate, shift,
                            FrontendTimings(t1 - t0, t2 - t1, t3 - t2))

    def rematch(self, fm: FrameMatches, camera: PinholeCamera, names: Sequence[str], points_enu: np.ndarray,
                uv_predicted: np.ndarray, gate_px: float) -> FrameMatches:
        """Assign the detections of ``fm`` again, to new predictions of its visible landmarks.

        No detection is redone: this is the cheap step of hypothesise-and-verify
        matching (predictions shifted by a hypothesis, or reprojected from a solved
        pose, with their own gate).

        Args:
            fm: a result of :meth:`process` on the same frame and landmark table.
            camera: its camera. names, points_enu: the landmark table given to :meth:`process`.
            uv_predicted: (V, 2) new predicted pixels of ``fm.visible`` [px].
            gate_px: radial gate about them [actual px].
        """
        t0 = time.perf_counter()
        uv = np.asarray(uv_predicted, float).reshape(-1, 2)
        if uv.shape[0] != fm.n_visible:
            raise VgnavError(f"landmark front-end: rematch needs {fm.n_visible} predictions, got {uv.shape[0]}")
        pts = np.asarray(points_enu, float)
        names = tuple(str(n) for n in names)
        res = np.flatnonzero(self.resolved(uv, fm.depth_visible, camera))
        i_p, i_d = self._assign(uv, res, fm.detections, gate_px, np.zeros(2), gate_px)
        t = FrontendTimings(0.0, 0.0, time.perf_counter() - t0)
        return self._result(names, pts, fm.visible, uv, fm.depth_visible, fm.detections, i_p, i_d, fm.windows,
                            gate_px, np.zeros(2), t)

    def resolved(self, uv: np.ndarray, depth: np.ndarray, camera: PinholeCamera) -> np.ndarray:
        """(V,) True for predictions detectable on their own (see ``min_separation``)."""
        cfg = self.cfg
        return resolved_mask(uv, depth, math.sqrt(camera.fx * camera.fy), cfg.blob_size_m, cfg.min_separation,
                             2.0 * math.sqrt(2.0) * cfg.min_blob_sigma_px)

    @staticmethod
    def _assign(uv_vis, res, det, gate, shift, tol):
        """Gated assignment of the resolved predictions ``uv_vis[res]`` (+ shift): rows into uv_vis, det."""
        uv_res = uv_vis[res]
        if shift.any():
            i_p, i_d = match_gated(uv_res + shift, det, tol)
            inside = np.linalg.norm(det[i_d] - uv_res[i_p], axis=1) <= gate
            i_p, i_d = i_p[inside], i_d[inside]
        else:
            i_p, i_d = match_gated(uv_res, det, gate)
        return res[i_p], i_d

    @staticmethod
    def _result(names, pts, vis, uv_vis, depth, det, i_p, i_d, windows, gate, shift, timings) -> FrameMatches:
        idx = vis[i_p]
        return FrameMatches(
            index=_ro(idx), names=tuple(names[i] for i in idx), points_enu=_ro(pts[idx]),
            uv_predicted=_ro(uv_vis[i_p]), uv_detected=_ro(det[i_d]), visible=_ro(vis),
            uv_visible=_ro(uv_vis), depth_visible=_ro(depth), detections=_ro(det),
            windows=_ro(np.asarray(windows, np.int64).reshape(-1, 4)), gate_px=gate, image_shift_px=_ro(shift),
            timings=timings)

    # -- windows --------------------------------------------------------------------
    def _windows(self, uv: np.ndarray, camera: PinholeCamera, s: float) -> tuple[list, list]:
        """Square windows about the predictions, overlapping ones merged (half-open int rects)."""
        half = 0.5 * self.cfg.window_px * s
        rects: list[list[int]] = []
        members: list[list[int]] = []
        for i, (u, v) in enumerate(uv):
            r = [max(0, math.floor(u - half)), max(0, math.floor(v - half)),
                 min(camera.width, math.ceil(u + half) + 1), min(camera.height, math.ceil(v + half) + 1)]
            if r[0] < r[2] and r[1] < r[3]:
                rects.append(r)
                members.append([i])
        merged = True
        while merged:
            merged = False
            for a in range(len(rects)):
                for b in range(len(rects) - 1, a, -1):
                    ra, rb = rects[a], rects[b]
                    if ra[0] < rb[2] and rb[0] < ra[2] and ra[1] < rb[3] and rb[1] < ra[3]:
                        rects[a] = [min(ra[0], rb[0]), min(ra[1], rb[1]), max(ra[2], rb[2]), max(ra[3], rb[3])]
                        members[a] += members.pop(b)
                        rects.pop(b)
                        merged = True
        return rects, [np.asarray(m, np.int64) for m in members]
