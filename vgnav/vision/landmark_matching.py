"""Pure matching functions of the landmark front-end: resolvability, gated assignment, image shifts.

* :func:`resolved_mask` — which predicted landmarks are far enough apart to be
  detected one by one (at long range neighbouring cones merge into one blob);
* :func:`match_gated` — optimal one-to-one assignment within the radial gate Δp_r;
* :func:`consensus_shift` — the image shift most predictions agree on;
* :func:`shift_hypotheses` — the few best-supported distinct shifts, for
  hypothesise-and-verify matching when the prediction is off by more than half the
  spacing of a repeated pattern (a row of equally spaced cones), where the nearest
  detection of every landmark is its neighbour's;
* :func:`support` — how many landmarks a solved pose reprojects onto a detection.

All pixels are distorted image pixels, OpenCV convention; distances in pixels.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["resolved_mask", "match_gated", "consensus_shift", "shift_hypotheses", "support", "shift_tolerance"]


def resolved_mask(uv: np.ndarray, depth: np.ndarray, focal_px: float, blob_size_m: float,
                  min_separation: float, min_blob_px: float) -> np.ndarray:
    """(V,) True for the predicted landmarks far enough from every other one to be detected alone.

    Two landmarks are unresolved when their predicted pixels are closer than
    ``min_separation`` times the larger of their blob diameters: ``blob_size_m`` at
    the predicted camera depth ``depth`` [m] with ``focal_px`` [px], at least
    ``min_blob_px`` [px]. ``min_separation <= 0`` resolves everything.
    """
    uv = np.asarray(uv, float).reshape(-1, 2)
    n = uv.shape[0]
    if n < 2 or min_separation <= 0:
        return np.ones(n, bool)
    d_px = np.maximum(blob_size_m * focal_px / np.maximum(np.asarray(depth, float), 1e-9), min_blob_px)
    sep = np.linalg.norm(uv[:, None, :] - uv[None, :, :], axis=2)
    np.fill_diagonal(sep, np.inf)
    need = min_separation * np.maximum(d_px[:, None], d_px[None, :])
    return ~np.any(sep < need, axis=1)


def match_gated(pred_uv: np.ndarray, det_uv: np.ndarray, gate_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Optimal one-to-one assignment of predictions to detections within a radial gate.

    Pairs farther apart than ``gate_px`` are excluded; among the rest the assignment
    has the most pairs and, among those, the smallest summed pixel distance.

    Args:
        pred_uv: (N, 2) predicted pixels. det_uv: (M, 2) detected pixels.
        gate_px: radial gate Δp_r [px].

    Returns:
        (rows into pred_uv, rows into det_uv) of the matched pairs, sorted by prediction.
    """
    P = np.asarray(pred_uv, float).reshape(-1, 2)
    D = np.asarray(det_uv, float).reshape(-1, 2)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    if P.shape[0] == 0 or D.shape[0] == 0:
        return empty
    dist = np.linalg.norm(P[:, None, :] - D[None, :, :], axis=2)
    ok = dist <= gate_px
    rows, cols = np.flatnonzero(ok.any(axis=1)), np.flatnonzero(ok.any(axis=0))
    if rows.size == 0:
        return empty
    sub, sub_ok = dist[np.ix_(rows, cols)], ok[np.ix_(rows, cols)]
    # One excluded pair costs more than any full set of admissible ones: cardinality first.
    big = (min(sub.shape) + 1) * (gate_px + 1.0)
    r, c = linear_sum_assignment(np.where(sub_ok, sub, big))
    keep = sub_ok[r, c]
    return rows[r[keep]].astype(np.int64), cols[c[keep]].astype(np.int64)


