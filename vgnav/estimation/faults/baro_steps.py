"""Barometer steps: bias jumps or faults, causal and batch (fault B7; docs/faults.md)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from vgnav.estimation.health import FaultEvent


# ============================================================ barometer steps

@dataclass(frozen=True)
class BaroStepConfig:
    """Thresholds of the barometer step detector (docs/faults.md, "Barometer steps").

    Attributes:
        baro_sigma: barometer white noise [m] (BaroParams.sigma, 0.3 m).
        n_sigma, min_step_m: a sample "exceeds" when |innovation| > max(n_sigma * sigma, min_step_m),
            sigma^2 = baro_sigma^2 + ref_sigma^2.
        persist_s, persist_fraction: a step is declared when, over the last ``persist_s``
            (a full window since the last (re-)baseline), at least ``persist_fraction`` of
            the samples exceed with the same sign ...
        min_samples: ... and the window holds at least this many samples.
        baseline_tau_s: time constant of the baseline (baro - reference offset) filter [s].
        clip_sigma: baseline updates are clipped at this many sigma (robust filter).
        init_s: the baseline starts as the median of this first stretch [s]; no
            detection before (and before ``min_samples`` samples).
        search_s: look-back for the change point that dates a detected step [s].
        cusum_block_s: None (default): no CUSUM. Otherwise the reference's error
            correlation time [s]: innovations are averaged over blocks of this length and a
            two-sided CUSUM on the block means (reference error assumed independent between
            blocks, fully correlated within) declares smaller steps.
        cusum_k, cusum_h: CUSUM drift and threshold in block sigmas.
    """

    baro_sigma: float = 0.3
    n_sigma: float = 5.0
    min_step_m: float = 3.0
    persist_s: float = 1.0
    persist_fraction: float = 0.9
    min_samples: int = 3
    baseline_tau_s: float = 20.0
    clip_sigma: float = 2.0
    init_s: float = 1.0
    search_s: float = 10.0
    cusum_block_s: float | None = None
    cusum_k: float = 1.0
    cusum_h: float = 8.0

    def __post_init__(self) -> None:
        pos = ("baro_sigma", "n_sigma", "persist_s", "baseline_tau_s", "clip_sigma", "search_s",
               "cusum_k", "cusum_h")
        for name in pos:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"BaroStepConfig.{name} must be positive, got {v}")
        if not (0.5 <= self.persist_fraction <= 1.0):
            raise ValueError("persist_fraction must be in [0.5, 1]")
        if self.min_samples < 1 or not (self.min_step_m >= 0 and self.init_s >= 0):
            raise ValueError("min_samples >= 1, min_step_m >= 0 and init_s >= 0 required")
        if self.cusum_block_s is not None and not (math.isfinite(self.cusum_block_s) and self.cusum_block_s > 0):
            raise ValueError("cusum_block_s must be None or positive")


@dataclass(frozen=True)
class StepEvent:
    """A detected barometer step.

    Attributes:
        t_step_estimate: time of the first sample that carries the step [s].
        size_m: baro-minus-reference change [m] (+: the barometer reads higher).
        t_detected: when the causal detector declared it [s].
        fault: kind ``baro`` over ``[t_step_estimate, t_detected]``.
    """

    t_step_estimate: float
    size_m: float
    t_detected: float
    fault: FaultEvent


def _change_point(t: np.ndarray, e: np.ndarray, w: np.ndarray, *, free_before: bool,
                  j_lo: int = 0, j_hi: int | None = None) -> tuple[int, float, float]:
    """Best single change point of ``e``: index j of the first sample after it, the level
    before (0 when not ``free_before``) and after. Weighted least squares, j in [j_lo, j_hi]."""
    n = e.size
    j_hi = n - 1 if j_hi is None else min(j_hi, n - 1)
    cw = np.r_[0.0, np.cumsum(w)]
    cwe = np.r_[0.0, np.cumsum(w * e)]
    cwe2 = np.r_[0.0, np.cumsum(w * e * e)]
    js = np.arange(max(j_lo, 1 if free_before else 0), j_hi + 1)
    wa, sa, qa = cw[n] - cw[js], cwe[n] - cwe[js], cwe2[n] - cwe2[js]
    # a side without weight (its samples' sigma infinite) cannot carry a level: no candidate
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = np.where(wa > 0, qa - sa ** 2 / wa, np.inf)
        if free_before:
            wb, sb, qb = cw[js], cwe[js], cwe2[js]
            cost = cost + np.where(wb > 0, qb - sb ** 2 / wb, np.inf)
        else:
            cost = cost + cwe2[js]
    if not np.any(np.isfinite(cost)):
        return int(js[0]) if js.size else 0, 0.0, 0.0  # no weighted change point: no step
    k = int(np.argmin(cost))
    j = int(js[k])
    after = float(sa[k] / wa[k])
    before = float(cwe[j] / cw[j]) if free_before else 0.0
    return j, before, after


class BaroStepDetector:
    """Causal detector of steps in the barometer-minus-reference offset.

    Feed it every barometer sample in time order with the reference altitude at that time
    (the estimator's predicted altitude, or GNSS altitude *interpolated* to the sample) and
    the reference's sigma; each call sees only samples up to now.

    Rule: the innovation ``d = baro - ref`` is compared with a baseline ``b`` (the slowly
    varying baro bias), tracked by a robust filter: initialised as the median of the first
    ``init_s``, then ``b += alpha * clip(d - b, +-clip_sigma * sigma)``,
    ``alpha = dt / baseline_tau_s``, using only samples that do not exceed. A sample exceeds
    when ``|d - b| > max(n_sigma * sigma, min_step_m)`` (5 sigma, 3 m;
    ``sigma^2 = baro_sigma^2 + ref_sigma^2``). A step is declared when at least
    ``persist_fraction`` (90 %) of the samples of the last ``persist_s`` (1 s) exceed with
    the same sign. It is dated by the best single change point of the innovations in the
    last ``search_s`` (level ``b`` before, free after), its size is the mean innovation
    after it minus ``b``; it is declared once ``persist_s`` of samples follow the change
    point (the baseline is frozen meanwhile), then the detector re-baselines
    (``b += size``) so a second step is found the same way. With ``cusum_block_s`` set, a
    CUSUM on block means also raises alarms (for smaller steps; only valid when the
    reference error decorrelates within a block, see docs/faults.md).

    Detectable: steps beyond about ``max(5 sigma, 3 m)``, declared ``persist_s`` (1.0 s)
    after the step; smaller steps are absorbed into the baseline over ``baseline_tau_s``
    (and by the estimator's bias state). A 2 m step with a 5 m reference sigma is not
    detected. A step of the *reference* looks the same as a baro step.

    Attributes:
        steps: every :class:`StepEvent` so far. correction_m: sum of their sizes (subtract
        it from later baro samples to undo them).
    """

    def __init__(self, config: BaroStepConfig | None = None) -> None:
        self.cfg = config if config is not None else BaroStepConfig()
        self.steps: list[StepEvent] = []
        self.correction_m = 0.0
        self._b: float | None = None
        self._t_base = -math.inf          # time the current baseline started (init end / re-baseline)
        self._init: list[tuple[float, float]] = []
        self._last_t: float | None = None
        self._buf: deque[tuple[float, float, float]] = deque()   # (t, d, var) since the baseline segment
        self._win: deque[tuple[float, int]] = deque()            # (t, exceed sign) in the persistence window
        self._blk: list[tuple[float, float]] = []                # CUSUM block (e, ref_var)
        self._blk_k = 0
        self._cp = 0.0
        self._cm = 0.0
        self._pending: float | None = None    # time an alarm fired, until the step is declared

    @property
    def baseline(self) -> float | None:
        """Current baro-minus-reference baseline [m] (None during initialisation)."""
        return self._b

    def update(self, t: float, baro: float, ref: float, ref_sigma: float) -> StepEvent | None:
        """Process one sample; a :class:`StepEvent` when a step is declared now, else None.

        Samples with a non-finite value or a non-positive ``ref_sigma`` are ignored.
        """
        t, baro, ref, ref_sigma = float(t), float(baro), float(ref), float(ref_sigma)
        if not (math.isfinite(t) and math.isfinite(baro) and math.isfinite(ref) and math.isfinite(ref_sigma)
                and ref_sigma > 0):
            return None
        if self._last_t is not None and t < self._last_t:
            raise ValueError(f"BaroStepDetector: samples must come in time order ({t} < {self._last_t})")
        cfg = self.cfg
        dt = 0.0 if self._last_t is None else t - self._last_t
        self._last_t = t
        d = baro - ref
        ref_var = ref_sigma * ref_sigma
        var = cfg.baro_sigma ** 2 + ref_var
        self._buf.append((t, d, var))
        while self._buf and self._buf[0][0] < t - cfg.search_s - cfg.persist_s:
            self._buf.popleft()
        if self._b is None:
            self._init.append((t, d))
            if t - self._init[0][0] >= cfg.init_s and len(self._init) >= cfg.min_samples:
                self._b = float(np.median([x for _, x in self._init]))
                self._t_base = t
                self._init.clear()
            return None
        e = d - self._b
        sigma = math.sqrt(var)
        thr = max(cfg.n_sigma * sigma, cfg.min_step_m)
        sign = 1 if e > thr else (-1 if e < -thr else 0)
        self._win.append((t, sign))
        while self._win and self._win[0][0] < t - cfg.persist_s:
            self._win.popleft()
        if sign == 0 and self._pending is None:
            c = cfg.clip_sigma * sigma
            alpha = min(1.0, dt / cfg.baseline_tau_s)
            self._b += alpha * min(max(e, -c), c)
        fired = False
        if t - self._t_base >= cfg.persist_s and len(self._win) >= cfg.min_samples:
            s = sum(x for _, x in self._win)
            n_same = max(sum(1 for _, x in self._win if x > 0), sum(1 for _, x in self._win if x < 0))
            fired = n_same >= cfg.persist_fraction * len(self._win) and s != 0
        if cfg.cusum_block_s is not None:
            fired = self._cusum(t, e, ref_var) or fired
        if fired and self._pending is None:
            self._pending = t
        if self._pending is None:
            return None
        # an alarm is pending: date and size the step, declare once persist_s of samples follow it
        t_step, size, count = self._fit(t)
        if t - t_step < cfg.persist_s and t - self._pending < cfg.search_s:
            return None
        return self._declare(t, t_step, size, count)

    def _cusum(self, t: float, e: float, ref_var: float) -> bool:
        """Add a sample to the current block; on closing a block, update the CUSUM and test it."""
        cfg = self.cfg
        assert cfg.cusum_block_s is not None
        k = math.floor((t - self._t_base) / cfg.cusum_block_s)
        fired = False
        if self._blk and k != self._blk_k:
            n = len(self._blk)
            m = sum(x for x, _ in self._blk) / n
            sd = math.sqrt(cfg.baro_sigma ** 2 / n + sum(v for _, v in self._blk) / n)
            z = m / sd
            self._cp = max(0.0, self._cp + z - cfg.cusum_k)
            self._cm = max(0.0, self._cm - z - cfg.cusum_k)
            fired = max(self._cp, self._cm) > cfg.cusum_h
            self._blk = []
        self._blk_k = k
        self._blk.append((e, ref_var))
        return fired

    def _fit(self, t_now: float) -> tuple[float, float, int]:
        """Change point of the innovations of the last ``search_s`` (level ``b`` before it):
        (time of the first sample after it, size, samples after it)."""
        assert self._b is not None
        cfg = self.cfg
        seg = [x for x in self._buf if x[0] >= t_now - cfg.search_s]
        tt = np.array([x[0] for x in seg])
        e = np.array([x[1] for x in seg]) - self._b
        w = 1.0 / np.array([x[2] for x in seg])
        j, _, after = _change_point(tt, e, w, free_before=False, j_hi=tt.size - min(cfg.min_samples, tt.size))
        return float(tt[j]), after, int(tt.size - j)

    def _declare(self, t_now: float, t_step: float, size: float, count: int) -> StepEvent:
        assert self._b is not None
        ev = FaultEvent(kind="baro", t_start=t_step, t_end=t_now, count=count,
                        detail=f"barometer step {size:+.2f} m at t = {t_step:.3f} s (baro minus reference), "
                               f"detected at {t_now:.3f} s; re-baselined")
        step = StepEvent(t_step_estimate=t_step, size_m=size, t_detected=t_now, fault=ev)
        self.steps.append(step)
        self.correction_m += size
        self._b += size
        self._t_base = t_now
        self._pending = None
        self._win.clear()
        self._blk = []
        self._cp = self._cm = 0.0
        # samples before the step belong to the old level: drop them from the look-back
        while self._buf and self._buf[0][0] < t_step:
            self._buf.popleft()
        return step


def find_baro_steps(t: Any, baro: Any, ref: Any, ref_sigma: Any, config: BaroStepConfig | None = None,
                    *, window_s: float = 10.0) -> list[StepEvent]:
    """Non-causal barometer steps: the causal detector's steps, re-dated and re-sized with
    the samples on both sides.

    Each step the causal :class:`BaroStepDetector` declares is refined on the samples from
    ``window_s`` before to ``window_s`` after it (cut at the neighbouring steps): the best
    single change point with free levels on both sides (weighted least squares) gives the
    step time (the first sample carrying the step) and size (level after minus level
    before). ``t_detected`` and the fault's end stay the causal detection time. Detection
    limits are the causal detector's.

    Args:
        t: (N,) increasing sample times [s]; baro, ref: (N,) [m]; ref_sigma: (N,) or scalar [m].
    """
    tt = np.asarray(t, float).reshape(-1)
    b = np.asarray(baro, float).reshape(-1)
    r = np.asarray(ref, float).reshape(-1)
    s = np.broadcast_to(np.asarray(ref_sigma, float), tt.shape)
    if not (b.shape == tt.shape and r.shape == tt.shape):
        raise ValueError("t, baro and ref must have the same length")
    cfg = config if config is not None else BaroStepConfig()
    det = BaroStepDetector(cfg)
    for k in range(tt.size):
        det.update(tt[k], b[k], r[k], s[k])
    causal = det.steps
    if not causal:
        return []
    ok = np.isfinite(tt) & np.isfinite(b) & np.isfinite(r) & np.isfinite(s) & (s > 0)
    tt, d, var = tt[ok], (b - r)[ok], (cfg.baro_sigma ** 2 + s[ok] ** 2)
    out: list[StepEvent] = []
    prev_t = -math.inf
    for i, st in enumerate(causal):
        nxt = causal[i + 1].t_step_estimate if i + 1 < len(causal) else math.inf
        lo = max(st.t_step_estimate - window_s, prev_t)
        hi = min(st.t_detected + window_s, nxt)
        sel = (tt >= lo) & (tt < hi)
        ts, es, ws = tt[sel], d[sel], 1.0 / var[sel]
        if ts.size < 2:
            out.append(st)
            prev_t = st.t_step_estimate
            continue
        j, before, after = _change_point(ts, es, ws, free_before=True)
        t_step = float(ts[j])
        size = after - before
        ev = FaultEvent(kind="baro", t_start=min(t_step, st.t_detected), t_end=st.t_detected,
                        count=int(np.sum((tt >= t_step) & (tt <= st.t_detected))),
                        detail=f"barometer step {size:+.2f} m at t = {t_step:.3f} s (batch, from "
                               f"{ts.size} samples around it); causal detection at {st.t_detected:.3f} s")
        out.append(StepEvent(t_step_estimate=t_step, size_m=size, t_detected=st.t_detected, fault=ev))
        prev_t = t_step
    return out
