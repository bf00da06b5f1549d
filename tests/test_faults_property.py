"""Property test (hypothesis): a valid flight perturbed by random faults never breaks a run.

Faults are written into the flight's files, as a user's data would carry them (baro
steps and impossible baro values, IMU spikes, clipping plateaus and gaps, duplicated
and outlier fixes). For every perturbed flight ``vgnav run`` must exit 0 and write
finite trajectories, positive-definite covariances and health files, and each estimate
must be *flagged or sane*: either some of its states carry a ``fault_*``,
``inconsistent`` or ``reset`` flag, or its error stays within the faults issue's bounds
of the clean run (final <= 2x clean + 2 m, online <= 3x clean + 5 m). The truth file is
used only to score, never by the estimator.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from vgnav.cli.main import main  # noqa: E402
from vgnav.io.flight_reader import read_flight  # noqa: E402
from vgnav.io.tum import read_tum  # noqa: E402
from vgnav.sim.inject import FaultKind, inject_faults  # noqa: E402

DURATION_S = 30.0


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("prop") / "base"
    assert main(["simulate", "survey", "--no-camera", "--duration", str(DURATION_S), "--out", str(out),
                 "--seed", "3"]) == 0
    return out


@pytest.fixture(scope="module")
def clean(base, tmp_path_factory) -> dict:
    """Clean-run errors per mode and estimate (the bounds' reference)."""
    errs = {}
    for mode in ("filter", "isam2"):
        out = tmp_path_factory.mktemp("prop") / f"clean-{mode}"
        assert main(["run", str(base), "--mode", mode, "--out", str(out)]) == 0
        errs[mode] = {name: _rmse(out / f"{name}.tum", base) for name in _names(mode)}
    return errs


def _names(mode: str) -> tuple[str, str]:
    return mode, f"{mode}_online"


def _rmse(tum: Path, flight: Path) -> float:
    fl = read_flight(flight)
    est = read_tum(tum)
    gt_t = fl.groundtruth.stamps_ns / 1e9
    p_gt = np.column_stack([np.interp(est.t, gt_t, fl.groundtruth.p[:, a]) for a in range(3)])
    return float(np.sqrt(np.mean(np.sum((est.p - p_gt) ** 2, axis=1))))


# One fault: (kind, relative position in the flight in [0.1, 0.9], size in [0, 1]).
FAULT = st.tuples(st.sampled_from([k.value for k in FaultKind]),
                  st.floats(0.1, 0.9), st.floats(0.0, 1.0))


def _apply(flight: Path, faults: list[tuple[str, float, float]]) -> None:
    inject_faults(flight, faults)


def _flags(path: Path) -> set[str]:
    flags: set[str] = set()
    for line in path.read_text().splitlines()[1:]:
        flags.update(line.split(",")[1].split("|"))
    return flags


def _cov_pd(path: Path) -> bool:
    rows = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    for xx, xy, xz, yy, yz, zz in rows[:, 1:7]:
        c = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        if not (np.all(np.isfinite(c)) and np.linalg.eigvalsh(c)[0] > 0):
            return False
    return True


# CI runs a fixed set of examples; VGNAV_PROPERTY_EXPLORE=N explores N fresh random ones.
_EXPLORE = int(os.environ.get("VGNAV_PROPERTY_EXPLORE", "0"))


@settings(max_examples=_EXPLORE or 20, deadline=None, derandomize=not _EXPLORE, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(faults=st.lists(FAULT, min_size=1, max_size=3), mode=st.sampled_from(["filter", "isam2"]))
# found by exploration (2026-12-25): a -10 m step let through a 5-sigma test built on the
# position sigma, fixes gated out, a reset that inflated every state by 1e5 -> "singular
# filter update"; a +50 m step 0.4 s after start-up, before the step detector had a baseline
@example(faults=[("baro_step", 0.25, 0.0)], mode="filter")
@example(faults=[("baro_step", 0.125, 0.8094869375499856)], mode="filter")
@example(faults=[("baro_step", 0.125, 0.8094869375499856)], mode="isam2")
# a +60 m step at / just after the filter's first state (3.0 s): the bias start value and
# the monitor's raw-jump reference must agree on the level at t0
@example(faults=[("baro_step", 0.1, 1.0)], mode="filter")
@example(faults=[("baro_step", 0.1015625, 1.0)], mode="filter")
@example(faults=[("baro_step", 0.109375, 1.0)], mode="filter")
def test_random_faults_are_flagged_or_harmless(base, clean, tmp_path, faults, mode):
    case = tmp_path / f"case-{abs(hash((tuple(faults), mode)))}"
    shutil.rmtree(case, ignore_errors=True)
    shutil.copytree(base, case / "flight")
    _apply(case / "flight", faults)
    out = case / "out"
    assert main(["run", str(case / "flight"), "--mode", mode, "--out", str(out)]) == 0, faults
    assert (out / "complete.json").is_file()
    for name in _names(mode):
        est = read_tum(out / f"{name}.tum")
        assert len(est) > 10 and np.all(np.isfinite(est.p)) and np.all(np.isfinite(est.q_wxyz)), (name, faults)
        assert _cov_pd(out / f"{name}_cov.csv"), (name, faults)
        flags = _flags(out / f"{name}_health.csv")
        flagged = any(f.startswith("fault_") or f in ("inconsistent", "reset") for f in flags)
        err = _rmse(out / f"{name}.tum", case / "flight")
        ref = clean[mode][name]
        bound = 3.0 * ref + 5.0 if name.endswith("_online") else 2.0 * ref + 2.0
        assert flagged or err <= bound, (name, faults, err, bound, sorted(flags))
        # a run that did go wrong must say so: beyond the bound, it is flagged (checked above);
        # and a flagged run never produces kilometre errors on a 30 s flight with fixes
        assert err < 200.0, (name, faults, err)
