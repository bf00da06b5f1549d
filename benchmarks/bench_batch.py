"""Batch mode cost: the whole ``vgnav run --mode batch`` against a plain GTSAM script, same flight.

Prints figures only (no assertions; nothing is kept unless ``--keep DIR``). One simulated
300 s survey flight (``vgnav.sim``, seed 1, no camera: IMU 200 Hz, 1 Hz fixes 0.485 s late
with sigma 3 m horizontal / 5 m vertical, barometer 20 Hz) is written to a temporary
folder, then, in ONE benchmark process:

(a) ``vgnav run FLIGHT --mode batch --out DIR`` as a subprocess (wall time, and CPU time
    from ``RUSAGE_CHILDREN``), RMSE from its ``metrics.json``;
(b) a plain GTSAM script (:func:`plain_gtsam`, this file's own code, not vgnav's driver):
    ``read_flight``, ``PreintegratedCombinedMeasurements`` between 5 Hz keyframes (the params
    of ``vgnav.estimation.factors.preintegration_params``, zero-order hold per sample),
    ``GPSFactor`` (Huber 1.345, the fix sigmas) at each fix's nearest keyframe (capture
    time; the delay is ignored), ``BarometricFactor`` with a bias random walk at the nearest
    keyframe, priors like vgnav's, initial values from IMU dead reckoning blended toward a
    local fit of the fixes, then ``LevenbergMarquardtOptimizer`` with MULTIFRONTAL_QR, 50
    iterations, relative tolerance 1e-6 (vgnav's settings); timed in-process and, for a
    whole-process figure like (a), as a subprocess of this script (``--plain FLIGHT``);
(c) vgnav's internal split, in-process (``runner.run_flight`` + ``write_outputs`` with timers
    patched around its phases: the fixed-lag pre-pass that builds the graph and LM's start,
    LM, covariances, health/evaluation, output files), and interpreter start + imports;
(d) the batch covariances at the LM solution, each way: ``gtsam.Marginals`` (Cholesky),
    vgnav's current ``batch_position_covariances`` (Marginals, then an iSAM2 QR pass),
    ``vgnav.estimation.batch.batch_covariances`` (one linearisation, one QR elimination into a
    Bayes tree; COLAMD and METIS orderings);
(e) prototypes of cheaper batch runs (``run_estimator`` with patches made here only): a
    shorter fixed lag, fewer pre-pass flushes, no optimisation in the pre-pass at all,
    ``solve_batch`` and ``batch_covariances`` in place of the current calls.

Run: ``PYTHONPATH=. python benchmarks/bench_batch.py [--repeat 3] [--duration 300]
[--seed 1] [--flight DIR] [--only whole split cov proto] [--keep DIR]``.

Measured 2026-12-20 on the 2-core development machine while other sessions' jobs kept its
load average at 5-7 (wall times inflated 2-3x; the CPU times are the steadier figures), gtsam
4.3.0, the working tree of that day (other sessions' uncommitted driver/timeline changes in it):
see docs/estimation.md, "Batch: convergence and cost", for the table and the analysis.
"""

from __future__ import annotations

import os

# Tiny dense matrices: multi-threaded BLAS only adds hand-off latency (as in the vgnav CLI).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections import Counter, defaultdict  # noqa: E402
from contextlib import ExitStack, contextmanager  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402
from unittest import mock  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402
from gtsam.symbol_shorthand import B, V, X, Z  # noqa: E402

from vgnav.estimation.factors import ImuModelConfig, preintegration_params  # noqa: E402
from vgnav.io.flight_reader import read_flight  # noqa: E402

GRAVITY = 9.80665
HUBER_K = 1.345
LM_MAX_ITERATIONS = 50
LM_REL_TOL = 1e-6
KEYFRAME_HZ = 5.0
RATIO_TARGET = 2.0


# -- (b) the plain GTSAM script ------------------------------------------------------------------

