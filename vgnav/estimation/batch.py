"""Batch solve of a whole graph: Levenberg-Marquardt with an exact convergence report,
the better of several estimates, and marginal covariances from one QR factorisation.

Pure functions over GTSAM objects (no vgnav state), used by the batch mode of the
driver and by ``benchmarks/bench_batch.py``:

* :func:`solve_batch` runs ``gtsam.LevenbergMarquardtOptimizer`` one ``iterate()`` at a
  time with GTSAM's own stopping rule (relative / absolute decrease, error threshold,
  iteration limit), so the :class:`BatchReport` says exactly how it ended: iterations,
  initial and final error, the last relative decrease, damping, and whether it stopped
  on a limit (the iteration limit, or GTSAM giving up at the damping ceiling, which
  ``optimize()`` would silently report as convergence).
* :func:`best_of` picks, among candidate estimates of the same keys (e.g. LM's solution
  and iSAM2's final estimate), the one that explains the graph best (lowest error).
* :func:`batch_covariances` linearises the graph once at the solution, eliminates it once
  into a Bayes tree with Householder QR (COLAMD ordering) and reads every requested
  marginal from that one tree. ``gtsam.Marginals`` offers only Cholesky in the Python
  wheel (GTSAM 4.3.0), which throws "Indeterminant linear system" on IMU graphs
  (measured: the 300 s simulated survey), and an iSAM2 pass does the same QR
  elimination plus its own bookkeeping (~1.4x slower, docs/estimation.md).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from enum import Enum

import gtsam
import numpy as np

from vgnav.estimation.backends import position_covariance_world

#: Linear solvers :func:`solve_batch` accepts (``LevenbergMarquardtParams.setLinearSolverType``).
LINEAR_SOLVERS = ("MULTIFRONTAL_QR", "SEQUENTIAL_QR", "MULTIFRONTAL_CHOLESKY", "SEQUENTIAL_CHOLESKY")


class StopReason(Enum):
    """Why :func:`solve_batch` stopped (``BatchReport.stopped_on``)."""

    CONVERGED = "converged"            # a tolerance (relative, absolute decrease or error) was met
    MAX_ITERATIONS = "max_iterations"  # the iteration limit, before a tolerance was met
    LAMBDA_LIMIT = "lambda_limit"      # no step decreased the error even at the largest damping
    NOT_FINITE = "not_finite"          # the graph error became NaN / inf
    SOLVER_FAILED = "solver_failed"    # the linear solver threw (estimate of the last good iteration)

    @property
    def on_limit(self) -> bool:
        """Stopped on a limit before meeting the tolerances."""
        return self in (StopReason.MAX_ITERATIONS, StopReason.LAMBDA_LIMIT)


@dataclass(frozen=True)
class BatchReport:
    """How one Levenberg-Marquardt solve ended (what ``metrics.json`` reports).

    Attributes:
        iterations: accepted LM iterations (``LevenbergMarquardtOptimizer.iterations()``).
        initial_error, final_error: graph error (0.5 x sum of squared whitened residuals,
            robust kernels applied) at the start and at the returned estimate.
        relative_decrease: relative error decrease of the last iteration,
            ``(e_prev - e_last) / e_prev`` (what the relative tolerance is tested on).
        stopped_on: why it stopped (:class:`StopReason`; ``optimize()`` would call a
            lambda-limit stop convergence).
        solver: ``"LevenbergMarquardt/<linear solver>/<ordering>"``.
        lambda_final: LM damping after the last iteration.
        seconds: wall time of the solve [s].
        start: index of the start (or candidate) the returned estimate came from
            (0: ``initial``; k: ``alternatives[k - 1]`` of :func:`solve_batch`).
        fixes_rejected: position fixes removed as outliers after the first solve
            (:func:`reject_outliers`; 0 when not used).
    """

    iterations: int
    initial_error: float
    final_error: float
    relative_decrease: float
    stopped_on: StopReason
    solver: str
    lambda_final: float
    seconds: float
    start: int = 0
    fixes_rejected: int = 0

    @property
    def converged(self) -> bool:
        """LM met one of its tolerances."""
        return self.stopped_on is StopReason.CONVERGED

    @property
    def stopped_on_limit(self) -> bool:
        """LM stopped on the iteration limit or the damping ceiling."""
        return self.stopped_on.on_limit

    def as_dict(self) -> dict:
        """JSON-friendly (enums as their values, non-finite floats as None)."""
        d = asdict(self)
        d["stopped_on"] = self.stopped_on.value
        d["converged"] = self.converged
        d["stopped_on_limit"] = self.stopped_on_limit
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def lm_params(max_iterations: int = 50, rel_tol: float = 1e-6, abs_tol: float = 1e-5,
              linear_solver: str = "MULTIFRONTAL_QR", ordering: str = "COLAMD") -> gtsam.LevenbergMarquardtParams:
    """The LM parameters :func:`solve_batch` uses (GTSAM defaults otherwise: lambda 1e-5,
    factor 10, upper bound 1e5, error tolerance 0).

    ``abs_tol`` 1e-5 is GTSAM's default; ``rel_tol`` 1e-6 is vgnav's (GTSAM's is 1e-5).
    """
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 1):
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    for name, v in (("rel_tol", rel_tol), ("abs_tol", abs_tol)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    if linear_solver not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver must be one of {', '.join(LINEAR_SOLVERS)}, got {linear_solver!r}")
    p = gtsam.LevenbergMarquardtParams()
    p.setLinearSolverType(linear_solver)
    p.setOrderingType(ordering)
    p.setMaxIterations(int(max_iterations))
    p.setRelativeErrorTol(float(rel_tol))
    p.setAbsoluteErrorTol(float(abs_tol))
    return p


def _graph_error(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> float:
    try:
        e = float(graph.error(values))
    except (RuntimeError, IndexError, ValueError):  # a key missing from values, a failed evaluation
        return math.inf
    return e if math.isfinite(e) else math.inf


def _solve_once(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, p: gtsam.LevenbergMarquardtParams,
                solver: str) -> tuple[gtsam.Values, BatchReport]:
    t0 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, p)
    e0 = float(opt.error())
    rel_tol, abs_tol, err_tol = p.getRelativeErrorTol(), p.getAbsoluteErrorTol(), p.getErrorTol()
    max_it, lam_max = p.getMaxIterations(), p.getlambdaUpperBound()
    rel = math.nan
    reason = StopReason.CONVERGED
    if not math.isfinite(e0):
        reason = StopReason.NOT_FINITE
    elif not e0 <= err_tol:
        current = e0
        calls = 0
        while True:
            try:
                opt.iterate()
            except (RuntimeError, IndexError) as exc:  # GTSAM's exceptions (indeterminant system, ...)
                warnings.warn(f"Levenberg-Marquardt failed in iteration {opt.iterations() + 1} ({_first_line(exc)}); "
                              "keeping its last estimate")
                reason = StopReason.SOLVER_FAILED
                break
            calls += 1
            new = float(opt.error())
            if not math.isfinite(new):
                reason = StopReason.NOT_FINITE
                break
            decrease = current - new
            rel = decrease / current if current > 0 else 0.0
            # GTSAM's checkConvergence (NonlinearOptimizer.cpp), applied to the same numbers
            tol_met = new <= err_tol or rel <= rel_tol or decrease <= abs_tol
            if decrease <= 0.0 and opt.lambda_() >= lam_max:
                reason = StopReason.LAMBDA_LIMIT  # GTSAM gave up: no step decreased the error
                break
            if tol_met:
                break
            if opt.iterations() >= max_it or calls >= max_it:
                reason = StopReason.MAX_ITERATIONS
                break
            current = new
    values = opt.values()
    report = BatchReport(iterations=int(opt.iterations()), initial_error=e0, final_error=float(opt.error()),
                         relative_decrease=float(rel), stopped_on=reason, solver=solver,
                         lambda_final=float(opt.lambda_()), seconds=time.perf_counter() - t0)
    return values, report


def solve_batch(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int = 50,
                rel_tol: float = 1e-6, abs_tol: float = 1e-5, linear_solver: str = "MULTIFRONTAL_QR",
                *, ordering: str = "COLAMD", alternatives: Sequence[gtsam.Values] = ()
                ) -> tuple[gtsam.Values, BatchReport]:
    """Levenberg-Marquardt over ``graph`` from ``initial``, with an exact report.

    Same stopping rule as ``LevenbergMarquardtOptimizer.optimize()`` (stop when the
    relative decrease <= ``rel_tol``, the absolute decrease <= ``abs_tol`` or the error
    <= GTSAM's error tolerance, or after ``max_iterations``), run one ``iterate()`` at a
    time so the report tells which of them ended it; the estimate is the same.

    Args:
        graph, initial: the problem (``initial`` holds every key of the graph).
        max_iterations, rel_tol, abs_tol, linear_solver, ordering: see :func:`lm_params`.
            MULTIFRONTAL_QR: GTSAM's default Cholesky throws on solvable IMU graphs.
        alternatives: other estimates of the same keys (e.g. iSAM2's final estimate). If
            one explains the graph better (lower error) than LM's solution from
            ``initial``, LM is run again from the best of them and the better solution is
            kept (``BatchReport.start`` says which; its ``seconds`` cover both runs).

    Returns:
        (estimate, report). A linear-solver exception does not propagate: the last
        estimate is returned with ``stopped_on == SOLVER_FAILED`` (and a warning).
    """
    p = lm_params(max_iterations, rel_tol, abs_tol, linear_solver, ordering)
    solver = f"LevenbergMarquardt/{linear_solver}/{ordering}"
    t0 = time.perf_counter()
    values, report = _solve_once(graph, initial, p, solver)
    if not alternatives:
        return values, report
    k = best_of(graph, [values, *alternatives], strict=False)
    if k > 0:
        values2, report2 = _solve_once(graph, alternatives[k - 1], p, solver)
        if report2.final_error < report.final_error:
            values, report = values2, replace(report2, start=k)
    return values, replace(report, seconds=time.perf_counter() - t0)


def squared_mahalanobis(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> float:
    """Squared Mahalanobis norm of a noise-model factor's residual at ``values``, without
    its robust kernel (``inf`` when it cannot be evaluated)."""
    try:
        e = np.asarray(factor.unwhitenedError(values), float)
        nm = factor.noiseModel()
        w = nm.unweightedWhiten(e) if isinstance(nm, gtsam.noiseModel.Robust) else nm.whiten(e)
    except (RuntimeError, IndexError, AttributeError, TypeError):
        return math.inf
    d = float(np.dot(w, w))
    return d if math.isfinite(d) else math.inf


def reject_outliers(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                    candidate: Callable[[gtsam.NonlinearFactor], bool], gate: Callable[[int], float]
                    ) -> tuple[gtsam.NonlinearFactorGraph, int]:
    """``graph`` without the candidate factors whose residual at ``values`` fails the gate.

    The batch counterpart of the online innovation gate: each candidate (e.g. a
    position fix) is tested on its own squared Mahalanobis residual at the batch
    solution against ``gate(dim)`` (a chi-square quantile). A smoothed residual is
    smaller than an innovation, so the same quantile is conservative.

    Returns:
        (graph, number removed). The input graph is returned as is when none fails.
    """
    drop = set()
    for k in range(graph.size()):
        f = graph.at(k)
        if f is not None and candidate(f) and squared_mahalanobis(f, values) > gate(int(f.dim())):
            drop.add(k)
    if not drop:
        return graph, 0
    out = gtsam.NonlinearFactorGraph()
    for k in range(graph.size()):
        if k not in drop and graph.at(k) is not None:
            out.add(graph.at(k))
    return out, len(drop)


def solve_with_outliers(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                        candidate: Callable[[gtsam.NonlinearFactor], bool], gate: Callable[[int], float],
                        *, max_iterations: int = 50, rounds: int = 2
                        ) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, BatchReport]:
    """LM, then up to ``rounds`` times: drop the candidates failing the gate and re-solve.

    Each solve keeps the better (lower graph error) of LM's result and its start
    (:func:`best_of`): the result never explains its graph worse than ``initial`` does.
    ``BatchReport.fixes_rejected`` counts the dropped factors; ``initial_error`` is the
    first solve's, ``iterations`` and ``seconds`` add up over the solves.

    Returns:
        (the final graph, its solution, the report).
    """
    t0 = time.perf_counter()
    start, iterations, rejected, e0 = initial, 0, 0, None
    for r in range(rounds + 1):
        values, rep = solve_batch(graph, start, max_iterations)
        if best_of(graph, [values, start], strict=False) == 1:
            values = start
            rep = replace(rep, final_error=_graph_error(graph, start), start=1)
        iterations += rep.iterations
        e0 = rep.initial_error if e0 is None else e0
        if r == rounds:
            break
        graph2, n = reject_outliers(graph, values, candidate, gate)
        if n == 0:
            break
        graph, start, rejected = graph2, values, rejected + n
    return graph, values, replace(rep, iterations=iterations, initial_error=e0, fixes_rejected=rejected,
                                  seconds=time.perf_counter() - t0)


def best_of(graph: gtsam.NonlinearFactorGraph, candidates: Sequence[gtsam.Values], *, strict: bool = True) -> int:
    """Index of the candidate estimate with the lowest ``graph.error`` (the first on ties).

    A candidate whose error cannot be evaluated (a key of the graph missing) or is not
    finite never wins. With none usable: ``ValueError`` (``strict``) or -1.
    """
    errors = [_graph_error(graph, c) for c in candidates]
    if not errors or not any(math.isfinite(e) for e in errors):
        if strict:
            raise ValueError("best_of: no candidate with a finite graph error")
        return -1
    return int(np.argmin(errors))


def batch_covariances(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, pose_keys: Sequence[int],
                      *, world_position: bool = True, ordering: str = "COLAMD") -> list[np.ndarray]:
    """Marginal covariances of ``pose_keys`` at ``values`` from ONE QR factorisation.

    The graph is linearised once at ``values`` and eliminated once into a
    ``GaussianBayesTree`` with ``gtsam.EliminateQR`` (``ordering``: COLAMD or METIS);
    every marginal is then read from that tree (GTSAM caches the shortcuts it builds).

    Args:
        graph, values: the problem and its solution.
        pose_keys: the keys (e.g. ``X(i)``) whose marginals are wanted.
        world_position: return each pose's world-frame position covariance
            ``R Sigma_trans R^T`` (3x3; the keys must be Pose3); False: the raw marginal
            (6x6 [rot, trans] body tangent for a Pose3).

    Returns:
        One matrix per key, in order. If the linear system cannot be factorised, or one
        key's marginal cannot be read (a singular system), those entries are all-NaN
        matrices (and a warning says how many): callers flag them as inconsistent.
    """
    keys = [int(k) for k in pose_keys]
    if not keys:
        return []

    def nan_for(k: int) -> np.ndarray:
        d = 3 if world_position else _tangent_dim(values, k)
        return np.full((d, d), np.nan)

    try:
        lin = graph.linearize(values)
        if ordering == "METIS":
            order = gtsam.Ordering.MetisGaussianFactorGraph(lin)
        elif ordering == "COLAMD":
            order = gtsam.Ordering.ColamdGaussianFactorGraph(lin)
        else:
            raise ValueError(f"ordering must be COLAMD or METIS, got {ordering!r}")
        tree = lin.eliminateMultifrontal(order, gtsam.EliminateQR)
    except (RuntimeError, IndexError) as exc:
        warnings.warn(f"batch covariances: the QR factorisation failed ({_first_line(exc)}); all NaN")
        return [nan_for(k) for k in keys]
    out: list[np.ndarray] = []
    failed = 0
    for k in keys:
        try:
            c = np.asarray(tree.marginalCovariance(k), float)
        except (RuntimeError, IndexError):
            c = None
        if c is None or not np.all(np.isfinite(c)):
            failed += 1
            out.append(nan_for(k))
            continue
        out.append(position_covariance_world(values.atPose3(k), c) if world_position else c)
    if failed:
        warnings.warn(f"batch covariances: {failed} of {len(keys)} marginals could not be computed "
                      "(singular system); they are NaN")
    return out


def _first_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's message (GTSAM's run to a page)."""
    return next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)


def _tangent_dim(values: gtsam.Values, key: int) -> int:
    """Tangent dimension of ``key`` in ``values`` (Pose3 6, Vector n, Double 1, ...)."""
    one = gtsam.Values()
    for suffix in ("Pose3", "Vector", "ConstantBias", "Double", "Point3", "Rot3"):
        try:
            v = getattr(values, "at" + suffix)(key)
        except (RuntimeError, TypeError, IndexError):
            continue
        one.insert(key, v)
        return int(one.dim())
    raise KeyError(f"key {gtsam.DefaultKeyFormatter(key)} has a type batch_covariances cannot size")


def chi2_gate(quantile: float) -> Callable[[int], float]:
    """``dof -> chi-square quantile`` (``chi2.ppf(q, k) = 2 P^-1(k/2, q)``; scipy.special only)."""
    from scipy.special import gammaincinv

    cache: dict[int, float] = {}

    def gate(dof: int) -> float:
        if dof not in cache:
            cache[dof] = float(2.0 * gammaincinv(0.5 * dof, quantile))
        return cache[dof]
    return gate


def is_position_fix(f: gtsam.NonlinearFactor) -> bool:
    """Whether ``f`` is a position-fix factor (what :func:`reject_outliers` may drop in batch)."""
    return isinstance(f, (gtsam.GPSFactor, gtsam.GPSFactorArm))


def solve_run_graph(factors: Sequence[gtsam.NonlinearFactor], initial: gtsam.Values, pose_keys: Sequence[int], *,
                    max_iterations: int = 50, gate_quantile: float = 0.999, outlier_rounds: int = 2,
                    covariances: bool = True) -> tuple[gtsam.Values, list[np.ndarray] | None, BatchReport]:
    """The batch mode's end of run: LM with fix-outlier rejection, then the covariances.

    Args:
        factors: every factor of the run's graph. initial: LM's start (every key).
        pose_keys: the pose keys whose world position covariances are wanted.
        max_iterations: LM iterations per solve. gate_quantile, outlier_rounds: see
            :func:`solve_with_outliers` (position fixes are the candidates).
        covariances: compute them (:func:`batch_covariances`, one factorisation).

    Returns:
        (solution, covariances or None, report).
    """
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        graph.add(f)
    graph, values, report = solve_with_outliers(graph, initial, is_position_fix, chi2_gate(gate_quantile),
                                                max_iterations=max_iterations, rounds=outlier_rounds)
    covs = batch_covariances(graph, values, pose_keys) if covariances else None
    return values, covs, report


__all__ = ["BatchReport", "LINEAR_SOLVERS", "StopReason", "batch_covariances", "best_of", "lm_params",
           "chi2_gate", "is_position_fix", "reject_outliers", "solve_batch", "solve_run_graph",
           "solve_with_outliers", "squared_mahalanobis"]
