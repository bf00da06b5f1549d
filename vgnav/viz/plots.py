"""PNG plots for the paper-style experiments (matplotlib, object API: no global pyplot state).

Each function writes one PNG and returns its path. Times are seconds since the
first IMU sample; positions world ENU [m].
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from vgnav.io.atomic import atomic_path
from vgnav.trajectory import Trajectory

__all__ = ["plot_detections", "plot_error_bounds", "plot_position_magnitude", "plot_series",
           "plot_trajectories_en"]

AXES = ("East", "North", "Up")


def _save(fig: Figure, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return out


def _err(traj: Trajectory, gt: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    inside = (traj.t >= gt.t[0]) & (traj.t <= gt.t[-1])
    t = traj.t[inside]
    return t, traj.p[inside] - gt.interpolate(t).p, inside


def plot_detections(path: str | Path, t: np.ndarray, counts: Mapping[str, np.ndarray], *,
                    title: str = "Landmark detections per frame") -> Path:
    """Counts over time (the VAL paper's Fig. 21): e.g. detected, predicted, matched."""
    fig = Figure(figsize=(9, 3.6))
    ax = fig.add_subplot()
    for name, y in counts.items():
        ax.step(t, y, where="post", label=name, lw=1.0)
    ax.axhline(4, color="k", ls=":", lw=0.8, label="4 (COPOSIT minimum)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("count")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_position_magnitude(path: str | Path, gt: Trajectory, trajs: Mapping[str, Trajectory], *,
                            title: str = "Position magnitude") -> Path:
    """|p| over time for ground truth and each estimate (the VAL paper's Fig. 29) and |error| below."""
    fig = Figure(figsize=(9, 6))
    ax, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    ax.plot(gt.t, np.linalg.norm(gt.p, axis=1), "k", lw=1.5, label="ground truth")
    for name, tr in trajs.items():
        ax.plot(tr.t, np.linalg.norm(tr.p, axis=1), lw=1.0, label=name)
        t, e, _ = _err(tr, gt)
        ax2.plot(t, np.linalg.norm(e, axis=1), lw=1.0, label=name)
    ax.set_ylabel("|p| [m]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax2.set_ylabel("|error| [m]")
    ax2.set_xlabel("time [s]")
    ax2.set_yscale("log")
    for a in (ax, ax2):
        a.grid(alpha=0.3)
    return _save(fig, path)


def plot_error_bounds(path: str | Path, gt: Trajectory, traj: Trajectory, *, name: str,
                      sigmas: Sequence[float] = (2.0, 3.0), shade: Sequence[tuple[float, float]] = ()) -> Path:
    """Per-axis error with ±k·σ bounds; ``shade`` marks intervals (e.g. no landmarks in view)."""
    fig = Figure(figsize=(9, 7))
    t, e, inside = _err(traj, gt)
    sd = None if traj.cov_p is None else np.sqrt(np.diagonal(traj.cov_p[inside], axis1=1, axis2=2))
    for a in range(3):
        ax = fig.add_subplot(3, 1, a + 1)
        for s0, s1 in shade:
            ax.axvspan(s0, s1, color="0.9", lw=0)
        ax.plot(t, e[:, a], "b", lw=0.9, label="error")
        if sd is not None:
            for k, ls in zip(sigmas, ("--", ":", "-.")):
                ax.plot(t, k * sd[:, a], "r" + ls, lw=0.8, label=f"±{k:g}σ")
                ax.plot(t, -k * sd[:, a], "r" + ls, lw=0.8)
        ax.set_ylabel(f"{AXES[a]} [m]")
        ax.grid(alpha=0.3)
        if a == 0:
            ax.set_title(f"{name}: position error and bounds")
            ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("time [s]")
    return _save(fig, path)


def plot_trajectories_en(path: str | Path, gt: Trajectory | None, trajs: Mapping[str, Trajectory], *,
                         points: Mapping[str, np.ndarray] | None = None, title: str = "Trajectories") -> Path:
    """Top view (East, North), optional labelled point sets (e.g. landmarks)."""
    fig = Figure(figsize=(7, 7))
    ax = fig.add_subplot()
    if gt is not None:
        ax.plot(gt.p[:, 0], gt.p[:, 1], "k", lw=1.5, label="ground truth")
    for name, tr in trajs.items():
        ax.plot(tr.p[:, 0], tr.p[:, 1], lw=1.0, label=name)
    for name, pts in (points or {}).items():
        ax.plot(pts[:, 0], pts[:, 1], "^", ms=4, label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_series(path: str | Path, series: Mapping[str, tuple[np.ndarray, np.ndarray]], *, ylabel: str,
                title: str, logy: bool = False) -> Path:
    """Several (t, y) series on one axis (confidences, errors over time)."""
    fig = Figure(figsize=(9, 3.6))
    ax = fig.add_subplot()
    for name, (t, y) in series.items():
        ax.plot(t, y, lw=0.9, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if logy:
        ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)
