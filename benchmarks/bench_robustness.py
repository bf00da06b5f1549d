"""Robustness matrix: every estimator mode over trajectory families x IMU grades x fix regimes x seeds.

``--quick`` on a 2-core machine shared with other jobs (load average ~6, so the wall
times are inflated 2-3x), at commit bb046a2 with other sessions' uncommitted estimation
changes in the working tree (hover-then-go 180 s and
aggressive-turns 160 s, adis16448 and mpu6000, 2 Hz fixes with and without the 60 s
outage, seed 1; 5 min 19 s wall on 2 workers)::

    family           grade     regime       seed mode       start  div on rmse  on max fin rmse fin max out max nees3s resets   wall  note
    --------------------------------------------------------------------------------------------------------------------------------------
    hover-then-go    adis16448 2hz             1 batch       25.5   no       -       -     0.79     1.8       -  1.000      0   13.6
    hover-then-go    adis16448 2hz             1 isam2       25.5   no    2.59     6.7     0.79     1.8       -  0.991      0   57.7
    hover-then-go    adis16448 2hz             1 fixed-lag   25.5   no    2.64     6.9     1.16     2.3       -  0.990      0   11.7
    hover-then-go    adis16448 2hz             1 filter      25.5   no    3.04     9.6     2.37     6.3       -  0.978      0    1.2
    hover-then-go    adis16448 2hz-outage      1 batch       25.5   no       -       -     3.94     8.4     8.4  1.000      0   12.0
    hover-then-go    adis16448 2hz-outage      1 isam2       25.5   no  117.28   419.2     3.94     8.4   419.2  0.981      0   59.2
    hover-then-go    adis16448 2hz-outage      1 fixed-lag   25.5   no   89.06   299.7    66.07   246.4   288.3  0.943      0   11.4
    hover-then-go    adis16448 2hz-outage      1 filter      25.5  yes  247.05   823.1   236.61   794.2   810.5  0.361      0    1.0
    hover-then-go    mpu6000   2hz             1 batch       25.5   no       -       -     0.90     2.1       -  1.000      0    2.0
    hover-then-go    mpu6000   2hz             1 isam2       25.5   no    2.79     7.9     0.90     2.1       -  1.000      0   24.8
    hover-then-go    mpu6000   2hz             1 fixed-lag   25.5   no    2.83     8.0     1.20     2.3       -  1.000      0   12.7
    hover-then-go    mpu6000   2hz             1 filter      25.5   no    3.19     9.6     2.43     6.9       -  1.000      0    3.1
    hover-then-go    mpu6000   2hz-outage      1 batch       25.5   no       -       -     2.86     7.2     7.2  1.000      0    1.9
    hover-then-go    mpu6000   2hz-outage      1 isam2       25.5   no  157.86   666.4     2.86     7.2   666.1  0.951      0   24.8
    hover-then-go    mpu6000   2hz-outage      1 fixed-lag   25.5   no  143.09   530.6   104.86   428.5   502.3  0.703      0   12.5
    hover-then-go    mpu6000   2hz-outage      1 filter      25.5  yes  513.44  1455.9   500.91  1453.3   744.1  0.379      0    2.9
    aggressive-turns adis16448 2hz             1 batch        9.0   no       -       -     0.83     2.4       -  1.000      0    6.9
    aggressive-turns adis16448 2hz             1 isam2        9.0   no    2.11     6.0     0.83     2.4       -  0.971      0   64.6
    aggressive-turns adis16448 2hz             1 fixed-lag    9.0   no    2.12     6.1     1.17     2.5       -  0.968      0   21.9
    aggressive-turns adis16448 2hz             1 filter       9.0   no    2.46    11.7     1.93     5.9       -  0.968      0    3.4
    aggressive-turns adis16448 2hz-outage      1 batch        9.0   no       -       -     1.30     3.3     3.3  1.000      0    6.4
    aggressive-turns adis16448 2hz-outage      1 isam2        9.0   no   11.61    35.2     1.31     3.3    34.1  1.000      0   59.2
    aggressive-turns adis16448 2hz-outage      1 fixed-lag    9.0   no   12.51    38.3    10.20    36.2    36.4  1.000      0   21.5
    aggressive-turns adis16448 2hz-outage      1 filter       9.0   no   12.06    33.9    11.64    34.0    33.9  1.000      0    6.2
    aggressive-turns mpu6000   2hz             1 batch        9.0   no       -       -     1.00     2.0       -  1.000      0    6.8
    aggressive-turns mpu6000   2hz             1 isam2        9.0   no    2.20     4.5     0.99     2.0       -  1.000      0   45.9
    aggressive-turns mpu6000   2hz             1 fixed-lag    9.0   no    2.22     4.7     1.24     2.4       -  1.000      0   24.0
    aggressive-turns mpu6000   2hz             1 filter       9.0   no    2.49    11.7     1.96     5.9       -  1.000      0    9.7
    aggressive-turns mpu6000   2hz-outage      1 batch        9.0   no       -       -     1.55     3.6     3.6  1.000      0    6.4
    aggressive-turns mpu6000   2hz-outage      1 isam2        9.0   no    7.49    18.8     1.55     3.6    18.8  1.000      0   41.2
    aggressive-turns mpu6000   2hz-outage      1 fixed-lag    9.0   no    7.57    18.4     6.02    16.1    18.4  1.000      0   21.6
    aggressive-turns mpu6000   2hz-outage      1 filter       9.0   no   10.21    36.2     9.84    35.7    36.2  1.000      0    9.3

    mode      cells failed  div med rmse worst rmse med max worst max med nees3s med start med wall  worst cell
    batch         8      0    0     1.15       3.94     2.9       8.4      1.000      17.2      6.6  hover-then-go/adis16448/2hz-outage/1
    isam2         8      0    0     5.14     157.86    13.4     666.4      0.995      17.2     51.8  hover-then-go/mpu6000/2hz-outage/1
    fixed-lag     8      0    0     5.20     143.09    13.2     530.6      0.995      17.2     17.1  hover-then-go/mpu6000/2hz-outage/1
    filter        8      0    2     6.70     513.44    22.8    1455.9      0.989      17.2      3.3  hover-then-go/mpu6000/2hz-outage/1
    rmse/max: online estimate (batch: final) [m]; div = cells that diverged; nees3s = share of samples inside the 3-sigma NEES bound (ideal 0.997)

    this run: 8 flights, 32 runs, 317 s wall on 2 worker(s) (613 s in simulation and estimation)
    full matrix (8 families x 3 grades x 5 regimes x 3 seeds = 360 flights, 1440 runs): ~9.4 CPU-hours, ~4.7 h on 2 workers (extrapolated per flight-second from this run; heavier families cost more)

Full matrix, extrapolated from that run: ~9.4 CPU-hours, ~4.7 h on 2 workers (less on
an idle machine; iSAM2's full history makes the longer families cost somewhat more
per flight-second than the quick ones).

What it measures (nothing is tuned; the estimators run with their defaults, the IMU
noise they assume is the grade's nominal one from sensor.yaml):

* families: ``vgnav.sim.Scenario`` (landing, survey and the robustness families of
  ``vgnav.sim.families``), durations in :data:`FAMILIES` (at least 160 s, so a 60 s
  outage from 60 s leaves 40 s after it);
* grades: ``vgnav.sim.imu_grades`` (tactical, adis16448, mpu6000: the mpu6000 is
  sampled at 1 kHz and logged as 50 Hz averages, with rotor vibration);
* fix regimes (sigma 3 m on every axis, 0.485 s delay unless said): ``2hz``;
  ``1hz-nodelay``; ``15s`` (one fix per 15 s); ``2hz-outliers`` (5 % outliers
  displaced 60 m); ``2hz-outage`` (no fixes captured in 60-120 s);
* seeds 1..N (the simulator's seed: IMU, barometer and fix noise).

Pipeline per cell: ``vgnav.sim.simulate`` -> ``vgnav.estimation.stream.flight_stream``
-> ``vgnav.estimation.driver.run_estimator`` (``vgnav.runner.estimator_config``: IMU
noise and mounting from the flight). Columns:

* ``start``: when the online estimate starts [s] (``RunStats.t_online_start``);
* ``div``: diverged -- the online error (batch: the final one) exceeds 10 sigma of the
  fix noise (30 m) at some time at least 20 s after the start and outside the outage
  and the 20 s after it (dead reckoning through the outage is reported by ``out max``);
* ``on rmse/max``, ``fin rmse/max``: unaligned 3-D position error of the online and
  final estimates [m] (``vgnav.metrics.stats.error_stats``; batch has no online);
* ``out max``: largest online error inside the outage [m] (outage regime only);
* ``nees3s``: share of samples whose position NEES is inside the 3-sigma bound,
  chi^2_3 at 99.73 % = 14.16 (online estimate; batch: final);
* ``resets``: ``RunStats.resets`` when the estimator counts them, else 0;
* ``wall``: ``RunStats.wall_time`` [s].

A cell whose estimator fails to initialise or raises is kept as a failed row with the
error text; the matrix never stops. After the table: median and worst per mode.

Run::

    PYTHONPATH=. python benchmarks/bench_robustness.py --quick            # the subset above
    PYTHONPATH=. python benchmarks/bench_robustness.py --csv robustness.csv --workers 2
        [--families figure8 ...] [--grades mpu6000 ...] [--regimes 2hz ...]
        [--seeds 3] [--modes batch filter ...]

Each worker is a separate process (multiprocessing, spawn) with one BLAS thread
(``OPENBLAS_NUM_THREADS=1``, set before numpy is imported); one task = one flight
(simulated once, then every mode).
"""

