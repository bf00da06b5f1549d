"""Write faults into a flight directory's files, as a user's data would carry them.

Used by the property tests (``tests/test_faults_property.py``) and the fault table
(``benchmarks/bench_faults.py``); works on the EuRoC/ASL files (``mav0/<sensor>/data.csv``)
so the faulted flight goes through the real loaders. Units: metres, m/s^2, rad/s,
seconds; ``where`` is a relative position in the file (0..1), ``size`` a relative
magnitude (0..1) mapped to the ranges below.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path


class FaultKind(Enum):
    """Which fault :func:`inject_faults` writes."""

    BARO_STEP = "baro_step"          # a +/-10..60 m step from `where` on (sign: size > 0.5 -> +)
    BARO_ABSURD = "baro_absurd"      # one sample at 50 km (size > 0.5) or -5 km
    IMU_SPIKE = "imu_spike"          # 1..5 accel-x samples of 100..500 m/s^2
    IMU_CLIP = "imu_clip"            # a 0.1..0.5 s plateau at 34.9 rad/s / 156.9 m/s^2 (200 Hz)
    IMU_GAP = "imu_gap"              # 0.2..3 s of IMU samples removed (200 Hz)
    FIX_DUPLICATE = "fix_duplicate"  # one fix repeated 2..10 times
    FIX_OUTLIER = "fix_outlier"      # one fix displaced 30..200 m east


@dataclass(frozen=True)
class Fault:
    """One fault: kind, relative position in the flight (0..1), relative size (0..1)."""

    kind: FaultKind
    where: float
    size: float


def _rows(path: Path) -> tuple[str, list[list[str]]]:
    lines = path.read_text().rstrip("\n").split("\n")
    return lines[0], [ln.split(",") for ln in lines[1:]]


def _write(path: Path, header: str, rows: list[list[str]]) -> None:
    path.write_text(header + "\n" + "\n".join(",".join(r) for r in rows) + "\n")


def inject_faults(flight: str | Path, faults: list[Fault] | list[tuple[str, float, float]]) -> None:
    """Edit ``flight``'s imu0, baro0 and fix0 ``data.csv`` in place.

    Args:
        flight: a flight directory (``mav0/imu0``, ``mav0/baro0``, ``mav0/fix0``).
        faults: :class:`Fault` items, or ``(kind value, where, size)`` tuples.
    """
    root = Path(flight) / "mav0"
    imu_p, baro_p, fix_p = (root / s / "data.csv" for s in ("imu0", "baro0", "fix0"))
    h_imu, imu = _rows(imu_p)
    h_baro, baro = _rows(baro_p)
    h_fix, fix = _rows(fix_p)
    drop_imu: set[int] = set()
    for f in faults:
        if not isinstance(f, Fault):
            f = Fault(FaultKind(f[0]), float(f[1]), float(f[2]))
        kind, where, size = f.kind, f.where, f.size
        if kind is FaultKind.BARO_STEP:
            step = (10.0 + 50.0 * size) * (1 if size > 0.5 else -1)
            for r in baro[int(where * len(baro)):]:
                r[1] = repr(float(r[1]) + step)
        elif kind is FaultKind.BARO_ABSURD:
            baro[int(where * len(baro))][1] = "50000.0" if size > 0.5 else "-5000.0"
        elif kind is FaultKind.IMU_SPIKE:
            k0 = int(where * len(imu))
            for k in range(k0, k0 + 1 + int(4 * size)):
                imu[k][4] = repr(100.0 + 400.0 * size)
        elif kind is FaultKind.IMU_CLIP:
            k0 = int(where * len(imu))
            for k in range(k0, k0 + 20 + int(80 * size)):
                imu[k][1], imu[k][4] = "34.9", "156.9"
        elif kind is FaultKind.IMU_GAP:
            k0 = int(where * len(imu))
            drop_imu.update(range(k0, k0 + 40 + int(560 * size)))
        elif kind is FaultKind.FIX_DUPLICATE:
            k = int(where * len(fix))
            fix[k + 1:k + 1] = [list(fix[k]) for _ in range(1 + int(9 * size))]
        elif kind is FaultKind.FIX_OUTLIER:
            k = int(where * len(fix))
            fix[k][2] = repr(float(fix[k][2]) + 30.0 + 170.0 * size)
    imu = [r for k, r in enumerate(imu) if k not in drop_imu]
    _write(imu_p, h_imu, imu)
    _write(baro_p, h_baro, baro)
    _write(fix_p, h_fix, fix)


__all__ = ["Fault", "FaultKind", "inject_faults"]
