"""Aligning an estimated trajectory to ground truth before computing ATE.

Every alignment maps estimate positions to the ground-truth world frame as
``p_aligned = A @ p_est + b``:

* ``NONE``: A = I, b = 0.
* ``SE3``: A = R (rotation), Umeyama without scale.
* ``SIM3``: A = s R, Umeyama with scale.
* ``AFFINE``: A any 3x3 matrix, least squares (VAL paper's scaling of unscaled
  monocular SLAM, ``P_scaled = A P_unscaled + b``).
* ``AFFINE_AXIS``: A diagonal (one scale and offset per axis), least squares.

All fits minimise ``sum_i ||gt_i - (A est_i + b)||^2`` over the matched samples.
See docs/evaluation.md for the formulas.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from vgnav.errors import VgnavError

# Relative spread below which a point set counts as a single point.
_DEGENERATE_REL = 1e-12


class Alignment(enum.Enum):
    """How the estimate is aligned to ground truth before ATE is computed."""

    NONE = "none"
    SE3 = "se3"
    SIM3 = "sim3"
    AFFINE = "affine"
    AFFINE_AXIS = "affine-axis"


@dataclass(frozen=True)
class AlignmentResult:
    """A fitted alignment ``p_gt ≈ linear @ p_est + offset``.

    Attributes:
        mode: which model was fitted.
        linear: (3, 3) the matrix A (``s R`` for SE3/SIM3).
        offset: (3,) the vector b [m].
        rotation: (3, 3) the rotation used to carry estimate attitudes into the
            ground-truth frame: R for SE3/SIM3, the nearest rotation to A
            (polar factor) for the affine modes, I for NONE.
        scale: s for SIM3, 1 for NONE/SE3, and for the affine modes the cube
            root of |det A| (mean scale, informative only).
        rank: rank of the centred estimate positions (3 for a general 3-D
            path, 2 for a planar path, ...). Directions the data cannot
            determine keep the identity in the affine fits.
    """

    mode: Alignment
    linear: np.ndarray
    offset: np.ndarray
    rotation: np.ndarray
    scale: float
    rank: int

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Map (N, 3) estimate positions into the ground-truth frame."""
        return np.asarray(p, dtype=float) @ self.linear.T + self.offset

    def to_dict(self) -> dict:
        """JSON-friendly parameters (only those meaningful for ``mode``)."""
        out: dict = {"mode": self.mode.value}
        if self.mode in (Alignment.SE3, Alignment.SIM3):
            out["R"] = self.rotation.tolist()
            out["t"] = self.offset.tolist()
            if self.mode is Alignment.SIM3:
                out["s"] = float(self.scale)
        elif self.mode is Alignment.AFFINE:
            out["A"] = self.linear.tolist()
            out["b"] = self.offset.tolist()
            out["rank"] = int(self.rank)
        elif self.mode is Alignment.AFFINE_AXIS:
            out["a"] = np.diag(self.linear).tolist()
            out["b"] = self.offset.tolist()
        return out


