"""CPU cost of starting the ``vgnav`` command line: ``vgnav --help`` and ``vgnav info FLIGHT``.

Each command runs as a subprocess (``python -m vgnav.cli.main``, the same code as the
``vgnav`` script); its user + system CPU seconds are read with
``resource.getrusage(RUSAGE_CHILDREN)`` before and after. The flight for ``info`` is a
20 s survey without camera, simulated into a temporary folder first. Target: < 0.5 s
CPU each (issue 11 §3). Prints figures only; asserts nothing; writes nothing outside the
temporary folder.

Run: ``PYTHONPATH=. python benchmarks/bench_cli_startup.py [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

TARGET_S = 0.5


def child_cpu(argv: list[str]) -> float:
    """User + system CPU seconds of one subprocess run of ``argv`` (its output discarded)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode not in (0,):
        raise SystemExit(f"{' '.join(argv)} failed ({r.returncode}): {r.stderr.strip()}")
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per command; best and median are printed")
    args = ap.parse_args(argv)
    root = Path(__file__).resolve().parents[1]
    os.environ["PYTHONPATH"] = str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")
    vgnav = [sys.executable, "-m", "vgnav.cli.main"]
    with tempfile.TemporaryDirectory() as tmp:
        flight = Path(tmp) / "f20"
        subprocess.run(vgnav + ["simulate", "survey", "--no-camera", "--duration", "20", "--out", str(flight)],
                       check=True, stdout=subprocess.DEVNULL)
        bare = child_cpu([sys.executable, "-c", "pass"])
        print(f"python startup alone: {bare:.3f} s CPU")
        for name, cmd in (("vgnav --help", vgnav + ["--help"]), ("vgnav info FLIGHT", vgnav + ["info", str(flight)])):
            times = sorted(child_cpu(cmd) for _ in range(max(1, args.repeat)))
            med = times[len(times) // 2]
            verdict = "meets" if med < TARGET_S else "MISSES"
            print(f"{name:<18} best {times[0]:.3f} s, median {med:.3f} s CPU over {len(times)} runs "
                  f"({verdict} the < {TARGET_S:g} s target)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
