"""Duplicate, frozen and out-of-IMU-span position fixes (faults B2, B9d; docs/faults.md)."""

from __future__ import annotations

import math
from typing import Any, Sequence, TypeVar

import numpy as np

from vgnav.estimation.health import FaultEvent


F = TypeVar("F")


# ============================================================ duplicate / frozen fixes

#: Two positions are "the same" when they differ by at most this, relative to max(1 m, |p|).
DUPLICATE_RTOL = 1e-9
#: Two capture times are "the same" when they differ by at most this [s] (1 ns, the file resolution).
DUPLICATE_TIME_TOL_S = 1e-9


def _same_position(a: np.ndarray, b: np.ndarray, rtol: float) -> bool:
    scale = max(1.0, float(np.max(np.abs(a))), float(np.max(np.abs(b))))
    return bool(np.max(np.abs(a - b)) <= rtol * scale)


def _arrival(f: Any) -> float:
    a = getattr(f, "arrival", None)
    return float(f.t) if a is None else float(a)


def _times_text(times: Sequence[float], limit: int = 5) -> str:
    u = sorted(set(round(float(x), 6) for x in times))
    s = ", ".join(f"{x:.3f}" for x in u[:limit])
    return s + (f", ... ({len(u)} in all)" if len(u) > limit else "")


def drop_duplicate_fixes(fixes: Sequence[F], *, rtol: float = DUPLICATE_RTOL,
                         time_tol_s: float = DUPLICATE_TIME_TOL_S) -> tuple[list[F], FaultEvent | None]:
    """Drop fixes that repeat an earlier fix: same capture time and same position.

    Rule: fix *j* is a duplicate of fix *i* when ``|t_j - t_i| <= time_tol_s`` (1 ns: the
    stamps' resolution) and every coordinate of ``p_world`` agrees within
    ``rtol * max(1 m, |p|_inf)`` (1e-9: far below any receiver noise, far above float
    round-off of a copied row). Of each set of duplicates the fix that arrives first is
    kept (ties: the first in the list); covariances, lever arms and arrivals of the
    others are ignored. The kept fixes come back in their input order.

    Why: the estimator treats every fix as independent information. Case B2 (one fix
    written 10 times) counted one measurement as ten: NEES 0.87 -> 7.9.

    Not a duplicate (kept): two fixes at the same time with *different* positions (two
    receivers, or a conflicting source: the gate / robust kernel deals with those), and
    the same position at *different* times (a frozen receiver or a hovering vehicle:
    see :func:`find_frozen_fixes`, which only reports). What breaks it: a source that
    re-sends a fix with a re-rounded position (e.g. through a lat/lon text format with
    fewer digits) differs by more than 1e-9 and is not caught.

    Args:
        fixes: objects with ``t`` [s] and ``p_world`` (3,) [m] (:class:`PositionFix`);
            an ``arrival`` attribute is used when present.
    Returns:
        ``(kept, event)``; event: kind ``duplicate_fix`` over the capture times of the
        dropped fixes (first to last), count = fixes dropped; None when none was dropped.
    """
    n = len(fixes)
    if n < 2:
        return list(fixes), None
    t = np.array([float(f.t) for f in fixes])
    p = np.array([np.asarray(f.p_world, float).reshape(3) for f in fixes])
    arr = np.array([_arrival(f) for f in fixes])
    order = np.lexsort((np.arange(n), arr, t))  # by t, then arrival, then input position
    dropped = np.zeros(n, bool)
    for a in range(n):
        i = order[a]
        b = a - 1
        while b >= 0 and t[i] - t[order[b]] <= time_tol_s:
            j = order[b]
            if not dropped[j] and _same_position(p[i], p[j], rtol):
                dropped[i] = True
                break
            b -= 1
    if not dropped.any():
        return list(fixes), None
    kept = [f for f, d in zip(fixes, dropped) if not d]
    td = t[dropped]
    nd = int(dropped.sum())
    ev = FaultEvent(kind="duplicate_fix", t_start=float(td.min()), t_end=float(td.max()), count=nd,
                    detail=f"{nd} duplicate fix(es) dropped (same capture time and position as an "
                           f"earlier fix) at t = {_times_text(td)} s")
    return kept, ev


