"""Value checks shared by measurements, sensor plug-ins and writers (numpy only).

Each check raises ``ValueError`` with the offending name and what was expected;
the ``finite_*`` checks return read-only copies so frozen measurements stay frozen.
"""

from __future__ import annotations

import numpy as np


def finite_vector(x: np.ndarray, n: int, name: str) -> np.ndarray:
    """``x`` as a read-only (n,) float array of finite numbers."""
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {x!r}")
    a.setflags(write=False)
    return a


def covariance(c: np.ndarray, n: int, name: str) -> np.ndarray:
    """A finite, symmetric, positive-definite (n, n) covariance (a (n,) vector = diagonal)."""
    m = np.asarray(c, dtype=float)
    if m.shape == (n,):
        m = np.diag(m)
    if m.shape != (n, n) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite {n}x{n} covariance")
    if not np.allclose(m, m.T, atol=1e-12 * max(1.0, float(np.abs(m).max()))):
        raise ValueError(f"{name} must be symmetric")
    if np.linalg.eigvalsh(m).min() <= 0:
        raise ValueError(f"{name} must be positive definite")
    m = m.copy()
    m.setflags(write=False)
    return m


def rigid_transform(T: np.ndarray, name: str) -> np.ndarray:
    """A finite 4x4 rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    m = np.asarray(T, dtype=float)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite 4x4 matrix")
    R = m[:3, :3]
    if (not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0
            or not np.allclose(m[3], [0, 0, 0, 1])):
        raise ValueError(f"{name} must be a rigid transform (orthonormal R, det +1, last row 0 0 0 1)")
    m = m.copy()
    m.setflags(write=False)
    return m


def check_time(t: float, arrival: float | None) -> None:
    """A finite capture time and an arrival (if any) not before it [s]."""
    if not np.isfinite(t):
        raise ValueError("measurement time must be finite")
    if arrival is not None and arrival < t - 1e-12:
        raise ValueError(f"arrival {arrival} precedes capture {t}")


def check_shape(name: str, a: np.ndarray, shape: tuple) -> np.ndarray:
    """``a`` as an array of ``shape`` (None = any length on that axis)."""
    a = np.asarray(a)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    return a


def same_length(what: str, *arrays: np.ndarray) -> None:
    """All arrays have the same first dimension."""
    n = {int(np.asarray(a).shape[0]) for a in arrays}
    if len(n) != 1:
        raise ValueError(f"{what}: arrays have different lengths {sorted(n)}")