def _as_points(name: str, x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {x.shape}")
    return x


def _centred(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                         np.ndarray, np.ndarray]:
    src = _as_points("src", src)
    dst = _as_points("dst", dst)
    if src.shape != dst.shape:
        raise ValueError(f"src and dst differ in shape: {src.shape} vs {dst.shape}")
    if src.shape[0] < 2:
        raise VgnavError(f"alignment needs at least 2 matched poses, got {src.shape[0]}")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    return src - mu_s, dst - mu_d, mu_s, mu_d


def _rank(xc: np.ndarray) -> int:
    sv = np.linalg.svd(xc, compute_uv=False)
    if sv.size == 0 or sv[0] == 0.0:
        return 0
    return int(np.sum(sv > sv[0] * 1e-9))


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity ``dst ≈ s R src + t`` (Umeyama 1991).

    Args:
        src: (N, 3) points to be moved (estimate positions) [m].
        dst: (N, 3) target points (ground-truth positions) [m].
        with_scale: fit s (Sim3); otherwise s = 1 (SE3).

    Returns:
        ``(R, t, s)``: a proper rotation (det +1), translation [m], scale.

    Raises:
        VgnavError: fewer than 2 points, or (with scale) all source points
            coincide so the scale is undefined.
    """
    xc, yc, mu_s, mu_d = _centred(src, dst)
    n = xc.shape[0]
    sigma = yc.T @ xc / n                       # cross-covariance dst x src^T
    u, d, vt = np.linalg.svd(sigma)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0                          # avoid a reflection
    r = u @ np.diag(sign) @ vt
    if with_scale:
        var_src = float(np.sum(xc * xc)) / n
        spread = float(np.max(np.abs(src))) if np.size(src) else 0.0
        if var_src <= (_DEGENERATE_REL * max(spread, 1.0)) ** 2:
            raise VgnavError("Sim3 alignment undefined: all estimate positions coincide")
        s = float(np.sum(d * sign)) / var_src
    else:
        s = 1.0
    t = mu_d - s * r @ mu_s
    return r, t, s


def nearest_rotation(a: np.ndarray) -> np.ndarray:
    """The rotation closest to ``a`` in the Frobenius norm (det +1 polar factor)."""
    u, _, vt = np.linalg.svd(np.asarray(a, dtype=float))
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    return u @ np.diag(sign) @ vt


def affine_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Least-squares affine map ``dst ≈ A src + b`` with a general 3x3 ``A``.

    Solved on centred data as ``A = I + D`` with ``D`` the minimum-norm
    least-squares solution of ``Xc D^T = Yc - Xc``; so when the estimate does
    not span 3-D (e.g. a constant-altitude flight) the undetermined part of
    ``A`` stays the identity. The fitted positions are the least-squares
    optimum in every case.

    Args:
        src: (N, 3) estimate positions. dst: (N, 3) ground-truth positions.

    Returns:
        ``(A, b, rank)``: (3, 3), (3,), and the rank of the centred ``src``.
    """
    xc, yc, mu_s, mu_d = _centred(src, dst)
    d_t, *_ = np.linalg.lstsq(xc, yc - xc, rcond=None)
    a = np.eye(3) + d_t.T
    return a, mu_d - a @ mu_s, _rank(xc)


def affine_axis_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Least-squares per-axis map ``dst_k ≈ a_k src_k + b_k`` (k = x, y, z).

    An axis along which the estimate does not vary keeps ``a_k = 1`` (the
    offset alone then fits it).

    Args:
        src: (N, 3) estimate positions. dst: (N, 3) ground-truth positions.

    Returns:
        ``(a, b, rank)``: per-axis scales (3,), offsets (3,) [m], and the number
        of axes along which ``src`` varies.
    """
    xc, yc, mu_s, mu_d = _centred(src, dst)
    sxx = np.sum(xc * xc, axis=0)
    sxy = np.sum(xc * yc, axis=0)
    spread = np.maximum(np.max(np.abs(src), axis=0), 1.0)
    ok = sxx > (_DEGENERATE_REL * spread) ** 2 * xc.shape[0]
    a = np.where(ok, sxy / np.where(ok, sxx, 1.0), 1.0)
    return a, mu_d - a * mu_s, int(np.sum(ok))


def fit_alignment(mode: Alignment, p_est: np.ndarray, p_gt: np.ndarray) -> AlignmentResult:
    """Fit the alignment ``mode`` that maps ``p_est`` onto ``p_gt``.

    Args:
        mode: the model.
        p_est: (N, 3) matched estimate positions [m].
        p_gt: (N, 3) matched ground-truth positions [m].

    Returns:
        The fitted :class:`AlignmentResult`.
    """
    if mode is Alignment.NONE:
        xc, *_ = _centred(p_est, p_gt)
        return AlignmentResult(mode, np.eye(3), np.zeros(3), np.eye(3), 1.0, _rank(xc))
    if mode in (Alignment.SE3, Alignment.SIM3):
        r, t, s = umeyama(p_est, p_gt, with_scale=mode is Alignment.SIM3)
        xc, *_ = _centred(p_est, p_gt)
        return AlignmentResult(mode, s * r, t, r, s, _rank(xc))
    if mode is Alignment.AFFINE:
        a, b, rank = affine_fit(p_est, p_gt)
    elif mode is Alignment.AFFINE_AXIS:
        a_diag, b, rank = affine_axis_fit(p_est, p_gt)
        a = np.diag(a_diag)
    else:  # pragma: no cover - exhaustive over the enum
        raise ValueError(f"unknown alignment {mode!r}")
    scale = float(abs(np.linalg.det(a)) ** (1.0 / 3.0))
    return AlignmentResult(mode, a, b, nearest_rotation(a), scale, rank)