def find_frozen_fixes(fixes: Sequence[Any], *, min_run: int = 3,
                      rtol: float = DUPLICATE_RTOL) -> FaultEvent | None:
    """Report runs of ``min_run`` or more consecutive fixes (capture order) at distinct
    times with bit-identical positions (within ``rtol``, as :func:`drop_duplicate_fixes`).

    Report only, nothing is dropped: a receiver that froze and repeats its last solution
    looks exactly like a hovering vehicle whose receiver quantises its output (or a
    deterministic map matcher on identical frames). Telling them apart needs the vehicle's
    motion; the driver may down-weight the run when its own estimate says the vehicle moved
    by more than the fix sigma. Call it on the fixes :func:`drop_duplicate_fixes` kept.

    Returns:
        kind ``fix_frozen`` from the first to the last fix of the runs, count = fixes in
        runs; None when there is no run.
    """
    if min_run < 2:
        raise ValueError("min_run must be >= 2")
    fs = sorted(fixes, key=lambda f: float(f.t))
    runs: list[list[float]] = []
    cur: list[float] = []
    prev_p: np.ndarray | None = None
    prev_t = -math.inf
    for f in fs:
        tf = float(f.t)
        pf = np.asarray(f.p_world, float).reshape(3)
        if prev_p is not None and tf - prev_t > DUPLICATE_TIME_TOL_S and _same_position(pf, prev_p, rtol):
            cur.append(tf)
        else:
            if len(cur) >= min_run:
                runs.append(cur)
            cur = [tf]
        prev_p, prev_t = pf, tf
    if len(cur) >= min_run:
        runs.append(cur)
    if not runs:
        return None
    count = sum(len(r) for r in runs)
    return FaultEvent(kind="fix_frozen", t_start=runs[0][0], t_end=runs[-1][-1], count=count,
                      detail=f"{len(runs)} run(s) of identical fix positions at distinct times "
                             f"({count} fixes, longest {max(len(r) for r in runs)}), from t = "
                             f"{runs[0][0]:.3f} s; kept (a frozen receiver or a hovering vehicle)")


# ============================================================ fixes outside the IMU span

def split_fixes_outside(fixes: Sequence[F], t_imu_first: float,
                        t_imu_last: float) -> tuple[list[F], FaultEvent | None]:
    """Keep the fixes captured within ``[t_imu_first, t_imu_last]``; skip and count the others.

    Rule: a fix whose capture time ``t`` is before the first or after the last IMU sample
    cannot be attached to a state (there is no IMU to predict to it); case B9d (two fixes
    1 and 2 s before the first IMU sample) crashed with "IMU buffer [0.0, 3.485] does not
    cover [-2.0, -1.0]". Bounds are inclusive; no tolerance (the timeline needs the IMU to
    cover the capture time exactly).

    Returns:
        ``(inside, event)`` with ``inside`` in input order; event: kind ``fix_outside_imu``
        from the earliest to the latest skipped capture time (with skips at *both* ends
        that interval spans the flight: the detail gives the count on each side), count =
        fixes skipped; None when every fix is inside.
    """
    lo, hi = float(t_imu_first), float(t_imu_last)
    if not hi >= lo:
        raise ValueError(f"t_imu_last ({hi}) must be >= t_imu_first ({lo})")
    inside: list[F] = []
    before: list[float] = []
    after: list[float] = []
    for f in fixes:
        tf = float(f.t)
        if tf < lo:
            before.append(tf)
        elif tf > hi:
            after.append(tf)
        else:
            inside.append(f)
    skipped = before + after
    if not skipped:
        return inside, None
    ev = FaultEvent(kind="fix_outside_imu", t_start=min(skipped), t_end=max(skipped), count=len(skipped),
                    detail=f"{len(skipped)} fix(es) captured outside the IMU span [{lo:.3f}, {hi:.3f}] s "
                           f"skipped ({len(before)} before, {len(after)} after; t = {_times_text(skipped)} s)")
    return inside, ev
