"""Timing of vgnav's estimation back-ends against bare GTSAM loops over the same factors.

Prints figures only (no assertions); see benchmarks/README.md for what each
number means. A simulated survey flight (``vgnav.sim``, IMU 200 Hz, position
fixes 2 Hz without delay, 5 Hz keyframes) is run once through vgnav's driver
per mode while every :class:`GraphUpdate` that reaches the back-end is recorded.
The recorded sequence is then replayed, timing each update of

(a) vgnav's back-end object (``IncrementalBackend`` / ``MarginalizingFilter``), and
(b) a minimal loop that hands the same factors, values and timestamps straight to
    ``gtsam.ISAM2.update`` / ``gtsam.IncrementalFixedLagSmoother.update`` (same
    ISAM2Params), with graphs and timestamp maps prebuilt outside the timed region.

Batch: ``run_estimator`` in batch mode on a 10-minute flight (wall time, and the
Levenberg-Marquardt call inside it), against ``gtsam.LevenbergMarquardtOptimizer``
run directly on the same graph and initial values with the same parameters.

Run: ``PYTHONPATH=. python benchmarks/bench_backends.py [--repeat 3] [--quick]
[--covariances] [--only SECTION ...] [--profile fixed-lag|isam2|filter|batch]``.
"""

from __future__ import annotations

import os

# Tiny dense matrices: multi-threaded BLAS only adds hand-off latency (as in the vgnav CLI).
# Must precede the first numpy import to take effect.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import io  # noqa: E402
import pstats  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from importlib import metadata  # noqa: E402
from unittest import mock  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402

from vgnav.estimation import driver  # noqa: E402
from vgnav.estimation.backends import IncrementalBackend, SmootherConfig, isam2_params  # noqa: E402
from vgnav.estimation.config import EstimatorConfig, EstimatorMode  # noqa: E402
from vgnav.estimation.driver import MeasurementStream, run_estimator  # noqa: E402
from vgnav.estimation.filter import MarginalizingFilter  # noqa: E402
from vgnav.estimation.stream import StreamOptions, flight_stream  # noqa: E402
from vgnav.estimation.timeline import GraphUpdate  # noqa: E402
from vgnav.sensors.baro import BaroOptions  # noqa: E402
from vgnav.sim import FixParams, Scenario, SimConfig, simulate  # noqa: E402

STATE_COUNTS = (100, 1000, 5000)
TARGETS_MS = {"fixed-lag": 1.0, "filter": 0.5}
BATCH_TARGET_S = 10.0


# -- data -------------------------------------------------------------------

def make_stream(duration: float, seed: int = 7) -> MeasurementStream:
    """A simulated survey flight: IMU 200 Hz, 2 Hz fixes (3 m / 5 m sigma, no delay), no baro."""
    flight = simulate(SimConfig(Scenario.SURVEY, seed=seed, duration=duration, imu_rate_hz=200.0,
                                fix=FixParams(rate_hz=2.0, delay_s=0.0)))
    return flight_stream(flight, StreamOptions(robust_fixes=False, sensors={"baro": BaroOptions(use=False)}))


@dataclass
class Recording:
    """What one driver run handed to its back-end (and the back-end's own config)."""

    backend_cfg: object              # SmootherConfig or FilterConfig, as built by the driver
    updates: list[GraphUpdate]
    states_after: list[int]          # states in the graph after each update
    driver_wall: float
    driver_update_times: list[float]
    states: int


def record(stream: MeasurementStream, cfg: EstimatorConfig) -> tuple[Recording, object]:
    """Run the driver once, recording every update that reaches the back-end."""
    updates: list[GraphUpdate] = []
    made: list = []

    class RecIncremental(IncrementalBackend):
        def __init__(self, cfg, *a, **kw) -> None:
            made.append(cfg)
            super().__init__(cfg, *a, **kw)

        def update(self, upd: GraphUpdate) -> None:
            updates.append(upd)
            super().update(upd)

    class RecFilter(MarginalizingFilter):
        def __init__(self, cfg, *a, **kw) -> None:
            made.append(cfg)
            super().__init__(cfg, *a, **kw)

        def update(self, upd: GraphUpdate) -> None:
            updates.append(upd)
            super().update(upd)

    with mock.patch.object(driver, "IncrementalBackend", RecIncremental), \
            mock.patch.object(driver, "MarginalizingFilter", RecFilter):
        t0 = time.perf_counter()
        res = run_estimator(stream, cfg)
        wall = time.perf_counter() - t0
    n, after = 0, []
    for u in updates:
        n += len(u.new_states)
        after.append(n)
    return Recording(made[0], updates, after, wall, list(res.stats.update_times), res.stats.states), res


