"""Chi-square innovation gate with a PX4-style timeout reset (docs/faults.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from vgnav.estimation.health import FaultEvent, Innovation


# ============================================================ innovation gate and reset

@dataclass(frozen=True)
class Decision:
    """What to do with one fix.

    Attributes:
        accept: use it (False: rejected by the gate).
        reset: reset position and velocity to it (implies ``accept``).
        gate: the NIS threshold it was tested against.
        rejected_for_s: time since the last accepted fix while fixes are being rejected
            (0 when this one is accepted without a reset) [s].
    """

    accept: bool
    reset: bool
    gate: float
    rejected_for_s: float


class ResetMonitor:
    """Chi-square innovation gate for fixes with a PX4-EKF2-style timeout reset.

    Rule: a fix is rejected when its NIS exceeds the ``gate_quantile`` (0.999) quantile of
    chi-square(dof) (non-finite NIS: rejected); when a fix is rejected, at least
    ``min_rejected`` (2) fixes in a row have been rejected, and no fix has been accepted
    for ``reset_after_s`` (5 s; counted from the first fix seen when none has been
    accepted yet), the monitor answers ``reset=True, accept=True``: the driver resets
    position and velocity to this fix (new prior, covariance from the fix) and gating
    resumes against the reset estimate. Like EKF2 (docs/faults.md cites the source), the
    clock is the time since the last *accepted* fix, so fixes that resume after an outage
    and are rejected reset at the second of them.

    No starvation: while fixes keep arriving, the first rejected fix that comes at least
    ``reset_after_s`` after the last accepted one resets (or the next one, when it is the
    first of its run), so fixes are never rejected for longer than ``reset_after_s`` plus
    one fix interval (two for sparse streams).

    Pass ``t`` on a monotone clock (the fix's arrival time, or its capture time when fixes
    are processed in capture order).

    Attributes:
        resets: times of the resets (the driver sets the ``reset`` health flag from them).
    """

    def __init__(self, *, gate_quantile: float = 0.999, reset_after_s: float = 5.0, min_rejected: int = 2) -> None:
        if not (0.0 < gate_quantile < 1.0):
            raise ValueError("gate_quantile must be in (0, 1)")
        if not (math.isfinite(reset_after_s) and reset_after_s >= 0):
            raise ValueError("reset_after_s must be >= 0")
        if min_rejected < 1:
            raise ValueError("min_rejected must be >= 1")
        self.gate_quantile = float(gate_quantile)
        self.reset_after_s = float(reset_after_s)
        self.min_rejected = int(min_rejected)
        self.resets: list[float] = []
        self._gates: dict[int, float] = {}
        self._t_ok: float | None = None      # last accepted fix (or the first fix seen)
        self._streak: list[float] = []        # times of the current run of rejected fixes
        self._events: list[FaultEvent] = []

    def gate(self, dof: int) -> float:
        """NIS threshold for an innovation of ``dof`` dimensions."""
        g = self._gates.get(int(dof))
        if g is None:
            if int(dof) < 1:
                raise ValueError("dof must be >= 1")
            from scipy.stats import chi2
            g = self._gates[int(dof)] = float(chi2.ppf(self.gate_quantile, int(dof)))
        return g

    def _close(self, t_end: float, how: str) -> None:
        if self._streak:
            n = len(self._streak)
            self._events.append(FaultEvent(kind="fix_rejected", t_start=self._streak[0], t_end=t_end, count=n,
                                           detail=f"{n} fix(es) rejected by the chi-square gate "
                                                  f"(q = {self.gate_quantile:g}); {how}"))
            self._streak = []

    def update(self, t: float, nis: float, dof: int = 3) -> Decision:
        """Gate one fix with normalised innovation squared ``nis`` of ``dof`` dimensions."""
        t = float(t)
        g = self.gate(dof)
        if self._t_ok is None:
            self._t_ok = t
        if math.isfinite(nis) and nis <= g:
            self._close(self._streak[-1] if self._streak else t, f"accepted again at t = {t:.3f} s")
            self._t_ok = t
            return Decision(accept=True, reset=False, gate=g, rejected_for_s=0.0)
        self._streak.append(t)
        waited = t - self._t_ok
        if waited >= self.reset_after_s and len(self._streak) >= self.min_rejected:
            self._close(t, f"no fix accepted for {waited:.2f} s: reset to the fix at t = {t:.3f} s")
            self.resets.append(t)
            self._t_ok = t
            return Decision(accept=True, reset=True, gate=g, rejected_for_s=waited)
        return Decision(accept=False, reset=False, gate=g, rejected_for_s=waited)

    def update_innovation(self, inn: Innovation) -> Decision:
        """:meth:`update` with an :class:`~vgnav.estimation.health.Innovation` (its arrival, NIS, dof)."""
        t = inn.arrival if inn.arrival is not None and math.isfinite(inn.arrival) else inn.t
        return self.update(t, inn.nis, inn.dof)

    def events(self) -> tuple[FaultEvent, ...]:
        """Kind ``fix_rejected`` per run of rejected fixes (an open run included)."""
        ev = list(self._events)
        if self._streak:
            n = len(self._streak)
            ev.append(FaultEvent(kind="fix_rejected", t_start=self._streak[0], t_end=self._streak[-1], count=n,
                                 detail=f"{n} fix(es) rejected by the chi-square gate "
                                        f"(q = {self.gate_quantile:g}); still rejecting"))
        return tuple(ev)