def _local_fit(tf: np.ndarray, pf: np.ndarray, tk: np.ndarray, half: float = 3.0):
    """Position, velocity, acceleration at times tk from a quadratic fit of the fixes within +-half s."""
    P, Vel, A = (np.zeros((tk.size, 3)) for _ in range(3))
    lo, hi = np.searchsorted(tf, tk - half), np.searchsorted(tf, tk + half)
    for k, t in enumerate(tk):
        a, b = int(lo[k]), int(hi[k])
        if b - a < 4:
            a, b = max(0, min(a, tf.size - 4)), min(tf.size, max(b, a + 4))
        dt = tf[a:b] - t
        c, *_ = np.linalg.lstsq(np.column_stack([np.ones_like(dt), dt, 0.5 * dt * dt]), pf[a:b], rcond=None)
        P[k], Vel[k], A[k] = c
    return P, Vel, A


def _attitude(v: np.ndarray, a: np.ndarray) -> gtsam.Rot3:
    """Body z along the specific force a - g (thrust), body x toward the course."""
    f = a + np.array([0.0, 0.0, GRAVITY])
    z = f / np.linalg.norm(f)
    yaw = np.arctan2(v[1], v[0])
    y = np.cross(z, [np.cos(yaw), np.sin(yaw), 0.0])
    y /= np.linalg.norm(y)
    return gtsam.Rot3(np.column_stack([np.cross(y, z), y, z]))


def _kpa(h: float) -> float:
    """Pressure [kPa] whose ``BarometricFactor.heightOut`` is h [m]."""
    return 101.29 * ((288.14 - 0.00649 * h) / 288.08) ** 5.256


