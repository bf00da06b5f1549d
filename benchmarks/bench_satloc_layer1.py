"""Per-frame cost and accuracy of SatLoc Layer 1 (absolute localisation against a satellite map).

Scene: a procedural 1.2 km x 1.2 km ground (fields with their own colour and grain,
roads, buildings, trees, a lake) in two renditions: the *view* one, and the *map* one
(another season: per-land-cover colour and brightness changes, its own grain, blur).
The map rendition is cut into lat/lon tiles (``tiles_from_enu_raster``) and built into a
:class:`~vgnav.maps.pyramid.MapPyramid` at the paper's satellite GSD (0.52 m/px by
default); the build time and its cache reload time are printed.

Frames: 640x480, 60 deg horizontal FOV, at random positions over the map, 100-300 m
above ground, any yaw, roll/pitch up to ~3 deg, rendered by ray casting every pixel onto
the ground, with vignetting and sensor noise. Layer 1 gets the attitude with a small
error (``--att-noise``), the height with a baro error (``--baro-noise``) and a prior off
the truth by N(0, ``--prior-sigma``) per axis with that sigma as its covariance.

Printed: median / p95 wall time per frame of ``AbsoluteLocalizer.localize`` (and its process
CPU time, which with one OpenCV thread is the single-core cost however busy the machine is)
and its split
(prepare = undistort/warp/texture test, retrieval = global descriptor + window search,
refinement = SIFT on the view + guided matching + MAGSAC + checks), for each OpenCV
thread count; the share of frames with a fix, the reasons of the others, and the error
of the fixes against the truth (median, p95, max; share inside their 2-sigma circle).
No assertions; the target from issue 5 is Layer 1 <= 100 ms (the paper: 482 ms on an NPU).
Other processes on the 2 cores show up directly in these numbers: run it on an idle machine.

Run: ``PYTHONPATH=. python benchmarks/bench_satloc_layer1.py [--frames 60] [--threads 1 2]
[--seed 3] [--map-gsd 0.52] [--max-view-pixels 307200]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the vgnav CLI (before numpy)

import argparse  # noqa: E402
import math  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import replace  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from vgnav.geo import LocalFrame  # noqa: E402
from vgnav.maps.pyramid import MapPyramid  # noqa: E402
from vgnav.maps.tiles import MapSource, tiles_from_enu_raster  # noqa: E402
from vgnav.satloc.absolute import AbsoluteConfig, AbsoluteLocalizer  # noqa: E402

W, H, HFOV_DEG = 640, 480, 60.0
SIZE_M, TEX_GSD = 1200.0, 0.25
TARGET_MS = 100.0


def make_ground(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(view, map) BGR renditions of one random ground, TEX_GSD m/px, centred on (0, 0)."""
    n = int(SIZE_M / TEX_GSD)
    n_fields = int((SIZE_M / 45) ** 2)
    label = np.zeros((n, n), np.int32)
    for i in range(1, n_fields + 1):
        c, wh = rng.uniform(0, n, 2), rng.uniform(100, 480, 2)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(wh[0]), float(wh[1])),
                             float(rng.uniform(0, 180))))
        cv2.fillConvexPoly(label, box.astype(np.int32), i)
    kinds = n_fields + 4                      # + lake, trees, buildings, roads
    lake, tree, bldg, road = n_fields + 1, n_fields + 2, n_fields + 3, n_fields + 4
    for _ in range(int((SIZE_M / 30) ** 2)):
        cv2.circle(label, tuple(int(x) for x in rng.integers(0, n, 2)), int(rng.integers(6, 24)),
                   tree, -1)
    for _ in range(int((SIZE_M / 70) ** 2)):
        c, wh = rng.uniform(0, n, 2), rng.uniform(24, 100, 2)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(wh[0]), float(wh[1])),
                             float(rng.uniform(0, 90))))
        cv2.fillConvexPoly(label, box.astype(np.int32), bldg)
    for _ in range(int(SIZE_M / 60)):
        a = rng.uniform(0, n, 2)
        b = a + rng.uniform(-3000, 3000, 2)
        cv2.line(label, tuple(int(x) for x in a), tuple(int(x) for x in b), road,
                 int(rng.integers(16, 36)))
    cv2.ellipse(label, (int(n * 0.7), int(n * 0.3)), (int(n * 0.08), int(n * 0.05)), 20, 0, 360,
                lake, -1)
    pal_v = rng.uniform(40, 220, (kinds + 1, 3)).astype(np.float32)
    pal_v[lake] = (110, 80, 40)
    amp = rng.uniform(3, 16, kinds + 1).astype(np.float32)
    amp[lake] = 1.0
    # the other season: per-class colour gain and offset
    pal_m = np.clip(pal_v * rng.uniform(0.65, 1.35, (kinds + 1, 3))
                    + rng.uniform(-35, 35, (kinds + 1, 3)), 0, 255).astype(np.float32)

    def grain() -> np.ndarray:
        return cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 1.5)

    view = pal_v[label] + (amp[label] * grain())[..., None]
    mp = pal_m[label] + (amp[label] * grain())[..., None]
    mp = cv2.GaussianBlur(mp, (0, 0), 1.2)
    return np.clip(view, 0, 255).astype(np.uint8), np.clip(mp, 0, 255).astype(np.uint8)


