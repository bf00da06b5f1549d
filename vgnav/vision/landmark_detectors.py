"""Landmark detectors run in the front-end's search windows: Harris corners, DoG blobs, night blobs, Hough.

:class:`WindowDetector` holds a :class:`~vgnav.vision.landmarks_fe.LandmarkFrontendConfig`
and finds candidate landmark pixels in one merged search rectangle of a grey image
(:meth:`WindowDetector.detect`), with the blob scale of each landmark from its
predicted depth (:meth:`WindowDetector.blob_sigmas`):

* ``Detector.HARRIS`` (day): Harris corners refined by ``cv2.cornerSubPix`` plus
  point-symmetric difference-of-Gaussian blob centres, reconciled (rim points of
  round blobs dropped, corner-interior blobs dropped, near duplicates merged);
* ``Detector.BLOBS`` (night): thresholded bright components, intensity-weighted centroids;
* ``Detector.HOUGH`` (night): ``cv2.HoughCircles`` about the expected blob radius,
  centroid-refined.

The full description (thresholds, reconciliation rules, pixel-size scaling) is in
the :mod:`vgnav.vision.landmarks_fe` module docstring. All pixel coordinates are
distorted pixels of the real image, OpenCV convention (the centre of the top-left
pixel is (0, 0)); sigmas and radii in pixels; depths in metres.
"""

from __future__ import annotations

import functools
import math
from enum import Enum
from typing import TYPE_CHECKING

import cv2
import numpy as np

from vgnav.vision.camera import PinholeCamera

if TYPE_CHECKING:  # annotation only: landmarks_fe imports this module at run time
    from vgnav.vision.landmarks_fe import LandmarkFrontendConfig

__all__ = ["Detector", "WindowDetector"]

_DOG_K = 1.6                      # outer/inner sigma of the difference of Gaussians
# DoG value at the centre of a disc of radius sqrt(2) sigma, per grey level of contrast:
# G_s * disc at the centre = c (1 - exp(-r^2 / 2 s^2)).
_DOG_GAIN = math.exp(-1.0 / _DOG_K ** 2) - math.exp(-1.0)
_DISC_ROUNDNESS = 0.25           # largest 45-degree non-circularity of a round blob (discs ~0.02-0.05; a cone
                                 # on a painted line through its centre ~0.17-0.23; dash interiors more)
_RIM_MIN_SIGMA = 2.0             # round blobs this large (sigma [px]) have Harris points on their rim
_EDGE_RATIO = 10.0                # SIFT's principal-curvature ratio limit for blob extrema
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.005)


class Detector(Enum):
    """Detector run in the search windows."""

    HARRIS = "harris"   # day: Harris corners + DoG blob centres
    BLOBS = "blobs"     # night: bright blobs by threshold + connected components
    HOUGH = "hough"     # night: Hough circles


@functools.lru_cache(maxsize=16)
def _harris_unit_floor(block: int, ksize: int, k: float) -> float:
    """Largest Harris response of an ideal 90-degree corner of unit contrast (float input)."""
    img = np.zeros((40, 40), np.float32)
    img[20:, 20:] = 1.0
    return float(cv2.cornerHarris(img, block, ksize, k).max())


def _asymmetry(win: np.ndarray, p: np.ndarray, half: int) -> float:
    """Energy of (patch - patch rotated 180 deg about p) over twice the patch's variance energy.

    0 for a point-symmetric patch, about 1 for unstructured noise, ~1.3-2 at a corner.
    """
    P = cv2.getRectSubPix(win, (2 * half + 1, 2 * half + 1), (float(p[0]), float(p[1])))
    var = float(((P - P.mean()) ** 2).sum())
    return float(((P - P[::-1, ::-1]) ** 2).sum()) / (2.0 * var) if var > 0 else 1.0