@dataclass
class PlainResult:
    wall: float
    cpu: float
    read: float
    build: float
    lm: float
    iterations: int
    initial_error: float
    final_error: float
    states: int
    factors: int
    rmse: float
    rmse_interp: float  # linear interpolation of the fixes at the keyframes

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def plain_gtsam(flight_dir: str | Path, blend: tuple[float, float, float] = (0.1, 0.1, 0.05)) -> PlainResult:
    """The plain script: read, preintegrate, build the IMU + fix + baro graph, LM. Timed to LM's end."""
    w0, c0 = time.perf_counter(), time.process_time()
    fl = read_flight(flight_dir)
    w_read = time.perf_counter()
    t0 = fl.imu.stamps_ns[0]
    ti = (fl.imu.stamps_ns - t0) * 1e-9
    gyro, acc = fl.imu.gyro, fl.imu.accel
    tf = (fl.fix.stamps_ns - t0) * 1e-9
    pf, sf = fl.fix.position, fl.fix.sigma
    baro = fl.sensor("baro")
    tb = (baro.stamps_ns - t0) * 1e-9
    sb = baro.sigma if baro.sigma is not None else 0.5
    params = preintegration_params(ImuModelConfig(noise=fl.imu.noise, body_T_imu=fl.imu.body_T_sensor))
    tk = np.arange(tf[0], ti[-1] + 1e-9, 1.0 / KEYFRAME_HZ)
    n = tk.size
    P, Vel, A = _local_fit(tf, pf, tk)
    g = gtsam.NonlinearFactorGraph()
    init = gtsam.Values()
    nav = gtsam.NavState(gtsam.Pose3(_attitude(Vel[0], A[0]), P[0]), Vel[0])
    s0 = float(np.sqrt(np.mean(sf[:4] ** 2)))
    g.add(gtsam.PriorFactorPose3(X(0), nav.pose(), gtsam.noiseModel.Diagonal.Sigmas(np.r_[0.05, 0.05, 0.5, [s0] * 3])))
    g.add(gtsam.PriorFactorVector(V(0), Vel[0], gtsam.noiseModel.Isotropic.Sigma(3, 3.0)))
    g.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(),
                                        gtsam.noiseModel.Diagonal.Sigmas(np.r_[[0.1] * 3, [0.003] * 3])))
    g.add(gtsam.PriorFactorDouble(Z(0), 0.0, gtsam.noiseModel.Isotropic.Sigma(1, 3.0)))
    bias0 = gtsam.imuBias.ConstantBias()
    al, be, ga = blend
    edges = np.searchsorted(ti, tk, side="right") - 1
    for k in range(n):
        if k > 0:
            ta, tb_ = tk[k - 1], tk[k]
            pim = gtsam.PreintegratedCombinedMeasurements(params, bias0)
            for j in range(int(edges[k - 1]), int(edges[k]) + 1):  # zero-order hold, clipped
                lo = max(ti[j], ta)
                hi = min(ti[j + 1], tb_) if j + 1 < ti.size else tb_
                if hi - lo > 1e-12:
                    pim.integrateMeasurement(acc[j], gyro[j], hi - lo)
            g.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
            g.add(gtsam.BetweenFactorDouble(Z(k - 1), Z(k), 0.0,
                                            gtsam.noiseModel.Isotropic.Sigma(1, 0.05 * np.sqrt(tb_ - ta))))
            # dead reckoning, blended toward the fix fit (a complementary filter)
            nav = pim.predict(nav, bias0)
            R = nav.pose().rotation()
            R = R.compose(gtsam.Rot3.Expmap(ga * gtsam.Rot3.Logmap(R.between(_attitude(Vel[k], A[k])))))
            p = nav.pose().translation()
            v = nav.velocity()
            nav = gtsam.NavState(gtsam.Pose3(R, p + al * (P[k] - p)), v + be * (Vel[k] - v))
        init.insert(X(k), nav.pose())
        init.insert(V(k), nav.velocity())
        init.insert(B(k), bias0)
        init.insert(Z(k), 0.0)
    nearest = np.clip(np.rint((np.r_[tf, tb] - tk[0]) * KEYFRAME_HZ).astype(int), 0, n - 1)
    huber = gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K)
    for k in range(tf.size):
        if tf[k] >= tk[0] - 1e-6:
            model = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Diagonal.Sigmas(sf[k]))
            g.add(gtsam.GPSFactor(X(int(nearest[k])), pf[k], model))
    bn = gtsam.noiseModel.Isotropic.Sigma(1, sb)
    for k in range(tb.size):
        if tb[k] >= tk[0] - 0.5 / KEYFRAME_HZ:
            i = int(nearest[tf.size + k])
            g.add(gtsam.BarometricFactor(X(i), Z(i), _kpa(float(baro.altitude[k])), bn))
    w_build = time.perf_counter()
    p = gtsam.LevenbergMarquardtParams()
    p.setLinearSolverType("MULTIFRONTAL_QR")
    p.setMaxIterations(LM_MAX_ITERATIONS)
    p.setRelativeErrorTol(LM_REL_TOL)
    opt = gtsam.LevenbergMarquardtOptimizer(g, init, p)
    e0 = opt.error()
    sol = opt.optimize()
    w1, c1 = time.perf_counter(), time.process_time()
    # accuracy (not timed)
    gt = fl.groundtruth
    tg = (gt.stamps_ns - t0) * 1e-9
    ref = np.column_stack([np.interp(tk, tg, gt.p[:, c]) for c in range(3)])
    est = np.array([sol.atPose3(X(k)).translation() for k in range(n)])
    lin = np.column_stack([np.interp(tk, tf, pf[:, c]) for c in range(3)])
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))  # noqa: E731
    return PlainResult(wall=w1 - w0, cpu=c1 - c0, read=w_read - w0, build=w_build - w_read, lm=w1 - w_build,
                       iterations=int(opt.iterations()), initial_error=float(e0), final_error=float(opt.error()),
                       states=n, factors=int(g.size()), rmse=rms(est - ref), rmse_interp=rms(lin - ref))


# -- helpers -------------------------------------------------------------------------------------

