"""The issue's two VAL timings on the simulator's AFRC landing scene at the paper's 4096 x 2160.

1. Landmark detection + matching per frame (windowed Harris/DoG by day, bright blobs by
   night, optimal gated assignment), baseline in the same process: full-frame
   ``cv2.cornerHarris`` (what a non-windowed front-end would at least pay).
2. One COPOSIT solve (the bare algorithm on the matched cones) and the full
   ``solve_landmark_pose`` (undistortion, checks, refinement, gravity branch,
   covariance), baseline IPPE in the same process.

Frames are rendered by the landing camera generator (same pixels as
``vgnav simulate landing --resolution 4096x2160``) along the approach where the cones
are in view; the front-end gets the true pose perturbed by ~2 px. Prints figures only.

Run: ``PYTHONPATH=. python benchmarks/bench_val.py [--frames 20] [--night]``.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from vgnav.estimation.stream import groundtruth_trajectory
from vgnav.geo import LocalFrame
from vgnav.landmarks import landmarks_enu
from vgnav.pipelines.val import LandmarkSelection, ValPipelineConfig, select_landmarks
from vgnav.sim import Scenario, SimConfig, default_sensors, simulate
from vgnav.sim.camera_sim import landing_camera
from vgnav.vision.coposit import coposit
from vgnav.vision.landmark_detectors import Detector
from vgnav.vision.landmarks_fe import LandmarkFrontend
from vgnav.vision.pose_geometry import undistort_points
from vgnav.vision.pose_solvers import PoseSolution, PoseSolver, SolverConfig, solve_landmark_pose


def _stats(x) -> str:
    a = np.asarray(x) * 1e3
    return f"median {np.median(a):7.2f}  mean {a.mean():7.2f}  p95 {np.percentile(a, 95):7.2f}  min {a.min():7.2f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20, help="frames along the approach (default 20)")
    ap.add_argument("--night", action="store_true", help="night scene (lights, blob detector)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    cam_gen = landing_camera(rate_hz=1.0, resolution=(4096, 2160), night=args.night)
    fl = simulate(SimConfig(scenario=Scenario.LANDING, seed=args.seed, duration=140.0),
                  sensors=default_sensors() + (cam_gen,))
    frames = cam_gen.frames(fl)
    gt = groundtruth_trajectory(fl)
    sel = LandmarkSelection.ALL if args.night else LandmarkSelection.CONES
    names, pts = select_landmarks(fl.landmarks.names, landmarks_enu(fl.landmarks, LocalFrame.from_origin(fl.origin)),
                                  sel)
    cfg = ValPipelineConfig().frontend
    if args.night:
        from dataclasses import replace
        cfg = replace(cfg, detector=Detector.BLOBS)  # noqa: PLC0415
    fe = LandmarkFrontend(cfg)
    cam = frames.camera
    rng = np.random.default_rng(args.seed)
    idx = np.linspace(40, 135, args.frames).astype(int)
    t_fe, t_harris, t_cop, t_full, t_ippe, n_m = [], [], [], [], [], []
    n_ok = 0
    print(f"rendering {len(idx)} frames at 4096x2160 ...", flush=True)
    for i in idx:
        gray = frames.gray(int(i))
        t = (frames.stamps_ns[i] - fl.t0_ns) / 1e9
        g = gt.interpolate(np.array([t]))
        q = g.q_wxyz[0]
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        T[:3, 3] = g.p[0] + rng.normal(0, 0.2, 3)
        wTc = T @ frames.body_T_cam
        c0 = time.perf_counter()
        fm = fe.process(gray, cam, wTc, names, pts)
        t_fe.append(time.perf_counter() - c0)
        c0 = time.perf_counter()
        cv2.cornerHarris(np.float32(gray), 3, 3, 0.04)
        t_harris.append(time.perf_counter() - c0)
        n_m.append(fm.n_matched)
        if fm.n_matched >= 4:
            xn = undistort_points(fm.uv_detected, cam.K, cam.dist_coeffs)
            for _ in range(20):
                c0 = time.perf_counter()
                coposit(fm.points_enu, xn)
                t_cop.append(time.perf_counter() - c0)
            down = wTc[:3, :3].T @ np.array([0.0, 0.0, -1.0])
            c0 = time.perf_counter()
            sol = solve_landmark_pose(fm.points_enu, fm.uv_detected, cam.K, cam.dist_coeffs, down_cam=down)
            t_full.append(time.perf_counter() - c0)
            c0 = time.perf_counter()
            solve_landmark_pose(fm.points_enu, fm.uv_detected, cam.K, cam.dist_coeffs,
                                SolverConfig(solver=PoseSolver.IPPE), down_cam=down)
            t_ippe.append(time.perf_counter() - c0)
            n_ok += isinstance(sol, PoseSolution)
    print(f"\nVAL front-end on {len(idx)} frames of 4096x2160 ({'night' if args.night else 'day'}), "
          f"matched landmarks per frame: median {np.median(n_m):.0f}; poses accepted {n_ok}")
    print(f"  detection + matching (windowed):  {_stats(t_fe)}   [issue: <= 30 ms; paper 796 ms]")
    print(f"  full-frame cornerHarris baseline: {_stats(t_harris)}   ratio {np.median(t_harris) / np.median(t_fe):.1f}x")
    if t_cop:
        print(f"  COPOSIT solve (bare):             {_stats(t_cop)}   [issue: <= 0.5 ms; paper 51 ms]")
        print(f"  solve_landmark_pose COPOSIT:      {_stats(t_full)}")
        print(f"  solve_landmark_pose IPPE:         {_stats(t_ippe)}   ratio COPOSIT/IPPE "
              f"{np.median(t_full) / np.median(t_ippe):.2f}")


if __name__ == "__main__":
    main()
