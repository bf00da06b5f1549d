"""Layer 1 coarse step: retrieve candidate map windows around the prior by a global descriptor.

The map side never recomputes pixels: a window's descriptor comes from the pyramid's
orientation-histogram summed-area tables (:class:`vgnav.maps.pyramid.MapLevel`), so a
HOG-like descriptor of any window costs O(cells) whatever the footprint size, and all
windows of a search grid are described with a few array slices.

Descriptors are pluggable (:class:`GlobalDescriptor`); the default
:class:`HogDescriptor` splits a window into ``cells`` x ``cells`` cells of unsigned
gradient-orientation histograms, normalises each cell (contrast invariance against a
map of another season/time), concatenates, centres and L2-normalises; similarity is the
cosine (dot product), in [-1, 1].

Search region (``RetrievalConfig``): window centres ``c = prior + offset`` with
``d^T P^-1 d <= k^2`` (the prior's k-sigma ellipse) or ``|d| <= min_radius_m``, capped at
``|d| <= max_radius_m``; the grid step grows so that at most ``max_windows`` windows are
scored. Windows with less than ``min_valid_fraction`` of map coverage are skipped. The
result keeps the non-maximum-suppressed peaks (``n_peaks``: the best and the sub-optimal
ones the distribution-concentration confidence needs), best first.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from vgnav.maps.pyramid import MapLevel, MapPyramid, PyramidConfig, orientation_blocks, summed_area

__all__ = ["GlobalDescriptor", "HogDescriptor", "DescriptorKind", "make_descriptor",
           "Footprint", "RetrievalConfig", "Candidate", "RetrievalResult", "retrieve"]


@runtime_checkable
class GlobalDescriptor(Protocol):
    """A global image descriptor usable for map-window retrieval.

    Implementations return L2-normalised rows so that a dot product is the cosine.
    Window geometry is in blocks of the level's ``stride`` pixels.
    """

    name: str

    def describe_windows(self, level: MapLevel, bx: np.ndarray, by: np.ndarray,
                         bw: int, bh: int) -> np.ndarray:
        """Descriptors of the map windows with top-left blocks ``(bx[j], by[i])``.

        Args:
            level: the map level.
            bx: (nx,) int block columns; by: (ny,) int block rows.
            bw, bh: window size [blocks].

        Returns:
            (ny, nx, D) float32, rows L2-normalised.
        """
        ...

    def describe_view(self, gray: np.ndarray, valid: np.ndarray | None,
                      config: PyramidConfig) -> np.ndarray:
        """(D,) descriptor of a north-up view image at the level's GSD (the whole image
        is the window; its size is ``(bh * stride, bw * stride)``)."""
        ...


class DescriptorKind(enum.Enum):
    """Global descriptor choice (XFeat/DINO-style learned descriptors plug in here too)."""

    HOG = "hog"


@dataclass(frozen=True)
class HogDescriptor:
    """HOG-like descriptor from orientation-histogram cells.

    Attributes:
        cells: the window is split into ``cells`` x ``cells`` cells (window sizes should be
            multiples of ``cells`` blocks).
        cell_eps: cell-normalisation floor as a share of the window's mean cell norm
            (keeps near-empty cells from being blown up to unit norm).
        clip: HOG-style clipping of normalised cell entries.
    """

    cells: int = 4
    cell_eps: float = 0.3
    clip: float = 0.5
    name: str = "hog"

    def _normalise(self, cells: np.ndarray) -> np.ndarray:
        """(..., C, B) cell histograms -> (..., C*B) centred, L2-normalised descriptors."""
        norm = np.sqrt((cells * cells).sum(-1, keepdims=True))
        floor = self.cell_eps * norm.mean(-2, keepdims=True) + 1e-9
        h = np.minimum(cells / np.maximum(norm, floor), self.clip)
        d = h.reshape(h.shape[:-2] + (-1,))
        d = d - d.mean(-1, keepdims=True)
        n = np.sqrt((d * d).sum(-1, keepdims=True))
        return (d / np.maximum(n, 1e-12)).astype(np.float32)

    def _cells_from_sat(self, sat: np.ndarray, bx: np.ndarray, by: np.ndarray, bw: int,
                        bh: int) -> np.ndarray:
        g = self.cells
        xs = [bx + (m * bw) // g for m in range(g + 1)]
        ys = [by + (m * bh) // g for m in range(g + 1)]
        # corner values T[my][mx]: (ny, nx, B)
        t = [[sat[np.ix_(y, x)] for x in xs] for y in ys]
        out = np.empty((len(by), len(bx), g * g, sat.shape[-1]), np.float64)
        for j in range(g):
            for i in range(g):
                out[:, :, j * g + i] = t[j + 1][i + 1] - t[j][i + 1] - t[j + 1][i] + t[j][i]
        return np.maximum(out, 0.0)  # round-off of the summed-area differences

    def describe_windows(self, level: MapLevel, bx: np.ndarray, by: np.ndarray,
                         bw: int, bh: int) -> np.ndarray:
        bx = np.asarray(bx, np.int64)
        by = np.asarray(by, np.int64)
        return self._normalise(self._cells_from_sat(level.hist_sat, bx, by, bw, bh))

    def describe_view(self, gray: np.ndarray, valid: np.ndarray | None,
                      config: PyramidConfig) -> np.ndarray:
        s = config.hist_stride
        bh, bw = gray.shape[0] // s, gray.shape[1] // s
        sat = summed_area(orientation_blocks(gray, valid, config))
        cells = self._cells_from_sat(sat, np.array([0]), np.array([0]), bw, bh)
        return self._normalise(cells)[0, 0]


def make_descriptor(kind: DescriptorKind = DescriptorKind.HOG) -> GlobalDescriptor:
    """The descriptor for ``kind`` with default settings."""
    if kind is DescriptorKind.HOG:
        return HogDescriptor()
    raise ValueError(f"unsupported descriptor {kind!r}")  # pragma: no cover


@dataclass(frozen=True)
class Footprint:
    """The view's retrieval window on a pyramid level.

    Attributes:
        level: pyramid level index.
        width_blocks, height_blocks: window size [blocks of the level's stride].
        center_offset_en: window centre minus camera position, (east, north) [m] (the
            image-centre ray's ground point is off nadir when the camera is tilted).
    """

    level: int
    width_blocks: int
    height_blocks: int
    center_offset_en: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class RetrievalConfig:
    """Search-region and peak settings.

    Attributes:
        k_sigma: search the prior's k-sigma ellipse.
        min_radius_m: always search at least this radius [m] (a tight prior may be wrong).
        max_radius_m: never search beyond this radius [m] (bounded cost).
        max_windows: the grid step grows until at most this many windows are scored.
        step_cell_fraction: nominal grid step as a share of one cell.
        min_valid_fraction: windows with less map coverage are skipped.
        nms_fraction: peaks closer than this share of the window size are suppressed.
        n_peaks: peaks kept (the best and ``n_peaks - 1`` sub-optimal ones).
    """

    k_sigma: float = 3.0
    min_radius_m: float = 15.0
    max_radius_m: float = 300.0
    max_windows: int = 6000
    step_cell_fraction: float = 0.25
    min_valid_fraction: float = 0.97
    nms_fraction: float = 0.25
    n_peaks: int = 8


@dataclass(frozen=True)
class Candidate:
    """One retrieved window (a score peak).

    Attributes:
        level: pyramid level.
        window_px: ``(x0, y0, width, height)`` [px] on that level (outer edges).
        center_en: window centre (east, north) [m].
        camera_en: implied camera position = centre - footprint offset [m].
        score: cosine similarity with the view descriptor, in [-1, 1].
    """

    level: int
    window_px: tuple[int, int, int, int]
    center_en: tuple[float, float]
    camera_en: tuple[float, float]
    score: float


@dataclass(frozen=True)
class RetrievalResult:
    """Peaks best first, and how many windows were scored (0: region outside the map)."""

    candidates: tuple[Candidate, ...]
    n_windows: int


def _region_grid(level: MapLevel, center: np.ndarray, radius: float, bw: int, bh: int,
                 step: int) -> tuple[np.ndarray, np.ndarray]:
    """Block positions (bx, by) of windows whose centres lie within ``radius`` of ``center``."""
    s, gsd = level.stride, level.gsd
    hs, ws = level.hist_sat.shape[0] - 1, level.hist_sat.shape[1] - 1
    cx = (center[0] - level.east0) / (s * gsd) - bw / 2.0   # block column of the window's left
    cy = (level.north0 - center[1]) / (s * gsd) - bh / 2.0
    r = radius / (s * gsd)
    x_lo, x_hi = max(0, math.ceil(cx - r)), min(ws - bw, math.floor(cx + r))
    y_lo, y_hi = max(0, math.ceil(cy - r)), min(hs - bh, math.floor(cy + r))
    if x_hi < x_lo or y_hi < y_lo:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # anchor the grid on the prior's own position so the prior window is always scored
    x0 = int(round(cx)) - ((int(round(cx)) - x_lo) // step) * step
    y0 = int(round(cy)) - ((int(round(cy)) - y_lo) // step) * step
    return np.arange(x0, x_hi + 1, step, dtype=np.int64), np.arange(y0, y_hi + 1, step,
                                                                      dtype=np.int64)


def retrieve(pyramid: MapPyramid, view_descriptor: np.ndarray, prior_en: np.ndarray,
             prior_cov: np.ndarray, footprint: Footprint, *,
             descriptor: GlobalDescriptor | None = None,
             config: RetrievalConfig | None = None) -> RetrievalResult:
    """Rank map windows around the prior by cosine similarity to the view.

    Args:
        pyramid: the map.
        view_descriptor: (D,) descriptor of the north-up, GSD-normalised view.
        prior_en: (2,) prior camera position (east, north) [m].
        prior_cov: (2, 2) prior covariance [m^2] (finite, positive definite).
        footprint: window level, size and centre offset.
        descriptor: the descriptor used for the view (default :class:`HogDescriptor`).
        config: search settings.

    Returns:
        The peaks (best first); empty when no covered window lies in the search region.
    """
    cfg = config or RetrievalConfig()
    desc = descriptor or HogDescriptor()
    level = pyramid.levels[footprint.level]
    bw, bh = int(footprint.width_blocks), int(footprint.height_blocks)
    prior = np.asarray(prior_en, float).reshape(2)
    cov = np.asarray(prior_cov, float).reshape(2, 2)
    center = prior + np.asarray(footprint.center_offset_en, float)
    sig_max = math.sqrt(max(float(np.linalg.eigvalsh(cov).max()), 0.0))
    radius = float(np.clip(cfg.k_sigma * sig_max, cfg.min_radius_m, cfg.max_radius_m))
    block_m = level.stride * level.gsd
    cells = getattr(desc, "cells", 4)
    step = max(1, int(round(cfg.step_cell_fraction * min(bw, bh) / cells)))
    while (2 * radius / (step * block_m) + 1) ** 2 > cfg.max_windows:
        step += 1
    bx, by = _region_grid(level, center, radius, bw, bh, step)
    if bx.size == 0 or by.size == 0:
        return RetrievalResult((), 0)
    # window centres relative to the search centre, and the allowed region
    ce = level.east0 + (bx + bw / 2.0) * block_m - center[0]
    cn = level.north0 - (by + bh / 2.0) * block_m - center[1]
    de, dn = np.meshgrid(ce, cn)
    d2 = de * de + dn * dn
    inv = np.linalg.inv(cov)
    maha = inv[0, 0] * de * de + 2 * inv[0, 1] * de * dn + inv[1, 1] * dn * dn
    allowed = ((maha <= cfg.k_sigma ** 2) | (d2 <= cfg.min_radius_m ** 2)) & (
        d2 <= cfg.max_radius_m ** 2)
    allowed &= level.valid_fraction(bx[None, :], by[:, None], bw, bh) >= cfg.min_valid_fraction
    n_windows = int(allowed.sum())
    if n_windows == 0:
        return RetrievalResult((), 0)
    d = desc.describe_windows(level, bx, by, bw, bh)
    scores = (d @ np.asarray(view_descriptor, np.float32)).astype(np.float32)
    scores[~allowed] = -np.inf
    # local maxima (3x3 on the grid), then greedy NMS by distance
    finite = np.where(allowed, scores, np.float32(-3.0))
    peaks = allowed & (finite >= cv2.dilate(finite, np.ones((3, 3), np.uint8)))
    iy, ix = np.nonzero(peaks)
    order = np.argsort(-scores[iy, ix], kind="stable")
    iy, ix = iy[order], ix[order]
    nms_m = cfg.nms_fraction * min(bw, bh) * block_m
    kept: list[tuple[int, int]] = []
    for y, x in zip(iy.tolist(), ix.tolist()):
        if all((ce[x] - ce[kx]) ** 2 + (cn[y] - cn[ky]) ** 2 >= nms_m ** 2 for ky, kx in kept):
            kept.append((y, x))
            if len(kept) >= cfg.n_peaks:
                break
    s = level.stride
    out = []
    for y, x in kept:
        c_en = (float(ce[x] + center[0]), float(cn[y] + center[1]))
        out.append(Candidate(footprint.level, (int(bx[x] * s), int(by[y] * s), bw * s, bh * s),
                             c_en, (c_en[0] - footprint.center_offset_en[0],
                                    c_en[1] - footprint.center_offset_en[1]),
                             float(scores[y, x])))
    return RetrievalResult(tuple(out), n_windows)