def _noncircularity(win: np.ndarray, p: np.ndarray, half: int) -> float:
    """Like :func:`_asymmetry` for a 45-degree rotation inside the inscribed disc: ~0 for a round blob."""
    P = cv2.getRectSubPix(win, (2 * half + 1, 2 * half + 1), (float(p[0]), float(p[1])))
    M = cv2.getRotationMatrix2D((float(half), float(half)), 45.0, 1.0)
    Q = cv2.warpAffine(P, M, (2 * half + 1, 2 * half + 1), flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
    m = _disc_mask(half)
    var = float(((P[m] - P[m].mean()) ** 2).sum())
    return float(((P[m] - Q[m]) ** 2).sum()) / (2.0 * var) if var > 0 else 1.0


@functools.lru_cache(maxsize=64)
def _disc_mask(half: int) -> np.ndarray:
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
    return (xx * xx + yy * yy) <= (half - 0.5) ** 2


def _near_any(pts: np.ndarray, centres: np.ndarray, half: float) -> np.ndarray:
    """(N,) True where a point lies within ``half`` (Chebyshev) of one of ``centres``."""
    if pts.shape[0] == 0 or centres.shape[0] == 0:
        return np.zeros(pts.shape[0], bool)
    return np.any(np.max(np.abs(pts[:, None, :] - centres[None]), axis=2) <= half, axis=1)


def _quantise_sigma(s: np.ndarray) -> np.ndarray:
    """Round sigmas to the ladder 2^(k/2) so nearby landmarks share one DoG."""
    return 2.0 ** (np.round(2.0 * np.log2(s)) / 2.0)


def _greedy_nms(pts: np.ndarray, score: np.ndarray, radius: float) -> np.ndarray:
    """Indices kept by greedy suppression (strongest first) within ``radius``."""
    order = np.argsort(-score, kind="stable")
    kept: list[int] = []
    r2 = radius * radius
    for i in order:
        if not kept or np.min(np.sum((pts[kept] - pts[i]) ** 2, axis=1)) >= r2:
            kept.append(int(i))
    return np.asarray(kept, np.int64)


class WindowDetector:
    """The configured detector, run in one merged search window at a time (see the module docstring).

    Args:
        cfg: the front-end options (detector choice, thresholds, pixel sizes).
    """

    def __init__(self, cfg: LandmarkFrontendConfig) -> None:
        self.cfg = cfg

    def blob_sigmas(self, depth: np.ndarray, camera: PinholeCamera, s: float) -> np.ndarray:
        """DoG sigma [px] of each visible landmark: blob radius / sqrt(2), clamped, quantised."""
        cfg = self.cfg
        radius = 0.5 * cfg.blob_size_m * math.sqrt(camera.fx * camera.fy) / np.maximum(depth, 1e-9)
        lo, hi = cfg.min_blob_sigma_px, max(cfg.min_blob_sigma_px, cfg.max_blob_sigma_px * s)
        return _quantise_sigma(np.clip(radius / math.sqrt(2.0), lo, hi)) if depth.size else depth

    # -- detection in one merged window -----------------------------------------------------
    def detect(self, gray: np.ndarray, rect, uv: np.ndarray, sigmas: np.ndarray, s: float) -> np.ndarray:
        """Detections in one merged rectangle; ``uv``, ``sigmas``: its landmarks' predictions and scales."""
        cfg = self.cfg
        smax = float(sigmas.max())
        pad = max(cfg.harris_block // 2 + cfg.harris_ksize // 2 + cfg.subpix_half_px + 2,
                  math.ceil(3.0 * _DOG_K * smax) + 2, math.ceil(2.5 * smax) + 4)
        h, w = gray.shape
        x0, y0, x1, y1 = rect
        X0, Y0, X1, Y1 = max(0, x0 - pad), max(0, y0 - pad), min(w, x1 + pad), min(h, y1 + pad)
        win = gray[Y0:Y1, X0:X1]
        # Inner rectangle (detections kept there only), less 2 px at the image border.
        lo = np.array([max(x0, 2) - X0, max(y0, 2) - Y0], float)
        hi = np.array([min(x1, w - 2) - X0, min(y1, h - 2) - Y0], float)
        md = max(1.0, cfg.min_distance_px)
        # Each blob scale is searched for only about the landmarks predicted at that scale.
        half = 0.5 * cfg.window_px * s
        zones = [(float(sg), uv[sigmas == sg] - np.array([X0, Y0], float), half) for sg in np.unique(sigmas)]
        if cfg.detector is Detector.HARRIS:
            pts = self._detect_day(win.astype(np.float32), lo, hi, zones, md)
        elif cfg.detector is Detector.BLOBS:
            pts = self._detect_blobs(win, lo, hi, s)
        else:
            pts = self._detect_hough(win, lo, hi, zones, md)
        if pts.shape[0] == 0:
            return np.zeros((0, 2))
        inside = np.all((pts >= lo - 0.5) & (pts < hi - 0.5), axis=1)
        return pts[inside] + np.array([X0, Y0], float)

    def _detect_day(self, win: np.ndarray, lo, hi, zones, md: float) -> np.ndarray:
        """Blob centres and Harris corners; see the module docstring for how they are reconciled."""
        cfg = self.cfg
        got = []
        for sigma, centres, half in zones if cfg.blob_centres else ():
            zlo = np.maximum(lo, centres.min(axis=0) - half)          # this scale's part of the window
            zhi = np.minimum(hi, centres.max(axis=0) + half + 1.0)
            got.append(self._dog_extrema(win, zlo, zhi, sigma))
        near = [_near_any(g[0], centres, half) for g, (_, centres, half) in zip(got, zones)]
        bp, bs, bsig, bround = (np.concatenate([g[k][m] for g, m in zip(got, near)]) if got else np.zeros(0)
                                for k in range(4))
        bp = bp.reshape(-1, 2)
        keep = _greedy_nms(bp, bs, md)
        bp, bsig, bround = bp[keep], bsig[keep], bround[keep].astype(bool)
        rim = math.sqrt(2.0) * bsig + 1.0
        cp, cs = self._harris(win, lo, hi, md)
        if bp.shape[0] and cp.shape[0]:
            # Harris points on the rim of a large round blob (cone, light) are that blob.
            d = np.linalg.norm(cp[:, None, :] - bp[None], axis=2)
            on_rim = np.any(d < np.where(bround & (bsig >= _RIM_MIN_SIGMA), rim, 0.0)[None], axis=1)
            cp, cs = cp[~on_rim], cs[~on_rim]
        if cfg.subpix and cp.shape[0]:
            cp = self._refine_corners(win, cp, np.concatenate([bp[bround], cp]))
            ok = np.isfinite(cp[:, 0])
            cp, cs = cp[ok], cs[ok]
        if bp.shape[0] and cp.shape[0]:
            # A non-round blob with a corner 2-3.5 sigma away is the inside of a painted corner or dash.
            d = np.linalg.norm(bp[:, None, :] - cp[None], axis=2)
            inner = ~bround & np.any((d > 1.75 * bsig[:, None] + 0.5) & (d <= 3.5 * bsig[:, None] + 1.0), axis=1)
            bp = bp[~inner]
            if bp.shape[0]:
                far = np.linalg.norm(cp[:, None, :] - bp[None], axis=2).min(axis=1) >= md
                cp, cs = cp[far], cs[far]
        cp = cp[_greedy_nms(cp, cs, md)] if cp.shape[0] else cp
        return np.concatenate([bp, cp], axis=0)

    def _harris(self, win: np.ndarray, lo, hi, md: float) -> tuple[np.ndarray, np.ndarray]:
        """Harris corners (integer pixels) in the inner rectangle and their responses."""
        cfg = self.cfg
        none = (np.zeros((0, 2)), np.zeros(0))
        R = cv2.cornerHarris(win, cfg.harris_block, cfg.harris_ksize, cfg.harris_k)
        ilo, ihi = np.floor(lo).astype(int), np.ceil(hi).astype(int)
        inner = R[ilo[1]:ihi[1], ilo[0]:ihi[0]]
        if inner.size == 0:
            return none
        floor = _harris_unit_floor(cfg.harris_block, cfg.harris_ksize, cfg.harris_k) * cfg.min_contrast ** 4
        thr = max(cfg.quality * float(inner.max()), floor)
        r = int(round(md))
        dil = cv2.dilate(R, np.ones((2 * r + 1, 2 * r + 1), np.uint8))[ilo[1]:ihi[1], ilo[0]:ihi[0]]
        ys, xs = np.nonzero((inner >= dil) & (inner > thr))
        if xs.size == 0:
            return none
        score = inner[ys, xs].astype(float)
        pts = np.column_stack([xs + ilo[0], ys + ilo[1]]).astype(float)
        keep = _greedy_nms(pts, score, md)[: cfg.max_per_window]
        return pts[keep], score[keep]

    def _refine_corners(self, win: np.ndarray, pts: np.ndarray, others: np.ndarray) -> np.ndarray:
        """cornerSubPix, each window kept clear of the other candidates; NaN where it diverged."""
        nn = np.full(pts.shape[0], np.inf)
        if others.shape[0] > 1:
            d = np.linalg.norm(pts[:, None, :] - others[None], axis=2)
            d[d < 1e-9] = np.inf                   # the point itself
            nn = d.min(axis=1)
        half = np.clip(np.floor(nn) - 2, 2, self.cfg.subpix_half_px).astype(int)
        out = np.full(pts.shape, np.nan)
        for h in np.unique(half):
            sel = half == h
            p0 = pts[sel].astype(np.float32).reshape(-1, 1, 2)
            ref = cv2.cornerSubPix(win, p0.copy(), (int(h), int(h)), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2)
            ok = np.linalg.norm(ref - p0.reshape(-1, 2), axis=1) <= h
            out[np.flatnonzero(sel)[ok]] = ref[ok]
        return out

    def _dog_extrema(self, win: np.ndarray, lo, hi, sigma: float) -> tuple[np.ndarray, ...]:
        """Bright and dark DoG extrema at ``sigma`` in [lo, hi) (edge-rejected, sub-pixel, point-symmetric).

        Returns (N, 2) pixels of ``win``, (N,) scores, (N,) sigma, (N,) True where the blob is round.
        """
        cfg = self.cfg
        none = (np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, bool))
        d = max(1, int(sigma // 2.0))            # work reduced by d so the DoG runs at sigma/d ~ 1..2 px
        pad = math.ceil(3.0 * _DOG_K * sigma) + 2 * d + 2
        cx0, cy0 = (max(0, int(math.floor(v)) - pad) for v in lo)
        cx1, cy1 = min(win.shape[1], int(math.ceil(hi[0])) + pad), min(win.shape[0], int(math.ceil(hi[1])) + pad)
        # Reduced pixel i averages full pixels [i d, (i + 1) d): exact only on a multiple of d.
        hd, wd = (cy1 - cy0) // d, (cx1 - cx0) // d
        if hd < 3 or wd < 3:
            return none
        crop = win[cy0:cy0 + hd * d, cx0:cx0 + wd * d]
        img = crop if d == 1 else cv2.resize(crop, (wd, hd), interpolation=cv2.INTER_AREA)
        sd = sigma / d
        D = cv2.GaussianBlur(img, (0, 0), sd) - cv2.GaussianBlur(img, (0, 0), _DOG_K * sd)
        A = np.abs(D)
        # Floor: an ideal disc of min_contrast, and blob_snr robust sigmas of this window's texture.
        sample = D[::3, ::3]
        mad = 1.4826 * float(np.median(np.abs(sample - np.median(sample))))
        floor = max(_DOG_GAIN * cfg.min_contrast, cfg.blob_snr * mad)
        org = np.array([cx0, cy0], float)
        ilo = np.maximum(np.floor((lo - org - (d - 1) / 2.0) / d).astype(int) - 1, 1)
        ihi = np.minimum(np.ceil((hi - org - (d - 1) / 2.0) / d).astype(int) + 1, np.array(A.shape[::-1]) - 1)
        if np.any(ihi <= ilo):
            return none
        reg = A[ilo[1] - 1:ihi[1] + 1, ilo[0] - 1:ihi[0] + 1]
        dil = cv2.dilate(reg, np.ones((3, 3), np.uint8))[1:-1, 1:-1]
        ys, xs = np.nonzero((reg[1:-1, 1:-1] >= dil) & (reg[1:-1, 1:-1] > floor))
        if xs.size == 0:
            return none
        xs, ys = xs + ilo[0], ys + ilo[1]
        c = D[ys, xs]
        gx = 0.5 * (D[ys, xs + 1] - D[ys, xs - 1])
        gy = 0.5 * (D[ys + 1, xs] - D[ys - 1, xs])
        dxx = D[ys, xs + 1] + D[ys, xs - 1] - 2 * c
        dyy = D[ys + 1, xs] + D[ys - 1, xs] - 2 * c
        dxy = 0.25 * (D[ys + 1, xs + 1] - D[ys + 1, xs - 1] - D[ys - 1, xs + 1] + D[ys - 1, xs - 1])
        det = dxx * dyy - dxy * dxy
        tr = dxx + dyy
        good = (det > 0) & (tr * tr < det * (_EDGE_RATIO + 1) ** 2 / _EDGE_RATIO)
        xs, ys, gx, gy, dxx, dyy, dxy, det, c = (a[good] for a in (xs, ys, gx, gy, dxx, dyy, dxy, det, c))
        ox = -(dyy * gx - dxy * gy) / det
        oy = -(dxx * gy - dxy * gx) / det
        off = np.column_stack([ox, oy]) if cfg.subpix else np.zeros((xs.size, 2))
        off[np.any(np.abs(off) > 1.0, axis=1)] = 0.0
        pts = (np.column_stack([xs, ys]) + off) * d + (d - 1) / 2.0 + org
        score = np.abs(c) / floor
        order = np.argsort(-score)[: cfg.max_per_window]
        pts, score = pts[order], score[order]
        # A blob centre is a centre of point symmetry; DoG extrema inside painted corners are not.
        half = math.ceil(1.5 * sigma) + 1
        keep = np.array([_asymmetry(win, p, half) <= cfg.max_blob_asymmetry for p in pts], bool).reshape(-1)
        pts, score = pts[keep], score[keep]
        hc = math.ceil(math.sqrt(2.0) * sigma + 2.0)
        rnd = np.array([_noncircularity(win, p, hc) <= _DISC_ROUNDNESS for p in pts], bool).reshape(-1)
        return pts, score, np.full(score.shape, sigma), rnd

    def _detect_blobs(self, win: np.ndarray, lo, hi, s: float) -> np.ndarray:
        """Bright components (whole ones only) and their weighted centroids."""
        cfg = self.cfg
        med = float(np.median(win[::3, ::3]))
        thr = max(cfg.night_threshold, med + cfg.min_contrast)
        mask = (win > thr).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            return np.zeros((0, 2))
        hgt, wid = win.shape
        x, y, bw, bh, area = (stats[1:, i] for i in range(5))
        ok = ((area <= cfg.max_blob_area_px * s * s) & (x > 0) & (y > 0)
              & (x + bw < wid) & (y + bh < hgt))
        yy, xx = np.nonzero(labels)
        lab = labels[yy, xx]
        wts = win[yy, xx].astype(np.float64) - med
        sw = np.bincount(lab, wts, n)[1:]
        cx = np.bincount(lab, wts * xx, n)[1:] / np.maximum(sw, 1e-12)
        cy = np.bincount(lab, wts * yy, n)[1:] / np.maximum(sw, 1e-12)
        return np.column_stack([cx, cy])[ok & (sw > 0)]

    def _detect_hough(self, win: np.ndarray, lo, hi, zones, md: float) -> np.ndarray:
        """Hough circles with radii about each zone's expected blob radius, centroid-refined."""
        cfg = self.cfg
        blur = cv2.GaussianBlur(win, (0, 0), 1.0)
        med = float(np.median(win[::3, ::3]))
        found = []
        for sigma, centres, half in zones:
            r = math.sqrt(2.0) * sigma
            c = cv2.HoughCircles(blur, cv2.HOUGH_GRADIENT, 1, max(2.0, md), param1=cfg.hough_canny,
                                 param2=cfg.hough_votes, minRadius=max(1, int(0.5 * r)),
                                 maxRadius=int(math.ceil(2.0 * r)) + 2)
            if c is not None:
                c = c.reshape(-1, 3).astype(float)
                found.append(c[_near_any(c[:, :2], centres, half)])
        if not found:
            return np.zeros((0, 2))
        circ = np.concatenate(found)
        pts = circ[:, :2].astype(float)
        if cfg.subpix:
            pts = np.array([self._centroid(win, p, rad + 2.0, med) for p, rad in zip(pts, circ[:, 2])])
        keep = _greedy_nms(pts, circ[:, 2], md)
        return pts[keep].reshape(-1, 2)

    @staticmethod
    def _centroid(win: np.ndarray, p: np.ndarray, radius: float, bg: float, iters: int = 3) -> np.ndarray:
        """Intensity-above-background weighted centroid in a disc about ``p`` (iterated)."""
        h, w = win.shape
        for _ in range(iters):
            x0, x1 = max(0, int(p[0] - radius)), min(w, int(p[0] + radius) + 2)
            y0, y1 = max(0, int(p[1] - radius)), min(h, int(p[1] + radius) + 2)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            wt = np.clip(win[y0:y1, x0:x1].astype(float) - bg, 0.0, None)
            wt[(xx - p[0]) ** 2 + (yy - p[1]) ** 2 > radius * radius] = 0.0
            tot = wt.sum()
            if tot <= 0:
                return p
            p = np.array([(wt * xx).sum() / tot, (wt * yy).sum() / tot])
        return p
