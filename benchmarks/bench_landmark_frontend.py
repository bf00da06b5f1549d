"""Timing of the landmark front-end (predict, windowed detection, gated matching) on a 4K frame.

Prints figures only (no assertions). The frame is built here: the paper's RED
camera (4096 x 2160, FOV 84 x 44.3 deg, Alta8 mount pitched -5 deg) on a 9-degree
glideslope 150 m (horizontal) from the AFRC helipad centre, looking along the
lead-in cones, so all 20 landmarks of the paper's Table 2 are in view. The ground
is rendered by ``render_ground`` from a coarse speckled lakebed layer and a fine
concrete helipad layer with the TLOF perimeter (the TLOF cones stand on it) and the
FATO / safety-area corner dashes painted on it (their outer vertices are the
marking landmarks), plus vehicles and a fence; the 12 cones are orange discs
drawn at their projections, sized by depth; sensor noise is added. Night
(``--detector blobs|hough``): a dark frame with the 20 landmarks as lights plus
distractor lights.

The front-end gets a predicted pose that is off (yaw sigma 0.15 deg, position rms 0.5 m:
about 10 px at 4K), a new random error each frame; it runs once with the paper's
matching and once with ``shift_consensus``, on the same poses. Matched pixels are
compared with the true projections (the marking corners' truth carries the
renderer's mip-level offset, see the lead's notes). Each frame's timings come
from ``FrameMatches.timings``. The
baseline is ``cv2.cornerHarris`` on the full frame (including the float
conversion), timed in the same process, and ``cv2.goodFeaturesToTrack`` with the
Harris score on the full frame.

Run: ``PYTHONPATH=. python benchmarks/bench_landmark_frontend.py [--frames 100]
[--detector harris|blobs|hough] [--threads N] [--width 4096]``.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from vgnav.landmarks import load_afrc_helipad
from vgnav.vision.camera import ALTA8_FOV_H_DEG, ALTA8_FOV_V_DEG, PinholeCamera, forward_body_T_cam
from vgnav.vision.landmarks_fe import Detector, LandmarkFrontend, LandmarkFrontendConfig
from vgnav.vision.render import GroundTexture, project_world, render_ground

TARGET_MS = 30.0
PAPER_MS = 796.0


# -- the frame ---------------------------------------------------------------------------------

def _world_T_body(p, yaw):
    """Level body (FLU) at ENU position p with heading yaw (x forward) [rad from east]."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T[:3, 3] = p
    return T


def _disc(img, uv, r, colour):
    """Anti-aliased disc of radius r [px] centred at uv."""
    h, w = img.shape[:2]
    u, v = uv
    x0, x1 = max(0, int(u - r - 2)), min(w, int(u + r + 3))
    y0, y1 = max(0, int(v - r - 2)), min(h, int(v + r + 3))
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    cov = np.clip(r + 0.5 - np.hypot(xx - u, yy - v), 0.0, 1.0)
    if img.ndim == 3:
        cov = cov[..., None]
    patch = img[y0:y1, x0:x1].astype(float)
    img[y0:y1, x0:x1] = np.rint(patch * (1 - cov) + np.asarray(colour, float) * cov).astype(np.uint8)


def _layers(rng, tlof, fato, sa):
    """Coarse lakebed (1 km, 0.5 m) and fine concrete helipad (100 m, 0.05 m) ground layers.

    Painted on the helipad: the TLOF perimeter (0.3 m line through its corner cones
    ``tlof``), and an L-shaped corner dash (2.3 m legs, 0.3 m wide, outer vertex on the
    landmark) at every FATO and safety-area corner; clutter: parked vehicles, a fence.
    """
    n = 2000
    lake = cv2.GaussianBlur(rng.normal(0.0, 14.0, (n, n)).astype(np.float32), (0, 0), 1.0)
    low = cv2.resize(rng.normal(0.0, 10.0, (20, 20)).astype(np.float32), (n, n), interpolation=cv2.INTER_CUBIC)
    coarse = GroundTexture(np.clip(185.0 + lake + low, 0, 255).astype(np.uint8), -500.0, 500.0, 0.5)

    gsd, half = 0.05, 50.0
    m = int(2 * half / gsd)
    pad = np.clip(rng.normal(170.0, 4.0, (m, m)), 0, 255).astype(np.uint8)

    def fill(poly_en, val):
        en = np.asarray(poly_en, float)
        px = np.column_stack([(en[:, 0] + half) / gsd - 0.5, (half - en[:, 1]) / gsd - 0.5])
        cv2.fillPoly(pad, [np.rint(px * 16).astype(np.int32)], int(val), lineType=cv2.LINE_AA, shift=4)

    def strip(a, b, w, val):
        a, b = np.asarray(a, float), np.asarray(b, float)
        nrm = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a) * (w / 2)
        fill([a + nrm, b + nrm, b - nrm, a - nrm], val)

    t = np.asarray(tlof, float)
    for i in range(4):
        strip(t[i], t[(i + 1) % 4], 0.3, 240)
    for corners in (fato, sa):
        c = np.asarray(corners, float)
        for i in range(4):
            v = c[i]
            a, b = ((c[j] - v) / np.linalg.norm(c[j] - v) for j in ((i + 1) % 4, (i + 3) % 4))
            fill([v, v + 2.3 * a, v + 2.3 * a + 0.3 * b, v + 0.3 * b], 250)
            fill([v, v + 2.3 * b, v + 2.3 * b + 0.3 * a, v + 0.3 * a], 250)
    for e, nn in ((-40.0, 35.0), (-36.0, 35.5), (30.0, -40.0)):
        fill([[e, nn], [e + 4.5, nn], [e + 4.5, nn + 1.8], [e, nn + 1.8]], 60)
    strip([-49.0, 44.0], [49.0, 44.0], 0.2, 90)
    return [coarse, GroundTexture(pad, -half, half, gsd)]