def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_subprocess(cmd: list[str]) -> tuple[float, float, str]:
    """(wall, CPU, stdout) of one subprocess."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    c0, w0 = _child_cpu(), time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    w, c = time.perf_counter() - w0, _child_cpu() - c0
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({out.returncode}): {out.stderr[-2000:]}")
    return w, c, out.stdout


def vgnav_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("vgnav")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-c", "import sys; from vgnav.cli.main import main; sys.exit(main())"]


def run_cli(flight: Path, out: Path) -> tuple[float, float, dict]:
    if out.exists():
        shutil.rmtree(out)
    w, c, _ = run_subprocess([*vgnav_cmd(), "run", str(flight), "--mode", "batch", "--out", str(out)])
    return w, c, json.loads((out / "metrics.json").read_text())


class Timers:
    """Accumulating wall timers around functions (patched for one block)."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.calls: Counter = Counter()

    def wrap(self, name: str, fn):
        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.total[name] += time.perf_counter() - t
                self.calls[name] += 1
        return timed

    @contextmanager
    def patch(self, targets: list[tuple[object, str, str]]):
        with ExitStack() as stack:
            for owner, attr, name in targets:
                if hasattr(owner, attr):
                    stack.enter_context(mock.patch.object(owner, attr, self.wrap(name, getattr(owner, attr))))
            yield self


def load_avg() -> str:
    try:
        return " / ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "?"


def best_med(xs: list[float]) -> str:
    return f"{min(xs):6.2f} / {statistics.median(xs):6.2f}"


# -- (a) + (b) -----------------------------------------------------------------------------------

def section_whole(flight: Path, repeat: int, work: Path) -> dict:
    print("\n== (a) vgnav run --mode batch  vs  (b) plain GTSAM script, same flight ==")
    a_w, a_c, b_w, b_c, s_w, s_c = [], [], [], [], [], []
    metrics = plain = None
    for r in range(repeat):  # interleaved, so load changes hit all alike
        w, c, metrics = run_cli(flight, work / "cli-out")
        a_w.append(w)
        a_c.append(c)
        plain = plain_gtsam(flight)
        b_w.append(plain.wall)
        b_c.append(plain.cpu)
        w, c, _ = run_subprocess([sys.executable, __file__, "--plain", str(flight)])
        s_w.append(w)
        s_c.append(c)
        print(f"  repeat {r + 1}: vgnav {a_w[-1]:.2f} s (cpu {a_c[-1]:.2f}), plain in-process {b_w[-1]:.2f} s "
              f"(cpu {b_c[-1]:.2f}), plain subprocess {s_w[-1]:.2f} s (cpu {s_c[-1]:.2f})  [load {load_avg()}]",
              flush=True)
    m = metrics["batch"]
    rmse_v = m["final"]["position_error_m"]["rmse"]
    print(f"{'':44s}{'wall best / median [s]':>24s}{'CPU best / median [s]':>24s}   RMSE [m]")
    print(f"  (a) vgnav run --mode batch (subprocess)   {best_med(a_w):>24s}{best_med(a_c):>24s}   {rmse_v:.3f}")
    print(f"  (b) plain GTSAM, in-process               {best_med(b_w):>24s}{best_med(b_c):>24s}   {plain.rmse:.3f}")
    print(f"  (b') plain GTSAM, subprocess (whole)      {best_med(s_w):>24s}{best_med(s_c):>24s}")
    print(f"  plain split (last): read_flight {plain.read:.2f} s, preintegrate + build {plain.build:.2f} s, "
          f"LM {plain.lm:.2f} s ({plain.iterations} iterations, error {plain.initial_error:.3g} -> "
          f"{plain.final_error:.6g}); {plain.states} states, {plain.factors} factors")
    print(f"  vgnav: {m['states']} states; in-driver wall {m['wall_time_s']:.2f} s"
          + (f"; LM report {json.dumps(m['batch_solver'])}" if "batch_solver" in m else ""))
    print(f"  linear interpolation of the fixes: RMSE {plain.rmse_interp:.3f} m")
    for label, num, den in (("(a)/(b)  in-process plain", a_w, b_w), ("(a)/(b') subprocess plain", a_w, s_w)):
        print(f"  ratio {label}: wall {min(num) / min(den):.2f} (median {statistics.median(num) / statistics.median(den):.2f})"
              + "".join(f", CPU {min(a_c) / min(c):.2f}" for c in ([b_c] if den is b_w else [s_c]))
              + f"   target <= {RATIO_TARGET:g}")
    return {"a_wall": a_w, "a_cpu": a_c, "b_wall": b_w, "b_cpu": b_c, "s_wall": s_w, "s_cpu": s_c}


