"""Local feature matchers of SatLoc Layer 1 (pluggable: SIFT by default; XFeat would plug in here).

A :class:`LocalMatcher` extracts view features and matches them to a map level's
precomputed features, optionally guided by where the retrieved window predicts them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from vgnav.maps.pyramid import MapLevel, PyramidConfig, sift_features

__all__ = ["LocalFeatures", "LocalMatcher", "MatcherKind", "SiftMatcher"]


class MatcherKind(enum.Enum):
    """Local-feature matcher (XFeat would be another member, as an optional extra)."""

    SIFT = "sift"


@dataclass(frozen=True)
class LocalFeatures:
    """Keypoints ``xy`` (N, 2) [px], descriptors (N, D) and a strength ``response`` (N,)."""

    xy: np.ndarray
    desc: np.ndarray
    response: np.ndarray

    def __len__(self) -> int:
        return int(self.xy.shape[0])


@runtime_checkable
class LocalMatcher(Protocol):
    """Detects view features, serves map features, and matches them."""

    name: str

    def view_features(self, gray: np.ndarray, mask: np.ndarray, max_features: int
                      ) -> LocalFeatures:
        """Features of the ortho-normalised view (uint8 gray, mask of valid pixels)."""
        ...

    def map_features(self, level: MapLevel, box: tuple[float, float, float, float],
                     max_features: int) -> LocalFeatures:
        """Map features inside ``box = (x0, y0, x1, y1)`` [px] of ``level`` (strongest first)."""
        ...

    def match(self, view: LocalFeatures, mapf: LocalFeatures, predicted_xy: np.ndarray,
              radius_px: float) -> tuple[np.ndarray, np.ndarray]:
        """Putative correspondences ``(view indices, map indices)``.

        ``predicted_xy`` (N, 2) is where each view feature should lie on the map (from the
        retrieved window); only map features within ``radius_px`` of it may match it.
        """
        ...


@dataclass(frozen=True)
class SiftMatcher:
    """SIFT (CLAHE) + brute-force L2 kNN + Lowe ratio test + one-to-one filtering.

    The map side uses the pyramid's precomputed SIFT (same CLAHE/SIFT settings).
    """

    config: PyramidConfig = field(default_factory=PyramidConfig)
    ratio: float = 0.8
    name: str = "sift"

    def view_features(self, gray: np.ndarray, mask: np.ndarray, max_features: int
                      ) -> LocalFeatures:
        xy, _, _, resp, desc = sift_features(gray, mask, self.config, max_features)
        return LocalFeatures(xy, desc, resp)

    def map_features(self, level: MapLevel, box: tuple[float, float, float, float],
                     max_features: int) -> LocalFeatures:
        ids = level.keypoints_in_box(*box)
        if max_features and ids.size > max_features:
            ids = ids[np.argsort(-level.kp_response[ids], kind="stable")[:max_features]]
        return LocalFeatures(level.kp_xy[ids], level.kp_desc[ids], level.kp_response[ids])

    def match(self, view: LocalFeatures, mapf: LocalFeatures, predicted_xy: np.ndarray,
              radius_px: float) -> tuple[np.ndarray, np.ndarray]:
        empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
        if len(view) < 2 or len(mapf) < 2:
            return empty
        a = view.desc.astype(np.float32)
        b = mapf.desc.astype(np.float32)
        a2, b2 = (a * a).sum(1), (b * b).sum(1)
        mx, my = mapf.xy[:, 0], mapf.xy[:, 1]
        r = float(radius_px)
        # Guided matching by spatial tiles of the predicted positions: each tile of view
        # features is compared with the map features near it only.
        tile = max(2.0 * r, 16.0)
        key = np.floor(predicted_xy / tile).astype(np.int64)
        order = np.lexsort((key[:, 0], key[:, 1]))
        ks = key[order]
        starts = np.flatnonzero(np.r_[True, np.any(ks[1:] != ks[:-1], axis=1)])
        ends = np.r_[starts[1:], len(order)]
        q_all, t_all, d_all = [], [], []
        for s0, s1 in zip(starts, ends):
            qi = order[s0:s1]
            p = predicted_xy[qi]
            lo, hi = p.min(0) - r, p.max(0) + r
            ti = np.flatnonzero((mx >= lo[0]) & (mx <= hi[0]) & (my >= lo[1]) & (my <= hi[1]))
            if ti.size == 0:
                continue
            d2 = a2[qi, None] + b2[None, ti] - 2.0 * (a[qi] @ b[ti].T)
            dx = p[:, 0:1] - mx[None, ti]
            dy = p[:, 1:2] - my[None, ti]
            d2[dx * dx + dy * dy > r * r] = np.inf
            best = np.argmin(d2, axis=1)
            rows = np.arange(len(qi))
            d1 = d2[rows, best].copy()
            d2[rows, best] = np.inf
            dn = d2.min(axis=1)
            ok = np.isfinite(d1) & (d1 < (self.ratio ** 2) * dn)  # squared ratio test
            q_all.append(qi[ok])
            t_all.append(ti[best[ok]])
            d_all.append(d1[ok])
        if not q_all:
            return empty
        q_a, t_a, d_a = np.concatenate(q_all), np.concatenate(t_all), np.concatenate(d_all)
        if q_a.size == 0:
            return empty
        srt = np.argsort(d_a, kind="stable")  # keep the best view match per map feature
        _, first = np.unique(t_a[srt], return_index=True)
        keep = np.sort(srt[first])
        return q_a[keep], t_a[keep]