from __future__ import annotations

import os

# One BLAS thread per process: set before numpy is imported here and in every spawned worker
# (a spawned worker re-imports this module first).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import csv  # noqa: E402
import math  # noqa: E402
import multiprocessing  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from vgnav.estimation.config import EstimatorConfig, EstimatorMode  # noqa: E402
from vgnav.sim import FixParams, Scenario  # noqa: E402

FIX_SIGMA_M = 3.0
FIX_DELAY_S = 0.485
DIVERGED_SIGMAS = 10.0
SETTLE_S = 20.0
OUTAGE = (60.0, 60.0)
NEES_3SIGMA = 14.156  # chi2.ppf(0.9973, 3)

FAMILIES: dict[str, tuple[Scenario, float]] = {
    "landing": (Scenario.LANDING, 160.0),
    "survey": (Scenario.SURVEY, 240.0),
    "figure8": (Scenario.FIGURE8, 250.0),
    "lawnmower": (Scenario.LAWNMOWER, 250.0),
    "hover-then-go": (Scenario.HOVER_THEN_GO, 180.0),
    "slow-approach": (Scenario.SLOW_APPROACH, 160.0),
    "side-flight": (Scenario.SIDE_FLIGHT, 240.0),
    "aggressive-turns": (Scenario.AGGRESSIVE_TURNS, 160.0),
}
"""Family name -> (scenario, flight length [s])."""


