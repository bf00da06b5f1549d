"""GNSS denial on a recorded flight: ``vgnav run --deny A:B`` (and ``--fix-until S``).

A denial window ``(A, B)`` on the estimator clock (float seconds since the flight's
first IMU sample, the clock of ``--fix-until``) withholds every absolute position fix
(:class:`~vgnav.estimation.measurements.PositionFix`, i.e. ``fix0``) whose *capture* time
lies in ``[A, B)``. Several windows and ``--fix-until`` add up: a fix is withheld when any
of them covers it. The withheld fixes are kept: they are the reference of the
"error while denied" metrics (:func:`denied_errors`), the only truth a real log has for
the gap. Other measurements (barometer, magnetometer, camera layers) are untouched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from vgnav.estimation.driver import MeasurementStream
from vgnav.estimation.measurements import PositionFix

Window = tuple[float, float]


def check_windows(windows) -> tuple[Window, ...]:
    """``windows`` as sorted ``(A, B)`` float pairs.

    Raises:
        ValueError: a window that is not two finite numbers with 0 <= A < B.
    """
    out = []
    for w in windows:
        try:
            a, b = (float(x) for x in w)
        except (TypeError, ValueError):
            raise ValueError(f"deny window: expected (A, B) seconds, got {w!r}") from None
        if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b):
            raise ValueError(f"deny window: expected finite seconds with 0 <= A < B, got ({a!r}, {b!r})")
        out.append((a, b))
    return tuple(sorted(out))


def withheld_mask(t: np.ndarray, windows: tuple[Window, ...], fix_until: float | None = None) -> np.ndarray:
    """True where a capture time ``t`` [s] lies in a window ``[A, B)`` or at/after ``fix_until``."""
    t = np.asarray(t, float)
    m = np.zeros(t.shape, bool)
    for a, b in windows:
        m |= (t >= a) & (t < b)
    if fix_until is not None:
        m |= t >= fix_until
    return m


@dataclass(frozen=True)
class Withheld:
    """The fixes a denial withheld (estimator clock).

    Attributes:
        t: (N,) capture times [s]. p: (N, 3) positions, world ENU [m].
        windows: the ``--deny`` windows [s]; fix_until: ``--fix-until`` [s] or None.
    """

    t: np.ndarray
    p: np.ndarray
    windows: tuple[Window, ...] = ()
    fix_until: float | None = None

    def __len__(self) -> int:
        return int(self.t.size)


def deny_fixes(stream: MeasurementStream, windows: tuple[Window, ...]) -> MeasurementStream:
    """``stream`` without the position fixes captured in any window (``--fix-until`` is
    applied earlier, by :func:`~vgnav.estimation.stream.flight_stream`)."""
    windows = check_windows(windows)
    if not windows:
        return stream
    keep = tuple(m for m in stream.measurements
                 if not (isinstance(m, PositionFix) and withheld_mask(np.array([m.t]), windows)[0]))
    return replace(stream, measurements=keep)


def withheld_fixes(flight, windows: tuple[Window, ...], fix_until: float | None = None) -> Withheld:
    """The fixes of ``flight`` (``fix0``) that the windows and ``fix_until`` withhold, on the
    estimator clock (capture times [s] since the first IMU sample, ENU positions [m])."""
    from vgnav.flight import ns_to_s

    windows = check_windows(windows)
    fx = flight.fix
    if fx is None or (not windows and fix_until is None):
        return Withheld(t=np.zeros(0), p=np.zeros((0, 3)), windows=windows, fix_until=fix_until)
    t = ns_to_s(fx.stamps_ns, flight.t0_ns)
    m = withheld_mask(t, windows, fix_until)
    return Withheld(t=np.asarray(t, float)[m], p=np.asarray(fx.position, float).reshape(-1, 3)[m],
                    windows=windows, fix_until=fix_until)


def _errors_at(traj, t: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(3-D error norms, horizontal error norms) of ``traj``'s linearly interpolated position
    at the reference times inside its span; None when none is inside."""
    if traj is None or len(traj.t) < 2 or t.size == 0:
        return None
    inside = (t >= traj.t[0]) & (t <= traj.t[-1])
    if not inside.any():
        return None
    est = np.column_stack([np.interp(t[inside], traj.t, traj.p[:, k]) for k in range(3)])
    e = est - p[inside]
    return np.linalg.norm(e, axis=1), np.linalg.norm(e[:, :2], axis=1)


def _stats(err: tuple[np.ndarray, np.ndarray] | None) -> dict | None:
    if err is None:
        return None
    n3, nh = err
    return {"n": int(n3.size), "rmse": float(np.sqrt(np.mean(n3 ** 2))), "max": float(n3.max()),
            "rmse_horizontal": float(np.sqrt(np.mean(nh ** 2))), "max_horizontal": float(nh.max())}


def denied_errors(traj, ref: Withheld) -> dict | None:
    """Position error of ``traj`` (a :class:`~vgnav.trajectory.Trajectory` on the estimator
    clock) at the withheld fixes: RMSE and max [m], 3-D and horizontal, over all of them
    (``all``) and per window (``windows``: one entry per ``--deny`` window, then one for
    ``--fix-until``). The estimate is interpolated linearly at each fix's capture time;
    fixes outside its span are not counted. None without withheld fixes."""
    if ref is None or len(ref) == 0:
        return None
    per = []
    spans = [(a, b, f"{a:g}:{b:g}") for a, b in ref.windows]
    if ref.fix_until is not None:
        spans.append((ref.fix_until, math.inf, f"fix-until {ref.fix_until:g}"))
    for a, b, label in spans:
        sel = (ref.t >= a) & (ref.t < b)
        per.append({"window": label, "start_s": a, "end_s": None if math.isinf(b) else b,
                    "withheld": int(sel.sum()), **(_stats(_errors_at(traj, ref.t[sel], ref.p[sel])) or {})})
    return {"all": _stats(_errors_at(traj, ref.t, ref.p)), "windows": per}
