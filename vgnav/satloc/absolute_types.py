"""Layer-1 result and settings types: :class:`AbsoluteConfig`, :class:`AbsoluteFix`,
:class:`AbsoluteFixResult` and :class:`FixReason` (the algorithm, its confidences and
the sigma formula are described in :mod:`vgnav.satloc.absolute`, which re-exports these).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from vgnav.estimation.measurements import PositionFix
from vgnav.satloc.matching import MatcherKind
from vgnav.satloc.retrieval import Candidate, DescriptorKind, RetrievalConfig

__all__ = ["FixReason", "AbsoluteConfig", "AbsoluteFix", "AbsoluteFixResult"]

class FixReason(enum.Enum):
    """Why Layer 1 gave no fix."""

    INVALID_INPUT = "invalid_input"    # NaN/inf input, altitude <= 1 m, view too oblique, or
                                       # footprint too small/large for the map's levels
    NO_TEXTURE = "no_texture"          # flat or noise-only view (water, fog)
    OUTSIDE_MAP = "outside_map"        # the prior's search region holds no covered window
    NO_MATCH = "no_match"              # too few feature matches / homography inliers
    GEOMETRY = "geometry"              # homography inconsistent with scale 1 / north-up
    LOW_CONFIDENCE = "low_confidence"  # combined confidence below the threshold


@dataclass(frozen=True)
class AbsoluteConfig:
    """Layer-1 settings (defaults tuned on synthetic cross-appearance views).

    Attributes:
        descriptor: global descriptor for retrieval.
        matcher: local matcher for refinement.
        retrieval: search-region settings.
        max_upsample: the view is never enlarged more than this to reach a level's GSD.
        max_off_nadir_deg: every image corner ray must be within this angle of nadir.
        min_texture_std: NO_TEXTURE below this grey-level std of the blurred view.
        texture_blur_px: Gaussian sigma [px at the level] of that texture test.
        min_view_keypoints: NO_TEXTURE below this many view SIFT keypoints.
        max_view_pixels: the heading-up view is warped at a coarser GSD than the level's
            when it would exceed this many pixels (bounds the SIFT cost).
        view_max_features: strongest view features kept.
        map_max_features: strongest map features kept per candidate box.
        ratio: Lowe ratio.
        ransac_threshold_px: MAGSAC threshold [map px].
        ransac_max_iters, ransac_confidence: MAGSAC limits.
        n_refine: candidates refined at most (best first).
        guide_radius_m: a view feature only matches map features within this distance [m]
            of where the retrieved window puts it (guided matching; bounds the retrieval
            error tolerated).
        min_inliers: fewer homography inliers -> NO_MATCH.
        max_scale_error: accepted |local scale - 1|.
        max_rotation_deg: accepted |local rotation|.
        max_anisotropy: accepted ratio of the local Jacobian's singular values.
        concentration_threshold: tau_d of the distribution-concentration confidence.
        concentration_m: M, the number of sub-optimal peaks (the strongest other ones)
            averaged by that confidence.
        scale_ratio_threshold: tau_s of the pixel-scale similarity (0.8 in the paper).
        inlier_threshold: n_th of the inlier confidence.
        min_confidence: fixes with a lower combined confidence are rejected.
        sigma_floor_m: smallest sigma of a perfect fix [m].
        fit_sigma_factor: k_fit in the sigma formula.
        attitude_sigma_rad: attitude error assumed for the ground-offset term [rad].
        rotation_sigma_floor_deg: smallest sigma of a perfect fix's heading [deg].
    """

    descriptor: DescriptorKind = DescriptorKind.HOG
    matcher: MatcherKind = MatcherKind.SIFT
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    max_upsample: float = 1.25
    max_off_nadir_deg: float = 60.0
    min_texture_std: float = 3.0
    texture_blur_px: float = 3.0
    min_view_keypoints: int = 25
    max_view_pixels: int = 200_000
    view_max_features: int = 1000
    map_max_features: int = 4000
    ratio: float = 0.8
    ransac_threshold_px: float = 3.0
    ransac_max_iters: int = 2000
    ransac_confidence: float = 0.999
    n_refine: int = 3
    guide_radius_m: float = 25.0
    min_inliers: int = 10
    max_scale_error: float = 0.15
    max_rotation_deg: float = 8.0
    max_anisotropy: float = 1.2
    concentration_threshold: float = 0.1
    concentration_m: int = 4
    scale_ratio_threshold: float = 0.8
    inlier_threshold: int = 60
    min_confidence: float = 0.05
    sigma_floor_m: float = 0.5
    fit_sigma_factor: float = 2.0
    attitude_sigma_rad: float = 0.005
    rotation_sigma_floor_deg: float = 0.2


@dataclass(frozen=True)
class AbsoluteFix:
    """A Layer-1 position fix of the camera centre (horizontal, world ENU).

    Attributes:
        t: capture time [s].
        p_en: (2,) camera (east, north) [m].
        cov_en: (2, 2) covariance [m^2].
        sigma_m: per-axis standard deviation [m].
        confidence: combined confidence C = C_d * C_s * C_n in (0, 1].
        c_concentration, c_scale, c_inliers: the factors C_d, C_s, C_n.
        gsd_ratio: UAV GSD / satellite GSD.
        n_matches, n_inliers: ratio-test matches and homography inliers.
        rms_px: inlier residual [map px].
        scale, rotation_deg, anisotropy: local homography geometry at the view centre.
        level: pyramid level matched.
        window_px: the chosen retrieval window ``(x0, y0, w, h)`` [px on level].
        candidate_rank: rank of the chosen window among the retrieved peaks (0 = best).
        retrieval_score: its cosine score.
        homography: (3, 3) north-up view coordinates (level px, origin at g_c) -> map px.
        matches_image_px: (N, 2) inlier positions in the input image [px] (distorted).
        matches_map_px: (N, 2) the matching map positions [px on ``level``].
        rotation_sigma_deg: standard deviation of ``rotation_deg`` [deg] (same confidence
            scaling as ``sigma_m``). ``rotation_deg`` is the heading error of the attitude
            the view was ortho-normalised with: the camera's true heading (counter-clockwise
            from east, world ENU) is the assumed one *minus* ``rotation_deg``.
    """

    t: float
    p_en: np.ndarray
    cov_en: np.ndarray
    sigma_m: float
    confidence: float
    c_concentration: float
    c_scale: float
    c_inliers: float
    gsd_ratio: float
    n_matches: int
    n_inliers: int
    rms_px: float
    scale: float
    rotation_deg: float
    anisotropy: float
    level: int
    window_px: tuple[int, int, int, int]
    candidate_rank: int
    retrieval_score: float
    homography: np.ndarray
    matches_image_px: np.ndarray
    matches_map_px: np.ndarray
    rotation_sigma_deg: float = float("nan")

    def to_position_fix(self, up: float, var_up: float, *, arrival: float | None = None,
                        lever_arm_body: np.ndarray | None = None,
                        robust: bool = False) -> PositionFix:
        """A 3-D :class:`~vgnav.estimation.measurements.PositionFix` for the estimator.

        Layer 1 measures only E and N; give the vertical as a loose value (e.g. the
        current estimate with a large ``var_up``). The fix is of the camera centre: pass
        ``lever_arm_body = body_T_cam[:3, 3]``.
        """
        cov = np.zeros((3, 3))
        cov[:2, :2] = self.cov_en
        cov[2, 2] = float(var_up)
        return PositionFix(self.t, np.array([self.p_en[0], self.p_en[1], float(up)]), cov,
                           arrival=arrival, lever_arm_body=lever_arm_body, robust=robust)


@dataclass(frozen=True)
class AbsoluteFixResult:
    """Outcome of one Layer-1 query: a ``fix`` or a ``reason`` (never both).

    Attributes:
        t: capture time [s].
        fix: the accepted fix, or None.
        reason: why there is no fix, or None.
        detail: one line for logs.
        candidates: the retrieved peaks (for display).
        rejected: the best refined fix that failed the confidence test (for display).
        timings: seconds spent in ``prepare``, ``retrieval``, ``refinement``, ``total``.
    """

    t: float
    fix: AbsoluteFix | None
    reason: FixReason | None
    detail: str = ""
    candidates: tuple[Candidate, ...] = ()
    rejected: AbsoluteFix | None = None
    timings: dict = field(default_factory=dict)