def _fix(rate_hz: float, delay_s: float = FIX_DELAY_S, **kw) -> FixParams:
    return FixParams(rate_hz=rate_hz, delay_s=delay_s, sigma_h=FIX_SIGMA_M, sigma_v=FIX_SIGMA_M, **kw)


REGIMES: dict[str, FixParams] = {
    "2hz": _fix(2.0),
    "1hz-nodelay": _fix(1.0, delay_s=0.0),
    "15s": _fix(1.0 / 15.0),
    "2hz-outliers": _fix(2.0, outlier_rate=0.05, outlier_magnitude=60.0),
    "2hz-outage": _fix(2.0, outages=(OUTAGE,)),
}
"""Fix regime name -> the simulator's fix model."""

GRADE_NAMES = ("tactical", "adis16448", "mpu6000")
QUICK = dict(families=("hover-then-go", "aggressive-turns"), grades=("adis16448", "mpu6000"),
             regimes=("2hz", "2hz-outage"), seeds=(1,))

COLUMNS = ("family", "grade", "regime", "seed", "mode", "start", "div", "on_rmse", "on_max", "fin_rmse",
           "fin_max", "out_max", "nees3s", "resets", "wall", "error")


@dataclass(frozen=True)
class Task:
    """One flight of the matrix (every mode runs on it)."""

    family: str
    grade: str
    regime: str
    seed: int
    modes: tuple[str, ...]


# --------------------------------------------------------------------------- one cell