def build_frame(width: int, night: bool, rng: np.random.Generator):
    """The benchmark frame: (gray, camera, true world_T_cam, names, points_enu, true uv)."""
    t = load_afrc_helipad()
    names = list(t.abbreviations)
    pts = np.column_stack([t.east_paper, t.north_paper, np.zeros(len(names))])
    cam = PinholeCamera.from_fov(4096, 2160, ALTA8_FOV_H_DEG, ALTA8_FOV_V_DEG)
    if width != 4096:
        cam = cam.scaled(width / 4096)
    # Approach along the lead-in cones (from the east-north-east), 9 deg glideslope, 150 m out.
    lic = pts[[names.index(f"LIC_{i}") for i in (1, 5)], :2]
    away = (lic[0] - lic[1]) / np.linalg.norm(lic[0] - lic[1])
    D = 150.0
    p = np.array([away[0] * D, away[1] * D, D * math.tan(math.radians(9.0))])
    wTc = _world_T_body(p, math.atan2(-away[1], -away[0])) @ forward_body_T_cam()
    uv, ok = project_world(cam, wTc, pts)
    depth = ((pts - wTc[:3, 3]) @ wTc[:3, :3])[:, 2]
    is_cone = np.array([n.startswith(("TLOF", "LIC")) for n in names])
    fx = cam.fx
    if night:
        gray = np.clip(rng.normal(12.0, 3.0, (cam.height, cam.width)), 0, 255).astype(np.uint8)
        for i in np.flatnonzero(ok):
            _disc(gray, uv[i], max(1.5, 0.25 * fx / depth[i]), 250)
        for _ in range(25):                                   # distractor lights
            _disc(gray, rng.uniform([0, cam.height * 0.3], [cam.width, cam.height]), 3.0 * width / 4096, 230)
    else:
        rows = {k: pts[[names.index(f"{k}_{c}") for c in ("NE", "NW", "SW", "SE")], :2] for k in ("FATO", "SA")}
        tlof = pts[[names.index(f"TLOF_{i}") for i in (1, 3, 5, 7)], :2]
        bgr = render_ground(_layers(rng, tlof, rows["FATO"], rows["SA"]), cam, wTc)
        for i in np.flatnonzero(ok & is_cone):
            _disc(bgr, uv[i], max(1.5, 0.25 * fx / depth[i]), (0, 110, 255))
        gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        gray = np.clip(gray + rng.normal(0.0, 2.0, gray.shape), 0, 255).astype(np.uint8)
    return gray, cam, wTc, names, pts, uv, ok


# -- timing -------------------------------------------------------------------------------------

def _perturbed(wTc, rng, yaw_deg=0.15, trans_m=0.5):
    a = math.radians(rng.normal(0.0, yaw_deg))
    c, s = math.cos(a), math.sin(a)
    T = wTc.copy()
    T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ wTc[:3, :3]
    T[:3, 3] = wTc[:3, 3] + rng.normal(0.0, trans_m / math.sqrt(3), 3)
    return T


