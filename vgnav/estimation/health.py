"""Health flags of an estimate, computed without ground truth.

Every output state carries a set of flags from a fixed vocabulary
(:class:`HealthFlag`; the faults work adds ``fault_<kind>`` entries) and the time
since it was last aided by an absolute measurement. Inputs are only what the
estimator itself knows: the capture times of the absolute measurements it used
(position fixes, landmark poses), the innovations of the fixes against its own
prediction (normalised innovation squared, NIS), its yaw standard deviation and
whether its covariance is positive definite.

Rules (each threshold is a :class:`HealthConfig` field, documented in
docs/estimation.md, "Health flags"):

* ``aided`` / ``dead_reckoning``: a state is aided when an absolute measurement lies
  within the *aiding window* of it — online: the newest one captured before it;
  final (smoothed): the nearest one on either side. The window is
  ``max(min_aided_window, dead_reckoning_factor x median interval of the aiding
  measurements)``, so a flight with one fix every 15 s is not called dead reckoning
  between its fixes, while a fix outage of several intervals is.
* ``init``: from the start until the yaw standard deviation first drops below
  ``yaw_sigma_init_deg`` (heading not yet known).
* ``inconsistent``: the covariance is not positive definite (or not finite), or the
  mean NIS of the last ``nis_window`` fixes exceeds its chi-square bound at
  ``nis_quantile`` (the estimator's errors are larger than it believes).
* ``reset``: the state lies within ``reset_window`` after a reset of the estimator
  (an incremental solution that diverged and was re-solved; a reset to the fixes).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np


class HealthFlag(Enum):
    """The fixed vocabulary of health flags (``fault_<kind>`` flags extend it)."""

    INIT = "init"
    AIDED = "aided"
    DEAD_RECKONING = "dead_reckoning"
    RESET = "reset"
    INCONSISTENT = "inconsistent"


#: Flags in the order they are written (``|``-joined) and counted.
VOCABULARY: tuple[str, ...] = tuple(f.value for f in HealthFlag)


@dataclass(frozen=True)
class HealthConfig:
    """Thresholds of the health flags.

    Attributes:
        dead_reckoning_factor: aiding window in median aiding intervals.
        min_aided_window: smallest aiding window [s].
        yaw_sigma_init_deg: yaw sigma below which the heading counts as known [deg].
        nis_window: number of recent fixes whose mean NIS is tested.
        nis_quantile: chi-square quantile of that test.
        reset_window: states up to this long after a reset carry the ``reset`` flag [s].
    """

    dead_reckoning_factor: float = 3.0
    min_aided_window: float = 2.0
    yaw_sigma_init_deg: float = 5.0
    nis_window: int = 10
    nis_quantile: float = 0.999
    reset_window: float = 2.0


@dataclass(frozen=True)
class FaultEvent:
    """A detected fault: every state in [t_start, t_end] carries ``fault_<kind>``.

    Attributes:
        kind: short lower-case name (``imu_clip``, ``imu_gap``, ``baro``, ``time_offset``, ...).
        t_start, t_end: the affected interval on the estimator clock [s] (t_end >= t_start).
        count: how many samples / measurements it concerns.
        detail: one human-readable line (what was seen, what was done).
    """

    kind: str
    t_start: float
    t_end: float
    count: int = 1
    detail: str = ""

    @property
    def flag(self) -> str:
        """The health flag this fault sets."""
        return f"fault_{self.kind}"


@dataclass(frozen=True)
class Innovation:
    """One measurement's innovation against the estimator's prediction at its capture time.

    Attributes:
        t: capture time [s]. arrival: when it was applied [s].
        sensor: which stream (``fix0``, ``landmarks``, ...).
        norm: |z - prediction| [m].
        nis: innovation^T S^-1 innovation, S = predicted covariance + measurement covariance.
        dof: dimension of the innovation.
        accepted: whether it was used (False: rejected by a gate).
    """

    t: float
    arrival: float
    sensor: str
    norm: float
    nis: float
    dof: int
    accepted: bool = True


@dataclass(frozen=True)
class HealthTrack:
    """Flags of each state of one trajectory.

    Attributes:
        t: (N,) state times [s], as the trajectory's.
        flags: per state, the set of flags (values of :data:`VOCABULARY`).
        seconds_unaided: (N,) time since (online) / to the nearest (final) aiding measurement [s];
            inf when there was none.
    """

    t: np.ndarray
    flags: tuple[frozenset[str], ...]
    seconds_unaided: np.ndarray

    def counts(self) -> dict[str, int]:
        """Number of states carrying each flag (every vocabulary entry listed)."""
        out = {k: 0 for k in VOCABULARY}
        for f in self.flags:
            for k in f:
                out[k] = out.get(k, 0) + 1
        return out

    def any_flag(self, flag: str) -> bool:
        """True when at least one state carries ``flag``."""
        return any(flag in f for f in self.flags)


def aiding_window(aid_times: np.ndarray, cfg: HealthConfig = HealthConfig()) -> float:
    """The aiding window [s] for absolute measurements captured at ``aid_times``."""
    t = np.unique(np.asarray(aid_times, float))
    if t.size < 2:
        return cfg.min_aided_window
    return max(cfg.min_aided_window, cfg.dead_reckoning_factor * float(np.median(np.diff(t))))


def seconds_unaided(t_states: np.ndarray, aid_times: np.ndarray, *, causal: bool) -> np.ndarray:
    """Time from the newest aiding before each state (causal) or to the nearest one (not causal) [s]."""
    t = np.asarray(t_states, float)
    a = np.unique(np.asarray(aid_times, float))
    out = np.full(t.shape, np.inf)
    if a.size == 0:
        return out
    k = np.searchsorted(a, t, side="right")  # a[k-1] <= t < a[k]
    before = np.where(k > 0, t - a[np.maximum(k - 1, 0)], np.inf)
    if causal:
        return before
    after = np.where(k < a.size, a[np.minimum(k, a.size - 1)] - t, np.inf)
    return np.minimum(before, after)


def nis_bound(window: int, dof: int, quantile: float) -> float:
    """Upper bound of the mean NIS of ``window`` consistent innovations of ``dof`` each."""
    from scipy.special import gammaincinv  # chi2.ppf(q, k) = 2 P^-1(k/2, q), without importing scipy.stats

    return float(2.0 * gammaincinv(0.5 * window * dof, quantile) / window)


def inconsistent_after(innovations: list[Innovation] | tuple[Innovation, ...], t_states: np.ndarray,
                       cfg: HealthConfig = HealthConfig(), *, causal: bool = True) -> np.ndarray:
    """(N,) bool: the mean NIS of the last ``nis_window`` accepted innovations is over its bound.

    Causal: each state sees the innovations applied (arrival) up to its time; not causal:
    the window is centred on the state (a smoothed state is judged by the fixes around it).
    """
    t = np.asarray(t_states, float)
    acc = [m for m in innovations if m.accepted and np.isfinite(m.nis)]
    out = np.zeros(t.shape, bool)
    n = cfg.nis_window
    if len(acc) < n:
        return out
    key = np.array([m.arrival if causal else m.t for m in acc])
    order = np.argsort(key, kind="stable")
    key = key[order]
    nis = np.array([acc[i].nis for i in order])
    dof = int(max(m.dof for m in acc))
    bound = nis_bound(n, dof, cfg.nis_quantile)
    csum = np.r_[0.0, np.cumsum(nis)]
    mean = (csum[n:] - csum[:-n]) / n           # mean over innovations [j, j + n)
    bad_windows = mean > bound                  # window j ends at innovation j + n - 1
    if causal:
        k = np.searchsorted(key, t, side="right")  # innovations applied by t: [0, k)
        j = k - n
        ok = j >= 0
        out[ok] = bad_windows[j[ok]]
    else:
        k = np.searchsorted(key, t)
        j = np.clip(k - n // 2, 0, bad_windows.size - 1)
        out = bad_windows[j]
    return out


def health_track(t_states: np.ndarray, aid_times: np.ndarray, *, causal: bool,
                 yaw_sigma: np.ndarray | None = None, cov_ok: np.ndarray | None = None,
                 innovations: tuple[Innovation, ...] = (), cfg: HealthConfig = HealthConfig(),
                 last_aid: np.ndarray | None = None, faults: tuple[FaultEvent, ...] = (),
                 resets: tuple[float, ...] = ()) -> HealthTrack:
    """Flags of each state of a trajectory (see the module docstring for the rules).

    Args:
        t_states: (N,) state times [s].
        aid_times: capture times of the absolute measurements used [s].
        causal: online estimate (True) or final / smoothed (False).
        yaw_sigma: (N,) yaw standard deviation [rad] per state (None: not known, no ``init`` flag).
        cov_ok: (N,) whether each state's covariance is finite and positive definite (None: not checked).
        innovations: the fixes' innovations (NIS consistency).
        cfg: thresholds.
        last_aid: (N,) online only: capture time of the newest aiding measurement the
            estimator had *applied* when it produced each state [s] (-inf: none); a delayed
            fix counts from its arrival on. None: from ``aid_times`` alone.
        faults: detected faults; states inside an event's interval (widened to the
            nearest state on each side, so a fault between two states still marks them)
            carry its ``fault_<kind>`` flag.
        resets: times of estimator resets [s]; states in [t, t + reset_window] carry ``reset``.
    """
    t = np.asarray(t_states, float)
    if last_aid is not None:
        unaided = t - np.asarray(last_aid, float)
    else:
        unaided = seconds_unaided(t, aid_times, causal=causal)
    window = aiding_window(aid_times, cfg)
    bad_nis = inconsistent_after(innovations, t, cfg, causal=causal)
    init = np.zeros(t.shape, bool)
    if yaw_sigma is not None and t.size:
        ys = np.asarray(yaw_sigma, float)
        known = np.isfinite(ys) & (ys < np.radians(cfg.yaw_sigma_init_deg))
        first = int(np.argmax(known)) if known.any() else t.size
        init[:first] = True
    bad_cov = np.zeros(t.shape, bool) if cov_ok is None else ~np.asarray(cov_ok, bool)
    fault_flags: list[set[str]] = [set() for _ in range(t.size)]
    for ev in faults:
        if t.size == 0:
            break
        lo = max(int(np.searchsorted(t, ev.t_start, side="right")) - 1, 0)
        hi = min(int(np.searchsorted(t, ev.t_end, side="left")), t.size - 1)
        for k in range(lo, hi + 1):
            fault_flags[k].add(ev.flag)
    flags = []
    for k in range(t.size):
        f = {HealthFlag.AIDED.value if unaided[k] <= window else HealthFlag.DEAD_RECKONING.value}
        if init[k]:
            f.add(HealthFlag.INIT.value)
        if bad_cov[k] or bad_nis[k]:
            f.add(HealthFlag.INCONSISTENT.value)
        if any(0.0 <= t[k] - tr <= cfg.reset_window for tr in resets):
            f.add(HealthFlag.RESET.value)
        f |= fault_flags[k]
        flags.append(frozenset(f))
    return HealthTrack(t=t, flags=tuple(flags), seconds_unaided=unaided)


def covariance_ok(cov: np.ndarray | None) -> bool:
    """True for a finite, symmetric positive-definite matrix (None counts as unknown: True)."""
    if cov is None:
        return True
    c = np.asarray(cov, float)
    if not np.all(np.isfinite(c)):
        return False
    try:
        return bool(np.linalg.eigvalsh(0.5 * (c + c.T)).min() > 0.0)
    except np.linalg.LinAlgError:
        return False


def format_flags(flags: frozenset[str]) -> str:
    """``|``-joined flags in vocabulary order (unknown ``fault_*`` flags after, sorted)."""
    known = [k for k in VOCABULARY if k in flags]
    return "|".join(known + sorted(f for f in flags if f not in VOCABULARY))