# -- replays ----------------------------------------------------------------

def replay_vgnav(rec: Recording, make_backend) -> np.ndarray:
    """Per-update seconds of a fresh vgnav back-end fed the recorded updates.

    Each timed step is ``update`` plus ``estimate`` of the states it added
    (the driver needs them to predict the next state), as in :func:`replay_bare`.
    """
    be = make_backend()
    out = np.empty(len(rec.updates))
    for k, u in enumerate(rec.updates):
        t0 = time.perf_counter()
        be.update(u)
        for i in u.new_states:
            be.estimate(i)
        out[k] = time.perf_counter() - t0
    return out


_READ = {"x": "calculateEstimatePose3", "v": "calculateEstimateVector",
         "b": "calculateEstimateConstantBias", "z": "calculateEstimateDouble"}


def _prebuilt(rec: Recording) -> list[tuple]:
    """Per update: graph, values, timestamp map, factor handles, removed handles, reads of the new keys."""
    out = []
    for u in rec.updates:
        g = gtsam.NonlinearFactorGraph()
        for _, f in u.factors:
            g.add(f)
        reads = [(_READ[chr(gtsam.Symbol(k).chr())], k) for k in u.timestamps]
        out.append((g, u.values, {k: float(t) for k, t in u.timestamps.items()},
                    [h for h, _ in u.factors], list(u.removed), reads))
    return out


def replay_bare(rec: Recording, smoother: SmootherConfig, lag: float | None) -> tuple[np.ndarray, int]:
    """Per-update seconds of a bare GTSAM loop over the same updates (and the number of removals).

    Each timed step is the solver's ``update`` plus reading back the estimate of
    the keys it added (as any loop must, to predict the next state).
    """
    params = isam2_params(smoother)
    solver = gtsam.ISAM2(params) if lag is None else gtsam.IncrementalFixedLagSmoother(lag, params)
    index: dict[int, int] = {}
    removals = 0
    out = np.empty(len(rec.updates))
    for k, (g, v, stamps, handles, removed, reads) in enumerate(_prebuilt(rec)):
        rm = [index.pop(h) for h in removed if h in index]
        removals += len(rm)
        t0 = time.perf_counter()
        if lag is None:
            res = solver.update(g, v, rm)
        else:
            solver.update(g, v, stamps, rm)
        for name, key in reads:
            getattr(solver, name)(key)
        out[k] = time.perf_counter() - t0
        if handles:
            res = solver.getISAM2Result() if lag is not None else res
            for h, i in zip(handles, res.getNewFactorsIndices()):
                index[h] = int(i)
    return out, removals


def med_p95(times: np.ndarray) -> tuple[float, float, int]:
    """Median and p95 [ms] of all updates."""
    x = np.asarray(times) * 1e3
    return float(np.median(x)), float(np.percentile(x, 95)), int(x.size)


def window_stats(times: np.ndarray, states_after: list[int], n: int) -> tuple[float, float, int, float] | None:
    """Median, p95, count and mean [ms] of the updates made while the graph held 0.9n..1.1n states."""
    s = np.asarray(states_after)
    m = (s >= 0.9 * n) & (s <= 1.1 * n)
    if m.sum() < 5:
        return None
    x = times[m] * 1e3
    return float(np.median(x)), float(np.percentile(x, 95)), int(m.sum()), float(np.mean(x))


def best_of(runs: list[np.ndarray], states_after: list[int], n: int) -> tuple[float, float, int] | None:
    """The repeat with the lowest median in the window (machine noise only ever adds time)."""
    st = [window_stats(r, states_after, n) for r in runs]
    st = [x for x in st if x is not None]
    return min(st, key=lambda x: x[0]) if st else None


# -- sections ---------------------------------------------------------------

def _fmt(x: tuple | None) -> str:
    return f"{'n/a':>23}" if x is None else f"{x[0]:7.3f} {x[1]:7.3f} {x[3]:7.3f}"