def world_R_cam(yaw: float, roll: float, pitch: float) -> np.ndarray:
    """Nadir camera (image x east, image y south at zero angles), then yaw/pitch/roll."""
    base = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    rx = np.array([[1.0, 0, 0], [0, cp, -sp], [0, sp, cp]])
    ry = np.array([[cr, 0, sr], [0, 1.0, 0], [-sr, 0, cr]])
    return rz @ rx @ ry @ base


def render(tex_levels: list[np.ndarray], K: np.ndarray, R: np.ndarray, cam: np.ndarray,
           h: float, rng: np.random.Generator, vignette: np.ndarray) -> np.ndarray:
    """Ray-cast each pixel onto the ground, sampling the texture mip level near the view GSD."""
    lvl = int(np.clip(math.floor(math.log2(max(h / K[0, 0] / TEX_GSD, 1.0))), 0,
                      len(tex_levels) - 1))
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    d = R @ np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    t = h / -d[2]
    e, n = cam[0] + t * d[0], cam[1] + t * d[1]
    half = SIZE_M / 2
    # level lvl pixel c (pyrDown) is centred on level-0 pixel 2^lvl c + (2^lvl - 1) / 2
    mx = (((e + half) / TEX_GSD - 0.5) - (2 ** lvl - 1) / 2) / 2 ** lvl
    my = (((half - n) / TEX_GSD - 0.5) - (2 ** lvl - 1) / 2) / 2 ** lvl
    img = cv2.remap(tex_levels[lvl], mx.reshape(H, W).astype(np.float32),
                    my.reshape(H, W).astype(np.float32), cv2.INTER_LINEAR)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    out = gray * vignette + rng.normal(0, 2.0, gray.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


def rot_noise(rng: np.random.Generator, sigma: float) -> np.ndarray:
    return cv2.Rodrigues(rng.normal(0, sigma, 3).reshape(3, 1))[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--threads", type=int, nargs="+", default=[2, 1],
                    help="OpenCV thread counts to time (default: 2 1)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--map-gsd", type=float, default=0.52, help="satellite map GSD [m/px]")
    ap.add_argument("--max-view-pixels", type=int, default=AbsoluteConfig().max_view_pixels)
    ap.add_argument("--prior-sigma", type=float, default=20.0, help="prior error sigma [m]")
    ap.add_argument("--att-noise", type=float, default=math.radians(0.3),
                    help="attitude error sigma [rad]")
    ap.add_argument("--baro-noise", type=float, default=1.0, help="height error sigma [m]")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    t0 = time.perf_counter()
    view_tex, map_tex = make_ground(rng)
    levels = [view_tex]
    while min(levels[-1].shape[:2]) > 600:
        levels.append(cv2.pyrDown(levels[-1]))
    frame = LocalFrame(47.4, 8.55, 450.0)
    half = SIZE_M / 2
    tiles = tiles_from_enu_raster(map_tex, -half, half, TEX_GSD, frame, tile_px=512,
                                  tile_gsd=args.map_gsd)
    source = MapSource(tuple(tiles))
    print(f"scene: {SIZE_M:.0f} m ground, {len(tiles)} map tiles at {args.map_gsd} m/px "
          f"({time.perf_counter() - t0:.1f} s)")
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        pyr = MapPyramid.build(source, frame, args.map_gsd, cache_dir=cache)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        pyr = MapPyramid.build(source, frame, args.map_gsd, cache_dir=cache)
        t_load = time.perf_counter() - t0
    lv0 = pyr.levels[0]
    print(f"pyramid: {len(pyr.levels)} levels, level 0 {lv0.shape[1]}x{lv0.shape[0]} px, "
          f"{len(lv0.kp_xy)} SIFT features; build {t_build:.1f} s, cache reload {t_load:.2f} s")

    f = W / 2 / math.tan(math.radians(HFOV_DEG) / 2)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    yy, xx = np.mgrid[0:H, 0:W]
    vignette = (1 - 0.3 * ((xx - W / 2) ** 2 + (yy - H / 2) ** 2)
                / ((W / 2) ** 2 + (H / 2) ** 2)).astype(np.float32)
    frames = []
    for _ in range(args.frames):
        h = rng.uniform(100, 300)
        R = world_R_cam(rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(-3, 3)),
                        math.radians(rng.uniform(-3, 3)))
        margin = h * 0.6 + 30
        cam = rng.uniform(-half + margin, half - margin, 2)
        img = render(levels, K, R, cam, h, rng, vignette)
        frames.append((img, R @ rot_noise(rng, args.att_noise), h + rng.normal(0, args.baro_noise),
                       cam, cam + rng.normal(0, args.prior_sigma, 2), h))
    cfg = replace(AbsoluteConfig(), max_view_pixels=args.max_view_pixels)
    loc = AbsoluteLocalizer(pyr, cfg)
    print(f"{args.frames} frames {W}x{H}, HFOV {HFOV_DEG:.0f} deg, 100-300 m (UAV GSD "
          f"{100 / f:.2f}-{300 / f:.2f} m/px), prior sigma {args.prior_sigma} m\n")
    for threads in args.threads:
        cv2.setNumThreads(threads)
        loc.localize(*frames[0][:1], K, None, frames[0][1], frames[0][2], frames[0][4],
                     np.eye(2) * args.prior_sigma ** 2, 0.0)          # warm-up
        split: dict[str, list[float]] = {}
        reasons: Counter = Counter()
        errs, inside, sig, alts, cpu = [], [], [], [], []
        for i, (img, R_meas, h_meas, cam, prior, h) in enumerate(frames):
            c0 = time.process_time()
            res = loc.localize(img, K, None, R_meas, h_meas, prior,
                               np.eye(2) * args.prior_sigma ** 2, float(i))
            cpu.append((time.process_time() - c0) * 1000)
            for k, v in res.timings.items():
                split.setdefault(k, []).append(v * 1000)
            if res.fix is None:
                reasons[res.reason.value] += 1
                continue
            e = res.fix.p_en - cam
            errs.append(float(np.linalg.norm(e)))
            inside.append(float(np.linalg.norm(e) <= 2 * res.fix.sigma_m))  # 2-D: 86 %
            sig.append(res.fix.sigma_m)
            alts.append(h)
        tot = np.array(split["total"])
        med, p95 = np.median(tot), np.percentile(tot, 95)
        print(f"OpenCV threads {threads}: per frame median {med:.1f} ms, p95 {p95:.1f} ms, "
              f"max {tot.max():.1f} ms (target <= {TARGET_MS:.0f} ms: "
              f"{'met' if med <= TARGET_MS else 'missed'} at the median, "
              f"{'met' if p95 <= TARGET_MS else 'missed'} at p95)")
        print(f"  CPU time per frame (all threads; insensitive to other processes when "
              f"threads = 1): median {np.median(cpu):.1f} ms, p95 {np.percentile(cpu, 95):.1f} ms")
        for k in ("prepare", "retrieval", "refinement"):
            v = np.array(split.get(k, [0.0]))
            print(f"  {k:<11} median {np.median(v):6.1f} ms  p95 {np.percentile(v, 95):6.1f} ms"
                  f"  ({len(v)} frames reached it)")
        n_fix = len(errs)
        print(f"  fixes {n_fix}/{len(frames)} ({100 * n_fix / len(frames):.0f} %); no fix: "
              + (", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "none"))
        if errs:
            e = np.array(errs)
            print(f"  error median {np.median(e):.2f} m, p95 {np.percentile(e, 95):.2f} m, max "
                  f"{e.max():.2f} m; sigma median {np.median(sig):.2f} m; inside 2 sigma "
                  f"{100 * np.mean(inside):.0f} %")
        print()


if __name__ == "__main__":
    main()