# -- (c) vgnav's split ---------------------------------------------------------------------------

def section_split(flight: Path, work: Path, repeat: int) -> None:
    from vgnav import runner
    from vgnav.estimation import backends, driver, timeline
    from vgnav.estimation.config import EstimatorMode
    from vgnav.runner import RunOptions

    print("\n== (c) where vgnav's batch time goes (in-process, best of the repeats) ==")
    imports = ("import vgnav.cli.main, vgnav.cli.cmd_run, vgnav.runner, vgnav.estimation.driver, "
               "vgnav.io.flight_reader, vgnav.io.results_dir, vgnav.progress, vgnav.pipelines.flight_vision")
    probes = {"interpreter start (python -c pass)": "pass",
              "vgnav run's imports (incl. start)": imports,
              "  of which scipy.stats alone (incl. start)": "import scipy.stats",
              "plain script's imports (incl. start)": "import numpy, gtsam, vgnav.io.flight_reader, "
                                                      "vgnav.estimation.factors"}
    for label, code in probes.items():
        ws = [run_subprocess([sys.executable, "-c", code])[0] for _ in range(max(repeat, 2))]
        print(f"  {label:44s} {min(ws):6.2f} s")
    best: dict[str, float] | None = None
    best_calls: Counter = Counter()
    for _ in range(repeat):
        tm = Timers()
        targets = [
            (runner, "flight_stream", "flight_stream"),
            (runner, "run_estimator", "run_estimator"),
            (runner, "_evaluate", "evaluate"),
            (runner, "write_outputs", "write_outputs"),
            (driver._Run, "finish", "finish"),
            (driver, "batch_optimize", "LM"),
            (driver, "batch_position_covariances", "covariances"),
            (driver, "health_track", "health"),
            (backends.IncrementalBackend, "update", "pre: iSAM2 fixed-lag update"),
            (backends.IncrementalBackend, "estimate", "pre: estimate reads"),
            (backends.IncrementalBackend, "position_covariance", "pre: marginal covariances"),
            (backends.IncrementalBackend, "final_estimates", "pre: final_estimates"),
            (timeline.StateTimeline, "add_imu", "pre: timeline.add_imu"),
            (timeline.StateTimeline, "preintegrate", "pre: timeline.preintegrate"),
            (driver._Run, "attach", "pre: attach (gate, monitors, innovations)"),
        ]
        with tm.patch(targets):
            w0 = time.perf_counter()
            fl = read_flight(flight)
            w_read = time.perf_counter() - w0
            outcomes = runner.run_flight(fl, RunOptions(modes=(EstimatorMode.BATCH,)))
            out = work / "split-out"
            if out.exists():
                shutil.rmtree(out)
            runner.write_outputs(fl, outcomes, out)
            total = time.perf_counter() - w0
        tot = dict(tm.total, read_flight=w_read, total=total)
        if best is None or tot["total"] < best["total"]:
            best, best_calls = tot, tm.calls
    t = defaultdict(float, best)
    pre = t["run_estimator"] - t["finish"] - t["health"]
    rows = [
        ("read_flight", t["read_flight"]),
        ("flight_stream", t["flight_stream"]),
        ("run_estimator", t["run_estimator"]),
        ("  pre-pass (driver loop, fixed-lag smoother)", pre),
        ("    iSAM2 fixed-lag update", t["pre: iSAM2 fixed-lag update"]),
        ("    estimate reads", t["pre: estimate reads"]),
        ("    marginal covariances (gate, innovations)", t["pre: marginal covariances"]),
        ("    timeline.add_imu (buffer, gap search)", t["pre: timeline.add_imu"]),
        ("    timeline.preintegrate", t["pre: timeline.preintegrate"]),
        ("    attach (incl. gate/monitor/innovation, nested)", t["pre: attach (gate, monitors, innovations)"]),
        ("  finish (graph, initial values, LM, covariances)", t["finish"]),
        ("    LM (batch_optimize)", t["LM"]),
        ("    covariances (batch_position_covariances)", t["covariances"]),
        ("  health tracks", t["health"]),
        ("evaluate against ground truth", t["evaluate"]),
        ("write_outputs", t["write_outputs"]),
        ("total in-process", t["total"]),
    ]
    for label, v in rows:
        print(f"  {label:52s} {v:6.2f} s")
    print("  calls: " + ", ".join(f"{k.replace('pre: ', '')} {v}" for k, v in sorted(best_calls.items()) if v > 1))


