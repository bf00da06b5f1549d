"""Fault table (faults issue): each fault x each mode -> RMSE ratio to clean, detections,
flags, wall time.

Prints figures only (no assertions). One simulated 60 s survey (``vgnav simulate survey
--no-camera --duration 60 --seed 0``, what ``../shared/repro/faults-2026-12-20.sh``
starts from) is written to a temporary folder; each fault is written into a copy of
its files (:mod:`vgnav.sim.inject`, or a CLI option for B3) and ``vgnav run --mode all``
runs in this process. Per fault and mode: final and online RMSE against the simulator's
truth, their ratio to the clean run's, the fault kinds detected (``metrics.json`` ->
``health.faults``), the share of final states carrying any ``fault_*`` flag, the worst
flag, and the mode's wall time.

Run: ``OPENBLAS_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_faults.py [--seed 0]
[--only B7,B2]`` (about 2 minutes on one core).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import tempfile
import time
import warnings
from pathlib import Path

from vgnav.cli.main import main
from vgnav.sim.inject import Fault, FaultKind, inject_faults

MODES = ("batch", "isam2", "fixed-lag", "filter")

# name -> (what the repro calls it, faults to write, extra `vgnav run` options)
CASES = {
    "clean": ("-", [], []),
    "B7 baro +50 m at 30 s": ("B7", [Fault(FaultKind.BARO_STEP, 0.5, 0.8)], []),
    "baro -10 m at 15 s": ("B7", [Fault(FaultKind.BARO_STEP, 0.25, 0.0)], []),
    "baro +50 m at 7.5 s": ("B7", [Fault(FaultKind.BARO_STEP, 0.125, 0.8)], []),
    "A10d baro sample at 50 km": ("A10d", [Fault(FaultKind.BARO_ABSURD, 0.5, 1.0)], []),
    "B2 fix repeated 10x": ("B2", [Fault(FaultKind.FIX_DUPLICATE, 0.5, 1.0)], []),
    "fix outlier 200 m": ("-", [Fault(FaultKind.FIX_OUTLIER, 0.5, 1.0)], []),
    "B5 accel spikes 500 m/s^2": ("B5", [Fault(FaultKind.IMU_SPIKE, 0.3, 1.0), Fault(FaultKind.IMU_SPIKE, 0.6, 1.0)], []),
    "B6 0.5 s IMU clip": ("B6", [Fault(FaultKind.IMU_CLIP, 0.5, 1.0)], []),
    "A7 3 s IMU gap": ("A7", [Fault(FaultKind.IMU_GAP, 0.4, 1.0)], []),
    "B3 fixes until 5 s": ("B3", [], ["--fix-until", "5"]),
}


def _flag_share(path: Path) -> tuple[float, str]:
    lines = path.read_text().splitlines()[1:]
    flagged, worst = 0, "aided"
    rank = {"inconsistent": 4, "reset": 2, "dead_reckoning": 1}
    best = 0
    for ln in lines:
        flags = ln.split(",")[1].split("|")
        if any(f.startswith("fault_") for f in flags):
            flagged += 1
        for f in flags:
            r = 3 if f.startswith("fault_") else rank.get(f, 0)
            if r > best:
                best, worst = r, f
    return flagged / max(len(lines), 1), worst


def run_case(flight: Path, work: Path, name: str, faults, opts) -> dict:
    case = work / name.split()[0].replace("/", "_") / str(abs(hash(name)))
    shutil.copytree(flight, case / "flight")
    if faults:
        inject_faults(case / "flight", faults)
    out = case / "out"
    t0 = time.perf_counter()
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        rc = main(["run", str(case / "flight"), "--mode", "all", "--out", str(out), *opts])
    wall = time.perf_counter() - t0
    res = {"rc": rc, "wall": wall, "modes": {}}
    if rc != 0:
        return res
    m = json.loads((out / "metrics.json").read_text())
    for mode in MODES:
        mm = m.get(mode)
        if mm is None:
            continue
        share, worst = _flag_share(out / f"{mode}_health.csv")
        res["modes"][mode] = {
            "final": mm["final"]["position_error_m"]["rmse"],
            "online": (mm.get("online") or {}).get("position_error_m", {}).get("rmse"),
            "kinds": sorted({f["kind"] for f in mm["health"]["faults"]}),
            "flagged": share, "worst": worst, "wall": mm["wall_time_s"],
        }
    return res


def main_bench() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", default="", help="comma-separated case prefixes (e.g. B7,B2)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        flight = work / "base"
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["simulate", "survey", "--no-camera", "--duration", "60", "--seed", str(args.seed),
                         "--out", str(flight)]) == 0
        only = [s for s in args.only.split(",") if s]
        names = [n for n in CASES if n == "clean" or not only or any(n.startswith(o) for o in only)]
        results = {n: run_case(flight, work, n, CASES[n][1], CASES[n][2]) for n in names}
    clean = results["clean"]["modes"]
    print(f"fault table: 60 s simulated survey, seed {args.seed}; RMSE [m] vs truth; ratio = faulted / clean; "
          "flagged = share of final states with a fault_* flag")
    print("| case | mode | final | ratio | online | ratio | detected | flagged | worst flag | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n, r in results.items():
        if r["rc"] != 0:
            print(f"| {n} | all | exit {r['rc']} | | | | | | | {r['wall']:.1f} |")
            continue
        for mode, x in r["modes"].items():
            c = clean.get(mode, {})
            rf = x["final"] / c["final"] if c.get("final") else float("nan")
            on = "–" if x["online"] is None else f"{x['online']:.2f}"
            ro = "–" if x["online"] is None or not c.get("online") else f"{x['online'] / c['online']:.2f}"
            print(f"| {n} | {mode} | {x['final']:.2f} | {rf:.2f} | {on} | {ro} | {', '.join(x['kinds']) or '–'} "
                  f"| {100 * x['flagged']:.1f} % | {x['worst']} | {x['wall']:.2f} |")


if __name__ == "__main__":
    main_bench()