def _errors(traj, gt):
    """(t, error vectors (N, 3)) of ``traj`` against the ground truth, inside its span."""
    t = np.asarray(traj.t, dtype=float)
    inside = (t >= gt.t[0]) & (t <= gt.t[-1])
    return t[inside], traj.p[inside] - gt.interpolate(t[inside]).p, (
        None if traj.cov_p is None else np.asarray(traj.cov_p)[inside])


def cell_metrics(res, gt, outages, sigma: float = FIX_SIGMA_M) -> dict:
    """The table's numbers for one run (see the module docstring)."""
    from vgnav.metrics.stats import error_stats, nees_values

    out: dict = {}
    online = res.online
    t_start = res.stats.t_online_start
    main = online if online is not None else res.final
    if t_start is None:
        t_start = float(main.t[0]) if len(main) else float("nan")
    out["start"] = float(t_start)
    for key, traj in (("on", online), ("fin", res.final)):
        if traj is None or len(traj) == 0:
            out[f"{key}_rmse"] = out[f"{key}_max"] = float("nan")
            continue
        _t, e, _c = _errors(traj, gt)
        st = error_stats(e)
        out[f"{key}_rmse"], out[f"{key}_max"] = st.rmse, st.max
    t, e, cov = _errors(main, gt)
    norm = np.linalg.norm(e, axis=1)
    check = t >= t_start + SETTLE_S
    in_outage = np.zeros(t.shape, dtype=bool)
    for start, dur in outages:
        in_outage |= (t >= start) & (t < start + dur)
        check &= ~((t >= start) & (t < start + dur + SETTLE_S))
    out["div"] = bool(np.any(norm[check] > DIVERGED_SIGMAS * sigma))
    out["out_max"] = float(norm[in_outage].max()) if outages and in_outage.any() else float("nan")
    if cov is not None and len(t):
        out["nees3s"] = float(np.mean(nees_values(e, cov) <= NEES_3SIGMA))
    else:
        out["nees3s"] = float("nan")
    out["resets"] = int(getattr(res.stats, "resets", 0) or 0)
    out["wall"] = float(res.stats.wall_time)
    return out


def run_task(task: Task) -> tuple[list[dict], float]:
    """Simulate the task's flight and run every mode on it; never raises.

    Returns:
        (rows, seconds spent simulating).
    """
    from vgnav.estimation.driver import run_estimator
    from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
    from vgnav.runner import estimator_config
    from vgnav.sim import SimConfig, simulate
    from vgnav.sim.imu_grades import apply_grade, grade

    key = dict(family=task.family, grade=task.grade, regime=task.regime, seed=task.seed)
    scenario, duration = FAMILIES[task.family]
    fix = REGIMES[task.regime]
    t0 = time.perf_counter()
    try:
        cfg = apply_grade(SimConfig(scenario, seed=task.seed, duration=duration, fix=fix), grade(task.grade))
        flight = simulate(cfg)
        stream = flight_stream(flight)
        gt = groundtruth_trajectory(flight)
    except Exception as exc:  # a failed simulation fails every mode of the flight
        msg = f"simulate: {type(exc).__name__}: {exc}"
        return [dict(key, mode=m, error=msg) for m in task.modes], time.perf_counter() - t0
    t_sim = time.perf_counter() - t0
    rows = []
    for name in task.modes:
        mode = EstimatorMode(name)
        w0 = time.perf_counter()
        try:
            res = run_estimator(stream, estimator_config(flight, mode, EstimatorConfig()))
            row = dict(key, mode=name, **cell_metrics(res, gt, fix.outages))
        except Exception as exc:  # failed to initialise, or raised: a failed cell, not a failed matrix
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            frames = traceback.extract_tb(exc.__traceback__)
            where = next((f for f in reversed(frames) if f"{os.sep}vgnav{os.sep}" in f.filename), frames[-1])
            row = dict(key, mode=name, wall=time.perf_counter() - w0,
                       error=f"{type(exc).__name__}: {text[:160]} ({os.path.basename(where.filename)}:{where.lineno})")
        rows.append(row)
    return rows, t_sim


# --------------------------------------------------------------------------- table