def bench_incremental(mode: EstimatorMode, stream: MeasurementStream, repeat: int, counts,
                      final_covariance: bool = False) -> None:
    cfg = EstimatorConfig(mode=mode, final_covariance=final_covariance)
    rec, _ = record(stream, cfg)
    smoother = rec.backend_cfg
    ours, bare = [], []
    removals = 0
    for _ in range(repeat):
        ours.append(replay_vgnav(rec, lambda: IncrementalBackend(smoother)))
        b, removals = replay_bare(rec, smoother, smoother.lag)
        bare.append(b)
    what = "full history" if smoother.lag is None else f"lag {smoother.lag:g} s"
    print(f"\n{mode.value} ({what}, final_covariance={final_covariance}): {len(rec.updates)} updates, "
          f"{rec.states} states, {removals} factor removals; driver wall {rec.driver_wall:.1f} s "
          f"({rec.driver_wall / max(rec.states, 1) * 1e3:.2f} ms/state)")
    print(f"  {'states':>6}  {'vgnav med/p95/mean [ms]':>23}  {'bare med/p95/mean [ms]':>23}  "
          f"{'ratio':>6}  {'n':>5}")
    meds = []
    for n in counts:
        a, b = best_of(ours, rec.states_after, n), best_of(bare, rec.states_after, n)
        ratio = f"{a[0] / b[0]:6.2f}" if a and b else "   n/a"
        print(f"  {n:>6}  {_fmt(a):>23}  {_fmt(b):>23}  {ratio}  {a[2] if a else 0:>5}")
        if a:
            meds.append(a[0])
    drv = np.asarray(rec.driver_update_times)
    print(f"  in-driver backend.update (recording run, all updates): median {np.median(drv) * 1e3:.3f} ms, "
          f"p95 {np.percentile(drv, 95) * 1e3:.3f} ms")
    target = TARGETS_MS.get(mode.value)
    if target is not None:
        flat = len(meds) > 1 and max(meds) <= 1.5 * min(meds)
        verdict = "met" if meds and max(meds) <= target and flat else "MISSED"
        print(f"  target: median <= {target} ms at every size, flat in flight length -> {verdict}")


def bench_filter(stream: MeasurementStream, repeat: int, final_covariance: bool = False) -> None:
    cfg = EstimatorConfig(mode=EstimatorMode.FILTER, final_covariance=final_covariance)
    rec, _ = record(stream, cfg)
    fcfg = rec.backend_cfg
    ours, bare = [], []
    for _ in range(repeat):
        ours.append(replay_vgnav(rec, lambda: MarginalizingFilter(fcfg)))
        b, _ = replay_bare(rec, cfg.smoother, cfg.filter_lag)
        bare.append(b)
    a = min((med_p95(r) for r in ours), key=lambda x: x[0])
    b = min((med_p95(r) for r in bare), key=lambda x: x[0])
    print(f"\nfilter (window {cfg.filter_lag:g} s, final_covariance={final_covariance}): {len(rec.updates)} steps, driver wall {rec.driver_wall:.1f} s "
          f"({rec.driver_wall / max(rec.states, 1) * 1e3:.2f} ms/state)")
    print(f"  vgnav MarginalizingFilter.update: median {a[0]:.3f} ms, p95 {a[1]:.3f} ms")
    print(f"  bare IncrementalFixedLagSmoother (lag {cfg.filter_lag:g} s, same factors): "
          f"median {b[0]:.3f} ms, p95 {b[1]:.3f} ms; ratio {a[0] / b[0]:.2f}")
    verdict = "met" if a[0] <= TARGETS_MS["filter"] else "MISSED"
    print(f"  target: median step <= {TARGETS_MS['filter']} ms -> {verdict}")


