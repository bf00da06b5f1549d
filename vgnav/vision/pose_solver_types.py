"""The vocabulary of the landmark pose solver: its enums, :class:`SolverConfig` and its two results.

Moved out of :mod:`vgnav.vision.pose_solvers` (which solves and re-exports every name
here): :class:`PoseSolver` (the candidate algorithm), :class:`RobustMode` (the
gross-mismatch search), :class:`RejectReason`, the settings :class:`SolverConfig`
(validated on construction), and the outcomes of
:func:`~vgnav.vision.pose_solvers.solve_landmark_pose`: :class:`PoseSolution`
(``world_T_cam`` with a 6x6 covariance in the GTSAM Pose3 tangent order
[rot (rad), trans (m)], camera frame) or :class:`PoseRejection` (the failed check and
its numbers).

Frames: world ENU [m], camera OpenCV (x right, y down, z forward); pixels [px].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from vgnav.vision.coposit import CopositOptions

__all__ = ["PoseRejection", "PoseSolution", "PoseSolver", "RejectReason", "RobustMode", "SolverConfig"]


class PoseSolver(Enum):
    """Which algorithm produces the pose candidates."""

    COPOSIT = "coposit"    #: vgnav.vision.coposit (both branches)
    IPPE = "ippe"          #: cv2.SOLVEPNP_IPPE (planar, both solutions)
    SQPNP = "sqpnp"        #: cv2.SOLVEPNP_SQPNP (one solution)
    PYCOLMAP = "pycolmap"  #: pycolmap.estimate_absolute_pose (LO-RANSAC P3P, one solution)


class RobustMode(Enum):
    """How a gross mismatch among >= 6 points is found."""

    NONE = "none"                    #: no outlier search (residual gates only)
    LEAVE_ONE_OUT = "leave_one_out"  #: re-solve without each point in turn when a residual is large
    RANSAC = "ransac"                #: cv2.solvePnPRansac picks the inliers, then the solver runs on them


class RejectReason(Enum):
    """Why no pose measurement was made."""

    TOO_FEW = "too_few"
    DEGENERATE = "degenerate"
    NO_CONVERGENCE = "no_convergence"
    GRAVITY = "gravity"
    RESIDUAL = "residual"


@dataclass(frozen=True)
class SolverConfig:
    """Settings of :func:`solve_landmark_pose`.

    Attributes:
        solver: algorithm producing the candidates.
        pixel_sigma: standard deviation of each pixel coordinate [px] (covariance, gates).
        min_points: fewest matches to attempt a solve (at least 4).
        min_conditioning: smallest second/first singular value ratio of the centred
            landmark positions (below: ``DEGENERATE``).
        max_rms_px: largest accepted RMS reprojection error [px] (2-D distances).
        outlier_nsigma: a reprojection error above ``outlier_nsigma * pixel_sigma``
            [px, 2-D distance] marks a gross mismatch.
        robust: outlier handling for >= ``robust_min_points`` matches.
        robust_min_points: fewest matches for the outlier search (one point left out
            must still over-determine the pose).
        refine: one Levenberg-Marquardt refinement (cv2.solvePnPRefineLM, distorted
            pixels) of every candidate; makes every solver maximum-likelihood.
        gravity_max_angle_deg: largest angle between a candidate's camera-frame down
            and ``down_cam`` [deg].
        max_out_of_plane: planar solvers (COPOSIT, IPPE): largest RMS distance of the
            landmarks from their plane relative to their spread (else ``DEGENERATE``).
        coposit: COPOSIT iteration settings.
        ransac_iterations: cv2.solvePnPRansac / pycolmap trial cap.
        ransac_confidence: RANSAC confidence.
        pycolmap_seed: pycolmap's RANSAC seed (fixed: repeatable results).
    """

    solver: PoseSolver = PoseSolver.COPOSIT
    pixel_sigma: float = 1.5
    min_points: int = 4
    min_conditioning: float = 0.05
    max_rms_px: float = 5.0
    outlier_nsigma: float = 5.0
    robust: RobustMode = RobustMode.LEAVE_ONE_OUT
    robust_min_points: int = 6
    refine: bool = True
    gravity_max_angle_deg: float = 20.0
    max_out_of_plane: float = 1e-2
    coposit: CopositOptions = field(default_factory=CopositOptions)
    ransac_iterations: int = 200
    ransac_confidence: float = 0.999
    pycolmap_seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.solver, PoseSolver):
            raise ValueError(f"solver must be a PoseSolver, got {self.solver!r}")
        if not isinstance(self.robust, RobustMode):
            raise ValueError(f"robust must be a RobustMode, got {self.robust!r}")
        for name in ("pixel_sigma", "max_rms_px", "outlier_nsigma", "gravity_max_angle_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"SolverConfig.{name} must be a positive number, got {v!r}")
        if not 0 <= self.min_conditioning < 1:
            raise ValueError(f"SolverConfig.min_conditioning must be in [0, 1), "
                             f"got {self.min_conditioning!r}")
        if self.min_points < 4:
            raise ValueError(f"SolverConfig.min_points must be >= 4, got {self.min_points!r}")
        if self.robust_min_points < 5:
            raise ValueError(f"SolverConfig.robust_min_points must be >= 5, got {self.robust_min_points!r}")

    @property
    def outlier_px(self) -> float:
        """Gross-mismatch threshold [px]."""
        return self.outlier_nsigma * self.pixel_sigma


@dataclass(frozen=True)
class PoseSolution:
    """A landmark pose measurement of the camera.

    Attributes:
        world_T_cam: (4, 4) camera pose in the world (camera OpenCV axes).
        cov: (6, 6) covariance of ``xi`` in ``world_T_cam * Exp(xi)``, GTSAM Pose3
            tangent order [rot (rad), trans (m)], camera frame.
        rms_px: RMS reprojection error of the inliers [px] (2-D distances).
        inliers: (N,) bool, the matches used (False: flagged as a gross mismatch).
        solver: the algorithm that produced the pose.
        n_points: number of inliers.
        gravity_angle_deg: angle between the pose's camera-frame down and
            ``down_cam`` [deg] (None when no ``down_cam`` was given).
    """

    world_T_cam: np.ndarray
    cov: np.ndarray
    rms_px: float
    inliers: np.ndarray
    solver: PoseSolver
    n_points: int
    gravity_angle_deg: float | None = None


@dataclass(frozen=True)
class PoseRejection:
    """No pose measurement, and why.

    Attributes:
        reason: the failed check.
        detail: human-readable numbers behind it.
    """

    reason: RejectReason
    detail: str