def _fmt(v, width: int, prec: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return f"{'-':>{width}}"
    if isinstance(v, bool):
        return f"{'yes' if v else 'no':>{width}}"
    if isinstance(v, int):
        return f"{v:>{width}d}"
    return f"{v:>{width}.{prec}f}"


HEAD = (f"{'family':<16} {'grade':<9} {'regime':<12} {'seed':>4} {'mode':<9} {'start':>6} {'div':>4} "
        f"{'on rmse':>7} {'on max':>7} {'fin rmse':>8} {'fin max':>7} {'out max':>7} {'nees3s':>6} "
        f"{'resets':>6} {'wall':>6}  note")


def format_row(r: dict) -> str:
    err = r.get("error")
    return (f"{r['family']:<16} {r['grade']:<9} {r['regime']:<12} {r['seed']:>4} {r['mode']:<9} "
            f"{_fmt(r.get('start'), 6)} {_fmt(r.get('div'), 4)} {_fmt(r.get('on_rmse'), 7, 2)} "
            f"{_fmt(r.get('on_max'), 7)} {_fmt(r.get('fin_rmse'), 8, 2)} {_fmt(r.get('fin_max'), 7)} "
            f"{_fmt(r.get('out_max'), 7)} {_fmt(r.get('nees3s'), 6, 3)} {_fmt(r.get('resets'), 6)} "
            f"{_fmt(r.get('wall'), 6)}  {'FAILED ' + err if err else ''}")


def summary(rows: list[dict]) -> str:
    """Median and worst per mode (online RMSE / max; batch: final), divergences, failures."""
    lines = [f"{'mode':<9} {'cells':>5} {'failed':>6} {'div':>4} {'med rmse':>8} {'worst rmse':>10} "
             f"{'med max':>7} {'worst max':>9} {'med nees3s':>10} {'med start':>9} {'med wall':>8}  worst cell"]
    for mode in [m.value for m in EstimatorMode]:
        rs = [r for r in rows if r["mode"] == mode]
        if not rs:
            continue
        ok = [r for r in rs if not r.get("error")]
        key = "fin" if mode == EstimatorMode.BATCH.value else "on"

        def col(name):
            return np.array([r.get(name, np.nan) for r in ok], dtype=float)

        rmse, mx = col(f"{key}_rmse"), col(f"{key}_max")
        worst = ""
        if ok and np.isfinite(rmse).any():
            w = ok[int(np.nanargmax(rmse))]
            worst = f"{w['family']}/{w['grade']}/{w['regime']}/{w['seed']}"

        def med(x):
            return float(np.nanmedian(x)) if np.isfinite(x).any() else float("nan")

        def top(x):
            return float(np.nanmax(x)) if np.isfinite(x).any() else float("nan")

        lines.append(f"{mode:<9} {len(rs):>5} {len(rs) - len(ok):>6} {sum(bool(r.get('div')) for r in ok):>4} "
                     f"{_fmt(med(rmse), 8, 2)} {_fmt(top(rmse), 10, 2)} {_fmt(med(mx), 7)} {_fmt(top(mx), 9)} "
                     f"{_fmt(med(col('nees3s')), 10, 3)} {_fmt(med(col('start')), 9)} "
                     f"{_fmt(med(col('wall')), 8)}  {worst}")
    lines.append("rmse/max: online estimate (batch: final) [m]; div = cells that diverged; nees3s = share "
                 "of samples inside the 3-sigma NEES bound (ideal 0.997)")
    return "\n".join(lines)


def write_csv(path: str, rows: list[dict]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in COLUMNS})


# --------------------------------------------------------------------------- main


def build_tasks(families, grades, regimes, seeds, modes) -> list[Task]:
    return [Task(f, g, r, s, tuple(modes)) for f in families for g in grades for r in regimes for s in seeds]