def consensus_shift(pred_uv: np.ndarray, det_uv: np.ndarray, gate_px: float,
                    tol_px: float) -> tuple[np.ndarray, int]:
    """Image shift most predictions agree on: (shift (2,) [px], number of landmarks supporting it).

    Every prediction-detection pair within ``gate_px`` proposes its displacement; a
    proposal is supported by each prediction that has a detection within ``tol_px``
    of itself shifted by it. The best-supported proposal (ties: smallest summed
    residual) is refined to the mean displacement of its supporting pairs.
    """
    best = shift_hypotheses(pred_uv, det_uv, gate_px, tol_px, k=1, min_support=1)
    return best[0] if best else (np.zeros(2), 0)


def _shift_support(P: np.ndarray, D: np.ndarray, gate_px: float, tol_px: float):
    """Every in-gate displacement proposal, and per proposal and landmark the best residual: (props (H, 2), res (H, N))."""
    disp = D[None, :, :] - P[:, None, :]                       # (N, M, 2)
    ok = np.linalg.norm(disp, axis=2) <= gate_px
    props = disp[ok]
    res = np.full((props.shape[0], P.shape[0]), np.inf)
    for i in range(P.shape[0]):
        cand = disp[i][ok[i]]
        if cand.shape[0]:
            res[:, i] = np.min(np.linalg.norm(cand[None, :, :] - props[:, None, :], axis=2), axis=1)
    return props, res, disp, ok


def shift_hypotheses(pred_uv: np.ndarray, det_uv: np.ndarray, gate_px: float, tol_px: float,
                     k: int, min_support: int = 3) -> list[tuple[np.ndarray, int]]:
    """Up to ``k`` distinct image shifts, best supported first: [(shift (2,) [px], support), ...].

    Like :func:`consensus_shift`, each in-gate (prediction, detection) displacement is a
    proposal supported by every prediction with a detection within ``tol_px`` of itself
    shifted by it; the best proposal (most support, then smallest summed residual) is
    refined to the mean displacement of its supporting pairs, proposals within
    ``2 * tol_px`` of it are removed, and the next is taken. Shifts with fewer than
    ``min_support`` supporting landmarks are not returned.
    """
    P = np.asarray(pred_uv, float).reshape(-1, 2)
    D = np.asarray(det_uv, float).reshape(-1, 2)
    if P.shape[0] == 0 or D.shape[0] == 0 or k <= 0:
        return []
    props, res, disp, ok = _shift_support(P, D, gate_px, tol_px)
    sup = res <= tol_px
    n = sup.sum(axis=1)
    cost = np.where(sup, res, 0.0).sum(axis=1)
    alive = np.ones(props.shape[0], bool)
    out: list[tuple[np.ndarray, int]] = []
    while len(out) < k and alive.any():
        order = np.lexsort((cost, -n))
        best = int(next(i for i in order if alive[i]))
        if n[best] < min_support:
            break
        chosen = [disp[i][ok[i]][np.argmin(np.linalg.norm(disp[i][ok[i]] - props[best], axis=1))]
                  for i in np.flatnonzero(sup[best])]
        shift = np.mean(chosen, axis=0)
        out.append((shift, int(n[best])))
        alive &= np.linalg.norm(props - shift, axis=1) > 2.0 * tol_px
        alive &= np.linalg.norm(props - props[best], axis=1) > 2.0 * tol_px
    return out


def shift_tolerance(pred_uv: np.ndarray, cap_px: float, floor_px: float = 1.0) -> float:
    """Tolerance about a shifted prediction [px]: 0.35 of the closest spacing of the
    predictions (so a landmark's neighbour never supports its shift), at most ``cap_px``,
    at least ``floor_px``."""
    P = np.asarray(pred_uv, float).reshape(-1, 2)
    if P.shape[0] < 2:
        return float(cap_px)
    d = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(np.clip(0.35 * d.min(), floor_px, cap_px))


def support(reproj_uv: np.ndarray, det_uv: np.ndarray, radius_px: float) -> int:
    """Landmarks whose reprojection has a detection within ``radius_px``, one detection each."""
    i, _ = match_gated(reproj_uv, det_uv, radius_px)
    return int(i.size)
