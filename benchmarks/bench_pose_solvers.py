"""Timing of the landmark pose solvers on the AFRC helipad geometry (prints figures, no assertions).

Views: random approach cameras (slant range 60-400 m, elevation 5-40 deg,
azimuth uniform, looking at the helipad within +-3 m) of the 20 AFRC
landmarks (ENU about the helipad centre), 1280x720 pixels, f = 700 px, radtan
distortion, 1 px Gaussian pixel noise; only views seeing all 20 landmarks are
kept. The "12 points" rows use a random, well-conditioned 12-landmark subset per
view. Every call is timed alone (``time.perf_counter``) and the solvers are
interleaved call by call, so that load from other processes hits them alike;
the COPOSIT/IPPE ratio is measured in the same process on the same inputs.

Two levels:

* ``core``: the bare algorithm on undistorted normalised points --
  ``vgnav.vision.coposit.coposit`` (both branches), ``cv2.solvePnPGeneric``
  with ``SOLVEPNP_IPPE`` / ``SOLVEPNP_SQPNP``, ``pycolmap.estimate_absolute_pose``
  (LO-RANSAC);
* ``full``: ``vgnav.vision.pose_solvers.solve_landmark_pose`` with the default
  :class:`SolverConfig` (undistortion, conditioning check, candidates, one LM
  refinement, gravity choice, residual gates, covariance).

Run: ``PYTHONPATH=. python benchmarks/bench_pose_solvers.py [--views 200] [--repeat 5] [--seed 1]``.
"""

from __future__ import annotations

import os

# Tiny arrays: threaded BLAS only adds hand-off latency. Must precede the numpy import.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from importlib import metadata  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pycolmap  # noqa: E402

from vgnav.geo import LocalFrame  # noqa: E402
from vgnav.landmarks import afrc_helipad_centre, afrc_landmarks, landmarks_enu  # noqa: E402
from vgnav.vision.coposit import coposit, plane_frame  # noqa: E402
from vgnav.vision.pose_solvers import (  # noqa: E402
    PoseSolution,
    PoseSolver,
    SolverConfig,
    project_points,
    solve_landmark_pose,
    undistort_points,
)

W_PX, H_PX, F_PX = 1280, 720, 700.0
K = np.array([[F_PX, 0.0, 639.5], [0.0, F_PX, 359.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.05, 0.01, 1e-4, -1e-4])


def look_at(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """world_T_cam (OpenCV axes) at ``pos`` looking at ``target``, no roll."""
    z = target - pos
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = pos
    return T


def make_views(n: int, n_points: int, rng: np.random.Generator):
    """(world points, distorted pixels, normalised points, down_cam) of ``n`` views."""
    W = landmarks_enu(afrc_landmarks(), LocalFrame.from_origin(afrc_helipad_centre()))
    views = []
    while len(views) < n:
        r, e, a = rng.uniform(60.0, 400.0), np.radians(rng.uniform(5.0, 40.0)), rng.uniform(0, 2 * np.pi)
        pos = r * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        wTc = look_at(pos, rng.normal(0.0, 3.0, 3) * [1.0, 1.0, 0.0])
        uv = project_points(np.linalg.inv(wTc), W, K, DIST)
        if not np.all((uv[:, 0] > 0) & (uv[:, 0] < W_PX) & (uv[:, 1] > 0) & (uv[:, 1] < H_PX)):
            continue
        idx = np.arange(W.shape[0])
        if n_points < W.shape[0]:
            idx = np.sort(rng.choice(W.shape[0], n_points, replace=False))
            if plane_frame(W[idx]).conditioning < 0.2:
                continue
        z = uv[idx] + rng.normal(scale=1.0, size=(idx.size, 2))
        views.append((np.ascontiguousarray(W[idx]), z, undistort_points(z, K, DIST),
                      wTc[:3, :3].T @ np.array([0.0, 0.0, -1.0])))
    return views


def core_calls():
    """name -> f(view) for the bare algorithms."""
    eye = np.eye(3)
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=2, height=2, params=[F_PX, 0.0, 0.0])
    opts = pycolmap.AbsolutePoseEstimationOptions()
    opts.ransac.max_error = 7.5
    opts.ransac.random_seed = 0

    def cv_solver(flag):
        return lambda v: cv2.solvePnPGeneric(v[0], v[2].reshape(-1, 1, 2), eye, None, flags=flag)

    return {
        "COPOSIT": lambda v: coposit(v[0], v[2]),
        "IPPE": cv_solver(cv2.SOLVEPNP_IPPE),
        "SQPNP": cv_solver(cv2.SOLVEPNP_SQPNP),
        "PYCOLMAP": lambda v: pycolmap.estimate_absolute_pose(v[2] * F_PX, v[0], cam, opts),
    }


def full_calls():
    """name -> f(view) for solve_landmark_pose with each solver (default config)."""
    out = {}
    for s in PoseSolver:
        cfg = SolverConfig(solver=s)
        out[s.name] = (lambda c: lambda v: solve_landmark_pose(v[0], v[1], K, DIST, c, down_cam=v[3]))(cfg)
    return out


def time_interleaved(calls: dict, views: list, repeat: int) -> dict[str, np.ndarray]:
    """Per-call times [s] of every function on every view, interleaved call by call."""
    for f in calls.values():            # warm-up (imports, caches)
        for v in views[:5]:
            f(v)
    times = {k: [] for k in calls}
    clock = time.perf_counter
    for _ in range(repeat):
        for v in views:
            for k, f in calls.items():
                t0 = clock()
                f(v)
                times[k].append(clock() - t0)
    return {k: np.asarray(t) for k, t in times.items()}


def report(level: str, n_points: int, times: dict[str, np.ndarray]) -> None:
    print(f"\n{level}, {n_points} points   median / mean / p95 [us]")
    for k, t in times.items():
        us = t * 1e6
        print(f"  {k:9s} {np.median(us):8.1f} {np.mean(us):8.1f} {np.percentile(us, 95):8.1f}")
    r = np.median(times["COPOSIT"]) / np.median(times["IPPE"])
    print(f"  COPOSIT/IPPE median ratio: {r:.2f}")


def sanity(views: list) -> None:
    """Every default full solve gives a pose (a benchmark of failures would mean nothing)."""
    bad = sum(not isinstance(solve_landmark_pose(v[0], v[1], K, DIST, down_cam=v[3]), PoseSolution)
              for v in views)
    if bad:
        print(f"  warning: {bad} of {len(views)} views gave no pose")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=200, help="random views per point count (default 200)")
    ap.add_argument("--repeat", type=int, default=5, help="passes over the views (default 5)")
    ap.add_argument("--seed", type=int, default=1, help="view/noise seed (default 1)")
    args = ap.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}, "
          f"pycolmap {metadata.version('pycolmap')}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")
    rng = np.random.default_rng(args.seed)
    for n_points in (12, 20):
        views = make_views(args.views, n_points, rng)
        sanity(views)
        report("core", n_points, time_interleaved(core_calls(), views, args.repeat))
        report("full solve_landmark_pose", n_points,
               time_interleaved(full_calls(), views, max(1, args.repeat // 2)))


if __name__ == "__main__":
    main()
