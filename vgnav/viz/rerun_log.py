"""Log estimator comparisons to a Rerun ``.rrd`` file (rerun-sdk 0.41 API).

Entity layout (all times on the ``time`` timeline, seconds since the first IMU sample):

* ``world/groundtruth`` — static path and time-indexed position;
* ``world/<mode>/final`` — static path of the final estimate;
* ``world/<mode>/online`` — time-indexed newest-state position;
* ``world/<mode>/covariance`` — time-indexed 3-sigma position ellipsoids;
* ``errors/<mode>/final``, ``errors/<mode>/online`` — position error norm [m];
* ``bounds/<mode>/<axis>/error|plus3sigma|minus3sigma`` — per-axis error of the
  online estimate (final for batch) with its +-3 sigma bounds [m].

The default blueprint puts a 3D view beside two time-series views.
Bulk data goes through ``send_columns`` (one call per entity).
Rerun quaternions are xyzw.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from vgnav.trajectory import Trajectory

MODE_COLORS = {
    "batch": (31, 119, 180),
    "isam2": (255, 127, 14),
    "fixed-lag": (44, 160, 44),
    "filter": (214, 39, 40),
    "val-ekf": (148, 103, 189),
    "satloc-kf": (140, 86, 75),
}
AXES = ("east", "north", "up")


def blueprint() -> rrb.Blueprint:
    """3D view of the trajectories beside the error and bound plots."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="trajectories"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/errors", name="position error [m]"),
                rrb.TimeSeriesView(origin="/bounds", name="error and ±3σ [m]"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _series(rec: rr.RecordingStream, path: str, t: np.ndarray, y: np.ndarray) -> None:
    ok = np.isfinite(y)
    if ok.any():
        rec.send_columns(path, indexes=[rr.TimeColumn("time", duration=t[ok])],
                         columns=rr.Scalars.columns(scalars=y[ok]))


def _inside(est: Trajectory, gt: Trajectory, tol: float = 1e-6) -> np.ndarray:
    """Samples of ``est`` within GT's time span (with a rounding tolerance [s])."""
    return (est.t >= gt.t[0] - tol) & (est.t <= gt.t[-1] + tol)


def _error(est: Trajectory, gt: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    inside = _inside(est, gt)
    t = est.t[inside]
    return t, est.p[inside] - gt.interpolate(np.clip(t, gt.t[0], gt.t[-1])).p


def _ellipsoids(cov: np.ndarray, k: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """k-sigma half sizes and xyzw quaternions of covariance ellipsoids."""
    from scipy.spatial.transform import Rotation

    w, V = np.linalg.eigh(cov)
    V = V * np.where(np.linalg.det(V) < 0, -1.0, 1.0)[:, None, None]  # proper rotations
    return k * np.sqrt(np.maximum(w, 0.0)), Rotation.from_matrix(V).as_quat()


def open_recording(path: str | Path, *, application_id: str = "vgnav",
                   default_blueprint: rrb.Blueprint | None = None) -> rr.RecordingStream:
    """A recording streaming to ``path`` (ENU world axes logged); close it with :func:`close_recording`."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id)
    rec.save(str(out), default_blueprint=default_blueprint or blueprint())
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # ENU
    return rec


def close_recording(rec: rr.RecordingStream) -> None:
    """Flush and close (the file is complete afterwards)."""
    rec.flush()
    rec.disconnect()


def log_series(rec: rr.RecordingStream, path: str, t: np.ndarray, y: np.ndarray, *, name: str | None = None,
               color=None) -> None:
    """A named scalar time series (NaN samples skipped)."""
    if name is not None or color is not None:
        rec.log(path, rr.SeriesLines(colors=None if color is None else [color],
                                     names=None if name is None else [name]), static=True)
    _series(rec, path, np.asarray(t, float), np.asarray(y, float))


def log_trajectories(rec: rr.RecordingStream, gt: Trajectory | None,
                     results: dict[str, tuple[Trajectory, Trajectory | None]], *, ellipsoid_every: int = 10,
                     sigmas: tuple[float, ...] = (3.0,)) -> None:
    """Trajectories, covariance ellipsoids, error norms and per-axis error with ±k·σ bounds (k in ``sigmas``)."""
    if gt is not None:
        rec.log("world/groundtruth/path", rr.LineStrips3D([gt.p], colors=[(120, 120, 120)]), static=True)
        rec.send_columns("world/groundtruth/position", indexes=[rr.TimeColumn("time", duration=gt.t)],
                         columns=rr.Points3D.columns(positions=gt.p))
    for mode, (final, online) in results.items():
        color = MODE_COLORS.get(mode, (150, 50, 200))
        rec.log(f"world/{mode}/final", rr.LineStrips3D([final.p], colors=[color]), static=True)
        if online is not None:
            rec.send_columns(f"world/{mode}/online", indexes=[rr.TimeColumn("time", duration=online.t)],
                             columns=rr.Points3D.columns(positions=online.p))
        bounded = online if online is not None else final
        if bounded.cov_p is not None:
            sel = np.arange(0, len(bounded), max(1, ellipsoid_every))
            half, quat = _ellipsoids(bounded.cov_p[sel])
            rec.send_columns(f"world/{mode}/covariance", indexes=[rr.TimeColumn("time", duration=bounded.t[sel])],
                             columns=rr.Ellipsoids3D.columns(centers=bounded.p[sel], half_sizes=half,
                                                             quaternions=quat))
        if gt is None:
            continue
        for kind, traj in (("final", final), ("online", online)):
            if traj is None:
                continue
            t, e = _error(traj, gt)
            rec.log(f"errors/{mode}/{kind}", rr.SeriesLines(colors=[color], names=[f"{mode} {kind}"]), static=True)
            _series(rec, f"errors/{mode}/{kind}", t, np.linalg.norm(e, axis=1))
        t, e = _error(bounded, gt)
        if bounded.cov_p is not None:
            inside = _inside(bounded, gt)
            sd = np.sqrt(np.diagonal(bounded.cov_p[inside], axis1=1, axis2=2))
            for a, name in enumerate(AXES):
                base = f"bounds/{mode}/{name}"
                _series(rec, f"{base}/error", t, e[:, a])
                for k in sigmas:
                    tag = f"{k:g}sigma"
                    _series(rec, f"{base}/plus{tag}", t, k * sd[:, a])
                    _series(rec, f"{base}/minus{tag}", t, -k * sd[:, a])


def log_comparison(path: str | Path, gt: Trajectory | None, results: dict[str, tuple[Trajectory, Trajectory | None]],
                   *, ellipsoid_every: int = 10, application_id: str = "vgnav") -> Path:
    """Write an ``.rrd`` comparing estimators with ground truth.

    Args:
        path: output file.
        gt: ground truth (None: trajectories only).
        results: mode name -> (final trajectory, online trajectory or None).
        ellipsoid_every: log a covariance ellipsoid every this many states.
        application_id: Rerun application id.

    Returns:
        The written path.
    """
    rec = open_recording(path, application_id=application_id)
    log_trajectories(rec, gt, results, ellipsoid_every=ellipsoid_every)
    close_recording(rec)
    return Path(path)
