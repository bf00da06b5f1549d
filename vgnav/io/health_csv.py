"""Health-flag and innovation files written beside each estimator output.

``DIR/<name>_health.csv`` (one row per state of ``DIR/<name>.tum``, same stamps)::

    #timestamp [ns],flags,seconds_unaided
    1700000000200000000,init|aided,0.2

``flags`` is the ``|``-joined set of health flags (docs/estimation.md, "Health
flags"; ``fault_<kind>`` entries from docs/faults.md); ``seconds_unaided`` the time
since (online) / to the nearest (final) absolute aiding measurement [s], ``inf`` when
there was none.

``DIR/<name>_innovations.csv`` (one row per absolute measurement the estimator
applied, at its capture time)::

    #timestamp [ns],sensor,innovation_norm,nis,accepted
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vgnav.errors import FormatError
from vgnav.estimation.health import HealthTrack, Innovation, format_flags
from vgnav.flight import s_to_ns
from vgnav.io.atomic import atomic_path

HEALTH_HEADER = "#timestamp [ns],flags,seconds_unaided"
INNOVATIONS_HEADER = "#timestamp [ns],sensor,innovation_norm,nis,accepted"


def _num(x: float) -> str:
    return "inf" if np.isinf(x) else f"{x:.6g}"


def write_health_csv(path: str | Path, track: HealthTrack, t0_ns: int) -> None:
    """Write ``track`` (times on the estimator clock, seconds since ``t0_ns``) atomically."""
    stamps = s_to_ns(track.t, t0_ns)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(HEALTH_HEADER + "\n")
            for s, f, u in zip(stamps.tolist(), track.flags, track.seconds_unaided.tolist()):
                fh.write(f"{s},{format_flags(f)},{_num(u)}\n")


def read_health_csv(path: str | Path) -> tuple[np.ndarray, tuple[frozenset[str], ...], np.ndarray]:
    """Read a health file: ``(stamps_ns (N,) int64, flags per row, seconds_unaided (N,))``."""
    p = Path(path)
    stamps, flags, unaided = [], [], []
    with open(p, encoding="utf-8") as fh:
        for n, line in enumerate(fh, start=1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.split(",")
            if len(parts) != 3:
                raise FormatError(p, f"expected 3 fields ({HEALTH_HEADER[1:]}), got {len(parts)}", line=n)
            try:
                stamps.append(int(parts[0]))
                unaided.append(float(parts[2]))
            except ValueError:
                raise FormatError(p, "expected an integer stamp and a number", line=n) from None
            flags.append(frozenset(x for x in parts[1].split("|") if x))
    return np.asarray(stamps, np.int64), tuple(flags), np.asarray(unaided, float)


def write_innovations_csv(path: str | Path, innovations: tuple[Innovation, ...], t0_ns: int) -> None:
    """Write the innovations (capture-time stamps) atomically, in capture order."""
    rows = sorted(innovations, key=lambda m: m.t)
    stamps = s_to_ns(np.array([m.t for m in rows], float), t0_ns) if rows else np.zeros(0, np.int64)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(INNOVATIONS_HEADER + "\n")
            for s, m in zip(stamps.tolist(), rows):
                fh.write(f"{s},{m.sensor},{_num(m.norm)},{_num(m.nis)},{int(bool(m.accepted))}\n")