# -- (d) covariances -----------------------------------------------------------------------------

def capture_batch(stream, cfg):
    """Run the driver in batch mode once, capturing the graph, LM's start and its solution."""
    from vgnav.estimation import driver
    cap: dict = {}
    orig = driver.batch_optimize

    def opt(graph, initial, scfg):
        cap.update(graph=graph, initial=initial)
        cap["result"] = orig(graph, initial, scfg)
        return cap["result"]

    with mock.patch.object(driver, "batch_optimize", opt), \
            mock.patch.object(driver, "batch_position_covariances", lambda g, v, idx: None):
        res = driver.run_estimator(stream, replace(cfg, final_covariance=False))
    return cap, res


def section_cov(stream, cfg, repeat: int) -> None:
    from vgnav.estimation.backends import SmootherConfig, batch_position_covariances, isam2_params
    from vgnav.estimation.batch import batch_covariances

    print("\n== (d) batch covariances at the LM solution (every state's position) ==")
    cap, _ = capture_batch(stream, cfg)
    g, sol = cap["graph"], cap["result"]
    idx = sorted(gtsam.Symbol(k).index() for k in sol.keys() if chr(gtsam.Symbol(k).chr()) == "x")
    keys = [X(i) for i in idx]
    print(f"  graph: {g.size()} factors, {sol.size()} variables, {len(keys)} poses")

    def marginals_chol():
        m = gtsam.Marginals(g, sol)
        return [m.marginalCovariance(k) for k in keys]

    def isam2_qr():
        isam = gtsam.ISAM2(isam2_params(SmootherConfig()))
        isam.update(g, sol)
        return [isam.marginalCovariance(k) for k in keys]

    options = [
        ("gtsam.Marginals (Cholesky)", marginals_chol),
        ("current: batch_position_covariances", lambda: batch_position_covariances(g, sol, idx)),
        ("iSAM2 QR pass + marginalCovariance", isam2_qr),
        ("batch_covariances, QR, COLAMD", lambda: batch_covariances(g, sol, keys)),
        ("batch_covariances, QR, METIS", lambda: batch_covariances(g, sol, keys, ordering="METIS")),
    ]
    results = {}
    for label, fn in options:
        times = []
        for _ in range(repeat):
            t = time.perf_counter()
            try:
                out = fn()
            except RuntimeError as exc:
                times.append(time.perf_counter() - t)
                out = f"fails: {str(exc).strip().splitlines()[0][:60]}"
                break
            times.append(time.perf_counter() - t)
        results[label] = out
        print(f"  {label:40s} {min(times) * 1e3:8.0f} ms  " + (out if isinstance(out, str) else ""))
    t = time.perf_counter()
    lin = g.linearize(sol)
    t_lin = time.perf_counter() - t
    t = time.perf_counter()
    lin.eliminateMultifrontal(gtsam.Ordering.ColamdGaussianFactorGraph(lin), gtsam.EliminateQR)
    t_elim = time.perf_counter() - t
    print(f"  (of batch_covariances: linearize {t_lin * 1e3:.0f} ms, COLAMD + QR elimination {t_elim * 1e3:.0f} ms, "
          f"the rest the {len(keys)} marginal reads)")
    ref = results["current: batch_position_covariances"]
    new = results["batch_covariances, QR, COLAMD"]
    if not isinstance(ref, str) and not isinstance(new, str):
        rel = max(float(np.max(np.abs(a - b)) / np.max(np.abs(b))) for a, b in zip(new, ref))
        pd = all(np.linalg.eigvalsh(c).min() > 0 for c in new)
        print(f"  batch_covariances vs current: max relative difference {rel:.1e}; all positive definite: {pd}")