def estimate_full(rows: list[dict], sim_times: list[tuple[Task, float]], workers: int, n_seeds: int = 3) -> str:
    """Full-matrix time extrapolated from this run: seconds per flight-second per mode and grade."""
    per: dict[tuple[str, str], list[float]] = {}
    for r in rows:
        dur = FAMILIES[r["family"]][1]
        if r.get("wall") is not None and math.isfinite(r["wall"]):
            per.setdefault((r["mode"], r["grade"]), []).append(r["wall"] / dur)
    sim_rate: dict[str, list[float]] = {}
    for task, ts in sim_times:
        sim_rate.setdefault(task.grade, []).append(ts / FAMILIES[task.family][1])
    flight_s = sum(d for _s, d in FAMILIES.values()) * len(REGIMES) * n_seeds
    total = 0.0
    for g in GRADE_NAMES:
        rates = [np.mean(v) for (m, gg), v in per.items() if gg == g]
        if not rates:  # a grade not run: use the mean over the grades that were
            rates = [np.mean(v) for v in per.values()]
        total += flight_s * (sum(rates) / max(1, len(rates)) * len(EstimatorMode))
        sr = sim_rate.get(g) or [x for v in sim_rate.values() for x in v]
        total += flight_s * float(np.mean(sr)) if sr else 0.0
    n = len(FAMILIES) * len(GRADE_NAMES) * len(REGIMES) * n_seeds
    return (f"full matrix ({len(FAMILIES)} families x {len(GRADE_NAMES)} grades x {len(REGIMES)} regimes x "
            f"{n_seeds} seeds = {n} flights, {n * len(EstimatorMode)} runs): ~{total / 3600:.1f} CPU-hours, "
            f"~{total / 3600 / max(1, workers):.1f} h on {workers} workers (extrapolated per flight-second "
            "from this run; heavier families cost more)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny subset: " + ", ".join(
        f"{k} {' '.join(map(str, v))}" for k, v in QUICK.items()))
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2; 1 = in this process)")
    p.add_argument("--csv", metavar="PATH", help="also write the table as CSV")
    p.add_argument("--families", nargs="+", choices=list(FAMILIES))
    p.add_argument("--grades", nargs="+", choices=list(GRADE_NAMES))
    p.add_argument("--regimes", nargs="+", choices=list(REGIMES))
    p.add_argument("--seeds", type=int, default=3, help="seeds 1..N (default 3)")
    p.add_argument("--modes", nargs="+", choices=[m.value for m in EstimatorMode],
                   default=[m.value for m in EstimatorMode])
    args = p.parse_args(argv)
    if args.workers < 1:
        p.error("--workers must be >= 1")
    sel = dict(QUICK) if args.quick else dict(families=tuple(FAMILIES), grades=GRADE_NAMES,
                                              regimes=tuple(REGIMES), seeds=tuple(range(1, args.seeds + 1)))
    for name in ("families", "grades", "regimes"):
        if getattr(args, name):
            sel[name] = tuple(getattr(args, name))
    tasks = build_tasks(sel["families"], sel["grades"], sel["regimes"], sel["seeds"], args.modes)
    print(f"{len(tasks)} flights x {len(args.modes)} modes on {args.workers} worker(s)", file=sys.stderr)
    wall0 = time.perf_counter()
    rows: list[dict] = []
    sim_times: list[tuple[Task, float]] = []
    if args.workers == 1:
        results = map(run_task, tasks)
        pool = None
    else:
        pool = multiprocessing.get_context("spawn").Pool(args.workers, maxtasksperchild=4)
        results = pool.imap(run_task, tasks)
    try:
        for k, (task, (task_rows, t_sim)) in enumerate(zip(tasks, results)):
            rows += task_rows
            sim_times.append((task, t_sim))
            print(f"[{k + 1}/{len(tasks)}] {task.family} {task.grade} {task.regime} seed {task.seed} "
                  f"({time.perf_counter() - wall0:.0f} s)", file=sys.stderr)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    elapsed = time.perf_counter() - wall0
    print(HEAD)
    print("-" * len(HEAD))
    for r in rows:
        print(format_row(r))
    print()
    print(summary(rows))
    print()
    cpu = sum(r.get("wall") or 0.0 for r in rows) + sum(ts for _t, ts in sim_times)
    print(f"this run: {len(tasks)} flights, {len(rows)} runs, {elapsed:.0f} s wall on {args.workers} worker(s) "
          f"({cpu:.0f} s in simulation and estimation)")
    print(estimate_full(rows, sim_times, args.workers))
    if args.csv:
        write_csv(args.csv, rows)
        print(f"CSV: {args.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
