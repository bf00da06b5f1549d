"""Per-frame cost and accuracy of SatLoc Layer 2 (homography VO) and Layer 3 (flow velocity).

A synthetic survey flight at 10 Hz, 640x480, over a procedural ground texture
(fields with their own grain, roads, buildings, trees; grey), rendered exactly
through the ground-plane homography (:func:`vgnav.satloc.nadir.ground_to_image_homography`)
from a mip level matching the image's ground sampling distance, with
vignetting and sensor noise. Three legs at 100, 200 and 300 m with a climb /
descent between them, a 90-degree turn, roll / pitch oscillating by about
3 degrees. The attitudes given to Layer 2 and the gyro rotations given to
Layer 3 carry small errors (``--att-noise``, ``--gyro-noise``), the baro
height a small white error (``--baro-noise``).

Printed per method (Layer 2 LK, Layer 2 ORB, Layer 3) and OpenCV thread count:
median / p95 wall time and CPU time (``time.process_time``, all threads; less
sensitive to other load on the machine) of ``process()`` (frames pre-rendered;
the first frame of each run excluded), the share of frames with a measurement, the error of
the displacement / velocity against the truth (median, p95, and relative
median), and the consistency of the reported covariance (share of errors
inside the 2-sigma ellipse: 86 % if the covariance were exact and Gaussian).
No assertions; targets from issue 5: Layer 2 <= 15 ms, Layer 3 <= 8 ms.

Run: ``PYTHONPATH=. python benchmarks/bench_satloc_layers23.py [--frames 300] [--threads 1 2]
[--repeat 3] [--seed 7]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices; as the vgnav CLI (before numpy)

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from vgnav.satloc.flow import FlowConfig, FlowVelocity  # noqa: E402
from vgnav.satloc.nadir import NADIR_BODY_R_CAM, ground_to_image_homography, relative_rotation  # noqa: E402
from vgnav.satloc.vo import FeatureType, VisualOdometry, VoConfig  # noqa: E402

W, H = 640, 480
HFOV_DEG = 60.0
RATE_HZ = 10.0
TARGET_MS = {"L2": 15.0, "L3": 8.0}


# -- scene ---------------------------------------------------------------------

@dataclass
class Ground:
    levels: list          # mip pyramid of the grey texture, level 0 finest
    gsd0: float           # [m/px] of level 0
    e0: float             # East of pixel (0, 0) centre [m]
    n0: float             # North of pixel (0, 0) centre [m]


def make_ground(rng: np.random.Generator, size_m: float = 1000.0, gsd: float = 0.25) -> Ground:
    """Fields (own brightness and grain), roads, buildings, tree blobs, on a smooth base."""
    n = int(size_m / gsd)
    base = cv2.resize(rng.normal(0, 1, (n // 64, n // 64)).astype(np.float32), (n, n), interpolation=cv2.INTER_CUBIC)
    grain = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 1.5)
    n_fields = int((size_m / 60) ** 2)   # fields ~60 m
    label = np.zeros((n, n), np.int32)
    for i in range(1, n_fields + 1):
        c = rng.uniform(0, n, 2)
        wh = rng.uniform(120, 400, 2)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(wh[0]), float(wh[1])), float(rng.uniform(0, 90))))
        cv2.fillConvexPoly(label, box.astype(np.int32), i)
    level = np.r_[120.0, rng.uniform(60, 200, n_fields)].astype(np.float32)
    amp = np.r_[4.0, rng.uniform(2, 14, n_fields)].astype(np.float32)
    img = level[label] + amp[label] * grain + 15 * base
    img = np.clip(img, 0, 255).astype(np.uint8)
    for _ in range(int((size_m / 25) ** 2)):   # trees
        c = tuple(int(x) for x in rng.integers(0, n, 2))
        r = int(rng.integers(4, 16))
        cv2.circle(img, c, r, int(rng.integers(20, 90)), -1, cv2.LINE_AA)
    for _ in range(int((size_m / 80) ** 2)):   # buildings
        c = rng.uniform(0, n, 2)
        wh = rng.uniform(30, 120, 2)
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(wh[0]), float(wh[1])), float(rng.uniform(0, 90))))
        cv2.fillConvexPoly(img, box.astype(np.int32), int(rng.integers(150, 250)), cv2.LINE_AA)
    for _ in range(int(size_m / 50)):          # roads
        a = rng.uniform(0, n, 2)
        b = a + rng.uniform(-2000, 2000, 2)
        cv2.line(img, tuple(int(x) for x in a), tuple(int(x) for x in b), int(rng.integers(70, 200)),
                 int(rng.integers(20, 40)), cv2.LINE_AA)
    levels = [img]
    while min(levels[-1].shape) > 1024:
        levels.append(cv2.pyrDown(levels[-1]))
    half = (n - 1) / 2 * gsd
    return Ground(levels, gsd, -half, half)


def render(ground: Ground, K: np.ndarray, world_R_cam: np.ndarray, cam_en: np.ndarray, height: float,
           rng: np.random.Generator, vignette: np.ndarray, noise_sigma: float = 2.0) -> np.ndarray:
    gsd_img = height / K[0, 0]
    lvl = int(np.clip(np.floor(np.log2(max(gsd_img / ground.gsd0, 1.0))), 0, len(ground.levels) - 1))
    g = ground.gsd0 * 2 ** lvl
    # cv2.pyrDown: pixel c of a level is centred on pixel 2c of the level below (no half-pixel shift)
    A = np.array([[g, 0, ground.e0], [0, -g, ground.n0], [0, 0, 1]])
    Hm = ground_to_image_homography(K, world_R_cam, cam_en, height) @ A
    img = cv2.warpPerspective(ground.levels[lvl], np.linalg.inv(Hm), (W, H),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderValue=0)
    out = img.astype(np.float32) * vignette + rng.normal(0, noise_sigma, img.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


@dataclass
class Frame:
    t: float
    img: np.ndarray
    world_R_cam: np.ndarray       # truth
    cam: np.ndarray               # truth (E, N, height above ground)
    R_meas: np.ndarray            # attitude given to the layers
    h_meas: float                 # baro height given to the layers
    dR_gyro: np.ndarray | None    # gyro relative rotation given to Layer 3


def flight(n_frames: int, rng: np.random.Generator, att_noise: float, gyro_noise: float,
           baro_noise: float) -> tuple[list[Frame], np.ndarray]:
    """Survey flight: legs at 100 / 200 / 300 m, 12 m/s, one 90-degree turn, wobbling attitude."""
    K = np.array([[W / 2 / np.tan(np.radians(HFOV_DEG) / 2), 0, (W - 1) / 2],
                  [0, W / 2 / np.tan(np.radians(HFOV_DEG) / 2), (H - 1) / 2], [0, 0, 1]])
    ground = make_ground(rng)
    yy, xx = np.mgrid[0:H, 0:W]
    r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
    vignette = (1 - 0.35 * r2).astype(np.float32)
    dt = 1 / RATE_HZ
    T = n_frames * dt
    frames, pos, yaw = [], np.array([-250.0, -150.0]), 0.3
    R_prev_true = None
    for k in range(n_frames):
        t = k * dt
        u = t / T
        h = 100 + 200 * np.clip((u - 0.1) / 0.6, 0, 1)   # 100 m -> 300 m climb over 60 % of the flight
        yaw_rate = np.radians(90) / 6.0 if 0.45 < u < 0.45 + 6.0 / T else 0.0
        yaw += yaw_rate * dt
        speed = 12.0
        if k > 0:
            pos = pos + speed * dt * np.array([np.cos(yaw), np.sin(yaw)])
        roll = np.radians(3) * np.sin(2 * np.pi * 0.4 * t)
        pitch = np.radians(2.5) * np.sin(2 * np.pi * 0.27 * t + 1.0)
        world_R_body = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
        R = world_R_body @ NADIR_BODY_R_CAM
        img = render(ground, K, R, pos, h, rng, vignette)
        R_meas = R @ Rotation.from_rotvec(rng.normal(0, att_noise, 3)).as_matrix()
        dR = None
        if R_prev_true is not None:
            dR = relative_rotation(R_prev_true, R) @ Rotation.from_rotvec(rng.normal(0, gyro_noise, 3)).as_matrix()
        R_prev_true = R
        frames.append(Frame(t, img, R, np.array([pos[0], pos[1], h]), R_meas, h + rng.normal(0, baro_noise), dR))
    return frames, K


# -- runs ------------------------------------------------------------------------

def run_l2(frames, K, feature: FeatureType):
    vo = VisualOdometry(VoConfig(feature=feature), K)
    times, cpu, errs, rel, inside, sig, n_ok = [], [], [], [], [], [], 0
    for i, f in enumerate(frames):
        t0, c0 = time.perf_counter(), time.process_time()
        r = vo.process(f.t, f.img, f.R_meas, f.h_meas)
        if i > 0:
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        if r is not None:
            n_ok += 1
            truth = f.cam[:2] - frames[i - 1].cam[:2]
            e = r.measurement.d_world - truth
            errs.append(np.linalg.norm(e))
            rel.append(np.linalg.norm(e) / max(np.linalg.norm(truth), 1e-9))
            # Mahalanobis distance <= 2 in 2-D: P = 1 - exp(-2) = 86 %
            inside.append(float(e @ np.linalg.solve(r.measurement.cov, e) <= 4.0))
            sig.append(r.sigma_m)
    return np.array(times), np.array(cpu), np.array(errs), np.array(rel), np.array(inside), np.array(sig), n_ok


def run_l3(frames, K):
    fl = FlowVelocity(FlowConfig(), K)
    times, cpu, errs, rel, inside, sig, n_ok = [], [], [], [], [], [], 0
    for i, f in enumerate(frames):
        t0, c0 = time.perf_counter(), time.process_time()
        r = fl.process(f.t, f.img, f.R_meas, f.h_meas, f.dR_gyro)
        if i > 0:
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        if r is not None:
            n_ok += 1
            truth = (f.cam[:2] - frames[i - 1].cam[:2]) / (f.t - frames[i - 1].t)
            e = r.measurement.v_world - truth
            errs.append(np.linalg.norm(e))
            rel.append(np.linalg.norm(e) / max(np.linalg.norm(truth), 1e-9))
            inside.append(float(e @ np.linalg.solve(r.measurement.cov, e) <= 4.0))
            sig.append(r.sigma_mps)
    return np.array(times), np.array(cpu), np.array(errs), np.array(rel), np.array(inside), np.array(sig), n_ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames at 10 Hz (default 300 = 30 s)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="cv2.setNumThreads values to time")
    ap.add_argument("--repeat", type=int, default=3, help="runs per method; the run with the lowest median wall time is shown")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--att-noise", type=float, default=2e-4, help="attitude error per frame given to Layer 2 [rad]")
    ap.add_argument("--gyro-noise", type=float, default=1e-4, help="error of the gyro relative rotation [rad]")
    ap.add_argument("--baro-noise", type=float, default=0.05, help="white baro height error [m]")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    frames, K = flight(a.frames, np.random.default_rng(a.seed), a.att_noise, a.gyro_noise, a.baro_noise)
    print(f"rendered {len(frames)} frames {W}x{H} in {time.perf_counter() - t0:.1f} s "
          f"(100-300 m, 12 m/s, 10 Hz; att noise {a.att_noise:g} rad, gyro {a.gyro_noise:g} rad, "
          f"baro {a.baro_noise:g} m); OpenCV {cv2.__version__}, {os.cpu_count()} CPUs")
    print(f"{'method':<10}{'thr':>4}{'median ms':>11}{'p95 ms':>9}{'cpu med':>9}{'cpu p95':>8}{'target':>8}{'ok %':>7}"
          f"{'err med':>9}{'err p95':>9}{'rel med':>9}{'in 2sig':>9}{'sig med':>9}")
    methods = [("L2 LK", lambda: run_l2(frames, K, FeatureType.LK), "L2", "m"),
               ("L2 ORB", lambda: run_l2(frames, K, FeatureType.ORB), "L2", "m"),
               ("L3 flow", lambda: run_l3(frames, K), "L3", "m/s")]
    for nt in a.threads:
        cv2.setNumThreads(nt)
        for name, fn, layer, unit in methods:
            best = None
            for _ in range(a.repeat):
                out = fn()
                if best is None or np.median(out[0]) < np.median(best[0]):
                    best = out
            times, cpu, errs, rel, inside, sig, n_ok = best
            ms, cms = times * 1e3, cpu * 1e3
            print(f"{name:<10}{nt:>4}{np.median(ms):>11.2f}{np.percentile(ms, 95):>9.2f}{np.median(cms):>9.2f}"
                  f"{np.percentile(cms, 95):>8.2f}{TARGET_MS[layer]:>8.0f}"
                  f"{100 * n_ok / (len(frames) - 1):>7.1f}{np.median(errs):>8.3f}{unit[0]:<1}"
                  f"{np.percentile(errs, 95):>8.3f}{unit[0]:<1}{100 * np.median(rel):>8.2f}%"
                  f"{100 * np.mean(inside):>8.1f}%{np.median(sig):>9.3f}")
    print("wall ms: time.perf_counter per process() call; cpu: time.process_time (all threads of this process; "
          "robust to other load on the machine)")
    print("err: |measured - true| per frame (m for Layer 2 displacements, m/s for Layer 3 velocities); "
          "in 2sig: share inside the 2-sigma covariance ellipse (86 % if exact); sig med: median reported 1-sigma")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
