"""``vgnav convert FLIGHT --out F --fixes-from-truth``: a flight whose absolute fixes are its
ground truth plus noise (e.g. a EuRoC sequence, which has no GNSS).

EuRoC ships IMU, cameras and a motion-capture ground truth, but no absolute position
sensor, so vgnav's estimators have nothing to start from. This helper samples the truth
position at ``rate_hz`` (from the first truth sample at or after the first IMU sample, to
the last one inside both spans), adds independent Gaussian noise of ``sigma_m`` per axis
(numpy ``default_rng(seed)``: the same seed gives the same file) and writes the result as
``fix0`` (capture = arrival: no delay; sigma = ``sigma_m``). The truth becomes the flight's
``state_groundtruth_estimate0`` when it has none (velocity from central differences of the
positions; biases unknown, written as 0), so ``vgnav run`` scores against it. The world
frame is the truth's (EuRoC: the Vicon frame, z up; no geodetic origin). What was done is
recorded in ``flight.yaml`` as ``fixes_from_truth:``.

Units: seconds, metres; stamps int64 ns on the flight's clock (TUM seconds x 1e9).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from vgnav.errors import VgnavError
from vgnav.flight import NS_PER_S, FixData, Flight, GroundTruth


@dataclass(frozen=True)
class TruthFixOptions:
    """How the fixes are drawn.

    Attributes:
        rate_hz: fix rate [Hz], in (0, 100].
        sigma_m: noise standard deviation per axis [m], in (0, 1000]; also the fixes' sigma.
        seed: random seed (numpy ``default_rng``).
    """

    rate_hz: float = 1.0
    sigma_m: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 100.0):
            raise VgnavError(f"--fix-rate: expected a rate in (0, 100] Hz, got {self.rate_hz!r}")
        if not (math.isfinite(self.sigma_m) and 0.0 < self.sigma_m <= 1000.0):
            raise VgnavError(f"--fix-sigma: expected a standard deviation in (0, 1000] m, got {self.sigma_m!r}")


def find_truth(flight_dir: Path, truth: str | Path | None) -> Path | None:
    """The truth file to use: ``truth`` when given, else None when the flight has its own
    ground truth, else the only ``*.tum`` file next to ``mav0/``.

    Raises:
        VgnavError: no truth anywhere, or several TUM files to choose from.
    """
    if truth is not None:
        p = Path(truth)
        if not p.is_file():
            raise VgnavError(f"--truth {p}: no such file")
        return p
    if (flight_dir / "mav0" / "state_groundtruth_estimate0" / "data.csv").is_file():
        return None
    tums = sorted(flight_dir.glob("*.tum"))
    if len(tums) == 1:
        return tums[0]
    if not tums:
        raise VgnavError(f"{flight_dir}: --fixes-from-truth needs ground truth: the flight has no "
                         "mav0/state_groundtruth_estimate0/data.csv and no *.tum file next to mav0/; pass --truth FILE")
    raise VgnavError(f"{flight_dir}: several TUM files next to mav0/ ({', '.join(t.name for t in tums)}); "
                     "pass --truth FILE")


def add_truth_fixes(flight: Flight, truth_t_s: np.ndarray, truth_p: np.ndarray, truth_q_wxyz: np.ndarray,
                    opts: TruthFixOptions, *, source: str) -> Flight:
    """``flight`` with ``fix0`` drawn from the truth (and the truth as its ground truth when it has none).

    Args:
        truth_t_s: (N,) truth times [s] on the flight's clock (stamps / 1e9), increasing.
        truth_p: (N, 3) positions [m], world frame. truth_q_wxyz: (N, 4) world_R_body, wxyz.
        source: what the truth is (recorded in flight.yaml).

    Raises:
        VgnavError: the truth does not overlap the IMU span, or yields fewer than 2 fixes.
    """
    t = np.asarray(truth_t_s, float)
    p = np.asarray(truth_p, float).reshape(-1, 3)
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise VgnavError(f"{source}: the truth needs at least 2 samples with increasing times")
    imu_ns = np.asarray(flight.imu.stamps_ns, np.int64)
    lo = max(t[0], imu_ns[0] / NS_PER_S)
    hi = min(t[-1], imu_ns[-1] / NS_PER_S)
    if not hi > lo:
        raise VgnavError(f"{source}: the truth ({t[0]:.3f}..{t[-1]:.3f} s) does not overlap the IMU "
                         f"({imu_ns[0] / NS_PER_S:.3f}..{imu_ns[-1] / NS_PER_S:.3f} s): same clock?")
    n = int(math.floor((hi - lo) * opts.rate_hz + 1e-9)) + 1
    if n < 2:
        raise VgnavError(f"{source}: only {n} fix at {opts.rate_hz:g} Hz inside the truth's span; raise --fix-rate")
    # stamps on whole ns, starting at the first truth sample inside the IMU span
    start_ns = int(round(float(t[np.searchsorted(t, lo - 1e-9)]) * NS_PER_S))
    stamps = start_ns + np.round(np.arange(n) / opts.rate_hz * NS_PER_S).astype(np.int64)
    stamps = stamps[stamps <= int(round(hi * NS_PER_S))]
    ts = stamps / NS_PER_S
    clean = np.column_stack([np.interp(ts, t, p[:, k]) for k in range(3)])
    rng = np.random.default_rng(int(opts.seed))
    noisy = clean + rng.normal(0.0, opts.sigma_m, size=clean.shape)
    fix = FixData(stamps_ns=stamps, arrival_ns=stamps.copy(), position=noisy,
                  sigma=np.full(clean.shape, float(opts.sigma_m)))
    extra = dict(flight.extra)
    extra["fixes_from_truth"] = {"truth": source, "rate_hz": float(opts.rate_hz), "sigma_m": float(opts.sigma_m),
                                 "seed": int(opts.seed), "count": int(stamps.size),
                                 "noise": "independent Gaussian per axis, numpy default_rng(seed)",
                                 "delay_s": 0.0}
    gt = flight.groundtruth
    if gt is None:
        stamps_gt = np.round(t * NS_PER_S).astype(np.int64)
        v = np.gradient(p, t, axis=0)
        q = np.asarray(truth_q_wxyz, float).reshape(-1, 4)
        gt = GroundTruth(stamps_ns=stamps_gt, p=p, q_wxyz=q, v=v, b_w=np.zeros_like(p), b_a=np.zeros_like(p))
        extra["fixes_from_truth"]["groundtruth"] = "written from the truth (velocity by central differences, biases 0: unknown)"
    return replace(flight, fix=fix, groundtruth=gt, extra=extra, path=None)


def convert_with_truth_fixes(flight_dir: str | Path, out_dir: str | Path, opts: TruthFixOptions, *,
                             truth: str | Path | None = None, overwrite: bool = False,
                             name: str | None = None) -> Flight:
    """Read the flight directory ``flight_dir``, add truth fixes, write it as ``out_dir`` (atomically).

    Raises:
        VgnavError: not a flight directory, no truth, or any reading / writing refusal.
    """
    from vgnav.io.flight_reader import read_flight
    from vgnav.loaders.base import LoadedLog
    from vgnav.loaders.convert import _check_out, write_loaded
    from vgnav.metrics import load_trajectory

    src = Path(flight_dir)
    if not src.is_dir():
        raise VgnavError(f"{src}: --fixes-from-truth reads a flight directory (e.g. a EuRoC sequence)")
    _check_out(Path(out_dir), overwrite)
    flight = read_flight(src)
    path = find_truth(src, truth)
    if path is None:
        gt = flight.groundtruth
        t, p, q, label = gt.stamps_ns / NS_PER_S, gt.p, gt.q_wxyz, "mav0/state_groundtruth_estimate0/data.csv"
    else:
        tr = load_trajectory(path)
        t, p, q, label = tr.t, tr.p, tr.q_wxyz, path.name
    out = add_truth_fixes(flight, t, p, q, opts, source=label)
    if name is not None:
        if not name.strip():
            raise VgnavError("--name: expected a non-empty flight name")
        out = replace(out, name=name)
    write_loaded(LoadedLog(flight=out), out_dir, overwrite=overwrite)
    return out