# -- (e) prototypes ------------------------------------------------------------------------------

class GraphOnlyBackend:
    """Prototype pre-pass with no optimisation: each state's estimate is the timeline's IMU
    prediction from the previous state, re-anchored at each position fix (alpha-beta: the
    states from the fix's capture on move by alpha x innovation, their velocities by beta x
    innovation [1/s]). No covariances: the fix gate and the innovations have nothing to use."""

    def __init__(self, blocks, alpha: float = 0.5, beta: float = 0.2) -> None:
        from vgnav.estimation.backends import read_state
        self._read = read_state
        self.blocks, self.alpha, self.beta = blocks, alpha, beta
        self.est: dict = {}
        self.time: dict[int, float] = {}
        self.rebuilds = 0
        self.reset_times: list[float] = []

    def update(self, upd) -> None:
        from vgnav.estimation.timeline import StateEstimate
        for i in upd.new_states:
            self.est[i] = self._read(upd.values, i, self.blocks)
            self.time[i] = upd.timestamps[X(i)]
        for _, f in upd.factors:
            if not isinstance(f, (gtsam.GPSFactor, gtsam.GPSFactorArm)):
                continue
            i = gtsam.Symbol(f.keys()[0]).index()
            if i not in self.est or i not in self.time:
                continue
            d = np.asarray(f.measurementIn()) - self.est[i].nav.pose().translation()
            for j, tj in self.time.items():
                if tj >= self.time[i] - 1e-9:
                    e = self.est[j]
                    pose = e.nav.pose()
                    nav = gtsam.NavState(gtsam.Pose3(pose.rotation(), pose.translation() + self.alpha * d),
                                         e.nav.velocity() + self.beta * d)
                    self.est[j] = StateEstimate(nav, e.bias, e.nuisance)
            if len(self.time) > 64:  # only recent states can still be re-anchored
                for j in sorted(self.time, key=self.time.get)[:-32]:
                    del self.time[j]

    def estimate(self, i: int):
        return self.est[i]

    def position_covariance(self, i: int):
        return None

    def nav_uncertainty(self, i: int):
        return None, None

    def final_estimates(self, indices):
        return {i: self.est[i] for i in indices if i in self.est}