def bench_batch(stream: MeasurementStream, repeat: int, duration: float) -> None:
    captured: dict = {}
    real = driver.solve_run_graph

    def spy(factors, initial, keys, **kw):
        t0 = time.perf_counter()
        out = real(factors, initial, keys, **kw)
        graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            graph.add(f)
        captured.update(graph=graph, initial=initial, cfg=SmootherConfig(), lm=time.perf_counter() - t0)
        return out

    walls, lms = [], []
    for _ in range(repeat):
        with mock.patch.object(driver, "solve_run_graph", spy):
            t0 = time.perf_counter()
            res = run_estimator(stream, EstimatorConfig(mode=EstimatorMode.BATCH, final_covariance=False))
            walls.append(time.perf_counter() - t0)
        lms.append(captured["lm"])
    graph, initial, scfg = captured["graph"], captured["initial"], captured["cfg"]
    bare = []
    for _ in range(repeat):
        p = gtsam.LevenbergMarquardtParams()
        p.setLinearSolverType("MULTIFRONTAL_QR")
        p.setMaxIterations(scfg.lm_max_iterations)
        p.setRelativeErrorTol(1e-6)
        t0 = time.perf_counter()
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, p)
        opt.optimize()
        bare.append(time.perf_counter() - t0)
    print(f"\nbatch ({duration / 60:.0f}-minute flight, {res.stats.states} states, {graph.size()} factors, "
          f"{opt.iterations()} LM iterations):")
    print(f"  vgnav run_estimator(BATCH) wall: best {min(walls):.2f} s (runs: "
          f"{', '.join(f'{w:.2f}' for w in walls)})")
    print(f"    of which solve_run_graph (LM): best {min(lms):.2f} s; the rest is the causal pass "
          f"that builds the graph and the initial values")
    print(f"  bare gtsam.LevenbergMarquardtOptimizer, same graph/initial/params: best {min(bare):.2f} s; "
          f"ratio LM {min(lms) / min(bare):.2f}, whole run {min(walls) / min(bare):.2f}")
    t0 = time.perf_counter()
    run_estimator(stream, EstimatorConfig(mode=EstimatorMode.BATCH, final_covariance=True))
    print(f"  with final_covariance=True (vgnav's default; marginals of every state): "
          f"{time.perf_counter() - t0:.2f} s")
    verdict = "met" if min(walls) <= BATCH_TARGET_S else "MISSED"
    print(f"  target: 10-minute flight batch-smoothed in <= {BATCH_TARGET_S:g} s -> {verdict}")


def profile(mode: EstimatorMode, stream: MeasurementStream, top: int = 18) -> None:
    """cProfile of one driver run in ``mode``, sorted by total time per function."""
    cfg = EstimatorConfig(mode=mode, final_covariance=False)
    pr = cProfile.Profile()
    pr.enable()
    run_estimator(stream, cfg)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(top)
    print(f"\ncProfile of run_estimator({mode.value}), top {top} by own time:")
    print(s.getvalue())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Time vgnav's back-ends against bare GTSAM loops (prints figures).")
    ap.add_argument("--repeat", type=int, default=3, help="replays per measurement; the best is reported (default 3)")
    ap.add_argument("--quick", action="store_true", help="100 and 1000 states only, 2-minute batch flight")
    ap.add_argument("--profile", choices=[m.value for m in EstimatorMode], default=None,
                    help="also print a cProfile of one driver run in this mode")
    ap.add_argument("--covariances", action="store_true",
                    help="also time fixed-lag and filter with final_covariance=True (vgnav's default)")
    ap.add_argument("--only", nargs="+", choices=["isam2", "fixed-lag", "filter", "batch"],
                    default=["isam2", "fixed-lag", "filter", "batch"], help="sections to run")
    args = ap.parse_args(argv)
    counts = STATE_COUNTS[:2] if args.quick else STATE_COUNTS
    # 5 keyframes/s + one state per off-grid fix (1/s) = 6 states/s; 10 % margin for the window.
    long_s = counts[-1] * 1.1 / 6.0 + 15.0
    batch_s = 120.0 if args.quick else 600.0
    print(f"vgnav back-end benchmark; {os.cpu_count()} CPUs, OPENBLAS_NUM_THREADS="
          f"{os.environ.get('OPENBLAS_NUM_THREADS')}, gtsam {metadata.version('gtsam')}")
    t0 = time.perf_counter()
    stream = make_stream(long_s)
    print(f"simulated {long_s:.0f} s survey flight in {time.perf_counter() - t0:.1f} s "
          f"({len(stream.imu_t)} IMU samples, {len(stream.measurements)} fixes)")
    if "isam2" in args.only:
        bench_incremental(EstimatorMode.ISAM2, stream, args.repeat, counts)
    if "fixed-lag" in args.only:
        bench_incremental(EstimatorMode.FIXED_LAG, stream, args.repeat, counts)
        if args.covariances:
            bench_incremental(EstimatorMode.FIXED_LAG, stream, args.repeat, counts, final_covariance=True)
    if "filter" in args.only:
        short = make_stream(120.0)
        bench_filter(short, args.repeat)
        if args.covariances:
            bench_filter(short, args.repeat, final_covariance=True)
    if "batch" in args.only:
        bstream = make_stream(batch_s)
        bench_batch(bstream, max(1, min(args.repeat, 2)), batch_s)
    if args.profile:
        pstream = make_stream(batch_s if args.profile == "batch" else 120.0)
        profile(EstimatorMode(args.profile), pstream)
    return 0


if __name__ == "__main__":
    sys.exit(main())