def _stats(x_s):
    x = np.asarray(x_s) * 1e3
    return (f"median {np.median(x):7.2f}  p95 {np.percentile(x, 95):7.2f}  mean {x.mean():7.2f}  "
            f"min {x.min():7.2f}  max {x.max():7.2f}  std {x.std():6.2f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100, help="front-end calls timed (default 100)")
    ap.add_argument("--detector", choices=[d.value for d in Detector], default="harris",
                    help="harris = day frame; blobs / hough = night frame with lights")
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's)")
    ap.add_argument("--width", type=int, default=4096, help="image width [px] (paper: 4096)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--yaw-err-deg", type=float, default=0.15, help="sigma of the predicted yaw error [deg]")
    ap.add_argument("--pos-err-m", type=float, default=0.5, help="rms of the predicted position error [m]")
    args = ap.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    rng = np.random.default_rng(args.seed)
    detector = Detector(args.detector)
    t0 = time.perf_counter()
    gray, cam, wTc, names, pts, uv_true, ok = build_frame(args.width, detector is not Detector.HARRIS, rng)
    print(f"frame {cam.width}x{cam.height}, {int(ok.sum())} of {len(names)} landmarks in view, "
          f"built in {time.perf_counter() - t0:.1f} s; OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads")
    is_cone = np.array([n.startswith(("TLOF", "LIC")) for n in names])
    poses = [_perturbed(wTc, rng, args.yaw_err_deg, args.pos_err_m) for _ in range(args.frames)]
    tot = None
    for shift in (False, True):
        cfg = LandmarkFrontendConfig(detector=detector, shift_consensus=shift)
        fe = LandmarkFrontend(cfg)
        fe.process(gray, cam, wTc, names, pts)                    # warm-up (caches, first-call costs)
        timings, matched, n_det, n_win = [], [], [], []
        errs = {True: [], False: []}                               # cone?: errors of matched landmarks
        for T in poses:
            fm = fe.process(gray, cam, T, names, pts)
            timings.append(fm.timings)
            matched.append(fm.n_matched)
            n_det.append(fm.n_detections)
            n_win.append(fm.windows.shape[0])
            e = np.linalg.norm(fm.uv_detected - uv_true[fm.index], axis=1)
            for cone in (True, False):
                errs[cone].extend(e[is_cone[fm.index] == cone])
        t_all = [t.total_s for t in timings]
        tot = t_all if tot is None else tot                        # the default config is the headline
        print(f"\nlandmark front-end ({detector.value}, gate {cfg.gate_for(cam.width):.0f} px, window "
              f"{cfg.window_px * cfg.pixel_scale(cam.width):.0f} px, shift_consensus={shift}), "
              f"{args.frames} frames:")
        print(f"  predict          {_stats([t.predict_s for t in timings])}")
        print(f"  detect           {_stats([t.detect_s for t in timings])}")
        print(f"  match            {_stats([t.match_s for t in timings])}")
        print(f"  total            {_stats(t_all)}")
        print(f"  matched {np.median(matched):.0f} of {int(ok.sum())} median (min {min(matched)}), detections "
              f"{np.median(n_det):.0f}, merged windows {np.median(n_win):.0f}")
        for cone, label in ((True, "cones (blobs)"), (False, "marking corners")):
            e = np.asarray(errs[cone])
            n_all = int((ok & (is_cone == cone)).sum()) * args.frames
            if e.size:
                print(f"  {label:16s} matched {e.size}/{n_all}; detected - true pixel: median "
                      f"{np.median(e):.2f} px, p95 {np.percentile(e, 95):.2f} px, > 3 px: {int((e > 3).sum())}")
    g_rep = 10
    full, gftt = [], []
    for _ in range(g_rep):
        t1 = time.perf_counter()
        cv2.cornerHarris(gray.astype(np.float32), 3, 3, 0.04)
        full.append(time.perf_counter() - t1)
    for _ in range(3):
        t1 = time.perf_counter()
        cv2.goodFeaturesToTrack(gray, 2000, 0.01, 12, useHarrisDetector=True, k=0.04)
        gftt.append(time.perf_counter() - t1)
    print("\nbaseline, full frame:")
    print(f"  cv2.cornerHarris            {_stats(full)}")
    print(f"  goodFeaturesToTrack(Harris) {_stats(gftt)}")
    med = float(np.median(tot)) * 1e3
    print(f"\nwindowed front-end total median {med:.2f} ms: target <= {TARGET_MS:.0f} ms "
          f"{'met' if med <= TARGET_MS else 'MISSED'}; paper (MATLAB) {PAPER_MS:.0f} ms; "
          f"full-frame Harris alone / front-end = {np.median(full) * 1e3 / med:.1f}x")


if __name__ == "__main__":
    main()
