"""Camera frames and front-end overlays in Rerun (rerun-sdk 0.41).

Entities (``time`` timeline, seconds since the first IMU sample):

* ``camera/image`` — the frame (JPEG-compressed, downscaled to ``max_width``);
* ``camera/predicted`` (blue), ``camera/detected`` (red), ``camera/matched``
  (green lines predicted → detected): the landmark front-end (VAL);
* ``satloc/view``, ``satloc/map_window``, ``satloc/inliers``: Layer 1's query,
  the retrieved map window and its inlier matches (drawn side by side in one
  2D space: the window is placed right of the view).

Pixel coordinates are scaled with the image, so overlays stay registered.
"""

from __future__ import annotations

import cv2
import numpy as np
import rerun as rr

__all__ = ["log_frame_image", "log_landmark_overlay", "log_satloc_match"]

BLUE, RED, GREEN = (40, 120, 255), (230, 40, 40), (40, 200, 60)


def _scaled(img: np.ndarray, max_width: int) -> tuple[np.ndarray, float]:
    s = min(1.0, max_width / img.shape[1])
    if s < 1.0:
        img = cv2.resize(img, (round(img.shape[1] * s), round(img.shape[0] * s)), interpolation=cv2.INTER_AREA)
    return img, s


def _rgb(img: np.ndarray) -> np.ndarray:
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def log_frame_image(rec: rr.RecordingStream, entity: str, t: float, image: np.ndarray, *,
                    max_width: int = 1024, jpeg_quality: int = 80) -> float:
    """Log an image (gray or BGR) at time t; returns the scale applied to pixel coordinates."""
    img, s = _scaled(image, max_width)
    rec.set_time("time", duration=float(t))
    rec.log(entity, rr.Image(_rgb(img)).compress(jpeg_quality=jpeg_quality))
    return s


def _pts(a) -> np.ndarray:
    a = np.asarray(a, float).reshape(-1, 2)
    return a[np.isfinite(a).all(axis=1)]


def log_landmark_overlay(rec: rr.RecordingStream, t: float, image: np.ndarray, predicted_uv, detected_uv,
                         matched_pred_uv, matched_det_uv, *, root: str = "camera", max_width: int = 1024) -> None:
    """Frame with predicted (blue), detected (red) and matched (green) landmarks."""
    s = log_frame_image(rec, f"{root}/image", t, image, max_width=max_width)
    # Pixel centres: OpenCV (0, 0) is the centre of the first pixel, Rerun's is its corner.
    shift = lambda a: (_pts(a) + 0.5) * s  # noqa: E731
    rec.log(f"{root}/predicted", rr.Points2D(shift(predicted_uv), colors=[BLUE], radii=[4.0]))
    rec.log(f"{root}/detected", rr.Points2D(shift(detected_uv), colors=[RED], radii=[2.0]))
    mp, md = shift(matched_pred_uv), shift(matched_det_uv)
    rec.log(f"{root}/matched", rr.LineStrips2D(np.stack([mp, md], axis=1) if len(mp) else [], colors=[GREEN]))


def log_satloc_match(rec: rr.RecordingStream, t: float, view: np.ndarray, window: np.ndarray | None,
                     view_uv=None, window_uv=None, *, root: str = "satloc", max_width: int = 640) -> None:
    """Layer 1: the (north-up) view and the retrieved map window side by side with inlier matches."""
    rec.set_time("time", duration=float(t))
    v, sv = _scaled(view, max_width)
    if window is None:
        rec.log(f"{root}/pair", rr.Image(_rgb(v)).compress(jpeg_quality=80))
        rec.log(f"{root}/inliers", rr.LineStrips2D([]))
        return
    w, sw = _scaled(window, max_width)
    if v.ndim != w.ndim:
        v = v if v.ndim == 3 else cv2.cvtColor(v, cv2.COLOR_GRAY2BGR)
        w = w if w.ndim == 3 else cv2.cvtColor(w, cv2.COLOR_GRAY2BGR)
    h = max(v.shape[0], w.shape[0])
    pad = lambda a: np.pad(a, ((0, h - a.shape[0]), (0, 0)) + ((0, 0),) * (a.ndim - 2))  # noqa: E731
    pair = np.concatenate([pad(v), pad(w)], axis=1)
    rec.log(f"{root}/pair", rr.Image(_rgb(pair)).compress(jpeg_quality=80))
    if view_uv is None or window_uv is None or len(view_uv) == 0:
        rec.log(f"{root}/inliers", rr.LineStrips2D([]))
        return
    a = (np.asarray(view_uv, float) + 0.5) * sv
    b = (np.asarray(window_uv, float) + 0.5) * sw + np.array([v.shape[1], 0.0])
    rec.log(f"{root}/inliers", rr.LineStrips2D(np.stack([a, b], axis=1), colors=[GREEN]))