def section_proto(stream, cfg, gt, repeat: int) -> None:
    from vgnav.estimation import driver
    from vgnav.estimation.backends import read_state

    print("\n== (e) prototypes: run_estimator(BATCH) variants (in-process, best of the repeats) ==")

    def rmse(traj) -> float:
        p = np.stack([np.interp(traj.t, gt.t, gt.p[:, k]) for k in range(3)], 1)
        return float(np.sqrt(np.mean(np.sum((traj.p - p) ** 2, 1))))

    def variant(name: str, vcfg, patches=()):
        best = None
        for _ in range(repeat):
            cap: dict = {}
            orig_solve = driver.solve_run_graph

            def solve(factors, initial, pose_keys, **kw):
                t = time.perf_counter()
                out = orig_solve(factors, initial, pose_keys, **kw)
                cap.update(rep=out[2], factors=list(factors), total=time.perf_counter() - t)
                return out

            with ExitStack() as stack:
                stack.enter_context(mock.patch.object(driver, "solve_run_graph", solve))
                for owner, attr, fn in patches:
                    stack.enter_context(mock.patch.object(owner, attr, fn))
                w0, c0 = time.perf_counter(), time.process_time()
                res = driver.run_estimator(stream, vcfg)
                w, c = time.perf_counter() - w0, time.process_time() - c0
            if best is None or c < best[1]:
                best = (w, c, cap, res)
        w, c, cap, res = best
        rep = cap["rep"]
        kinds = Counter(type(f).__name__ for f in cap["factors"])
        print(f"  {name:34s} {w:6.2f} {c:6.2f} {rep.seconds:6.2f} {cap['total'] - rep.seconds:6.2f} "
              f"{rep.iterations:4d} {rep.initial_error:9.2e} {rep.final_error:10.2f} {rmse(res.final):6.3f} "
              f"{kinds['GPSFactor'] + kinds['GPSFactorArm']:5d} {kinds['BarometricFactor']:5d} {len(res.innovations):5d}",
              flush=True)

    print(f"  {'variant':34s} {'wall':>6s} {'CPU':>6s} {'LM':>6s} {'cov':>6s} {'it':>4s} {'e0':>9s} {'e_final':>10s} "
          f"{'RMSE':>6s} {'fixes':>5s} {'baro':>5s} {'innov':>5s}")
    variant("V0 as is (fixed lag 5 s)", cfg)
    variant("V1 pre-pass fixed lag 1.5 s", replace(cfg, fixed_lag=1.5))
    orig_est = driver._Run.estimate

    def flush_every(n):
        def est(self, i):  # predictions chain through the queued (not yet solved) states
            q = self._queued
            if self.cfg.mode.value == "batch" and q.values.exists(X(i)) and len(q.new_states) < n:
                return read_state(q.values, i, self.blocks)
            return orig_est(self, i)
        return est

    variant("V2 pre-pass flush every 5 states", cfg, [(driver._Run, "estimate", flush_every(5))])
    orig_init = driver._Run.__init__

    def graph_only(self, rcfg, blocks):
        orig_init(self, rcfg, blocks)
        self.backend = GraphOnlyBackend(blocks)

    variant("V3 pre-pass without optimisation", cfg, [(driver._Run, "__init__", graph_only)])
    print("  wall/CPU: run_estimator [s]; LM: the solves, cov: the rest of solve_run_graph (covariances) [s]; "
          "it, e0, e_final: its report; RMSE [m] of "
          "the final estimate; fixes/baro: factors in the batch graph; innov: innovations recorded")


# -- main ----------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--flight", type=Path, default=None, help="use this flight instead of simulating one")
    ap.add_argument("--only", nargs="+", choices=("whole", "split", "cov", "proto"), default=None)
    ap.add_argument("--keep", type=Path, default=None, help="keep the simulated flight and outputs here")
    ap.add_argument("--plain", type=Path, default=None, help=argparse.SUPPRESS)  # internal: (b') subprocess
    args = ap.parse_args(argv)
    if args.plain is not None:
        print(json.dumps(plain_gtsam(args.plain).as_dict()))
        return
    warnings.simplefilter("ignore")
    from importlib import metadata

    from vgnav.estimation.config import EstimatorConfig, EstimatorMode
    from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
    from vgnav.runner import estimator_config

    sections = set(args.only or ("whole", "split", "cov", "proto"))
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_batch_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        flight = args.flight
        if flight is None:
            from vgnav.io.flight_writer import write_flight
            from vgnav.sim import Scenario, SimConfig, simulate
            flight = work / "flight"
            if not (flight / "mav0").exists():
                write_flight(simulate(SimConfig(Scenario.SURVEY, seed=args.seed, duration=args.duration)), flight)
        print(f"bench_batch: flight {flight} (survey {args.duration:g} s, seed {args.seed}, no camera); "
              f"gtsam {metadata.version('gtsam')}; {os.cpu_count()} CPUs, load {load_avg()}; repeat {args.repeat}")
        if "whole" in sections:
            section_whole(flight, args.repeat, work)
        if "split" in sections:
            section_split(flight, work, args.repeat)
        if sections & {"cov", "proto"}:
            fl = read_flight(flight)
            stream = flight_stream(fl)
            cfg = estimator_config(fl, EstimatorMode.BATCH, EstimatorConfig())
            if "cov" in sections:
                section_cov(stream, cfg, args.repeat)
            if "proto" in sections:
                section_proto(stream, cfg, groundtruth_trajectory(fl), args.repeat)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
