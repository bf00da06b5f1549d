"""The fix-clock check inside a run (vgnav.estimation.fix_clock via the driver), fault case B8.

Against the simulator's ground truth of when each fix was captured: fixes written 2 s late
on a turning flight give a ``time_offset`` fault near -2 s, although the run also resets
to the fixes (the check used to be skipped on such runs); the clean flights, slow ones
included, give none.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import pytest

from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.stream import flight_stream
from vgnav.runner import estimator_config
from vgnav.cli.main import main
from vgnav.io.flight_reader import read_flight
from vgnav.sim import Scenario


def _run(tmp_path, scenario, seed, mode, late_s=0.0):
    out = tmp_path / f"{scenario.value}-{seed}"
    if not out.exists():  # as a user makes it: `vgnav simulate`, 2 Hz fixes, no camera
        assert main(["simulate", scenario.value, "--out", str(out), "--seed", str(seed), "--duration", "90",
                     "--fix-rate", "2", "--no-camera"]) == 0
    fl = read_flight(out)
    if late_s:
        d = int(late_s * 1e9)
        fl = replace(fl, fix=replace(fl.fix, stamps_ns=fl.fix.stamps_ns + d, arrival_ns=fl.fix.arrival_ns + d))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_estimator(flight_stream(fl), estimator_config(fl, mode, EstimatorConfig()))
    return [e for e in res.faults if e.kind == "time_offset"]


@pytest.mark.parametrize("mode", [EstimatorMode.ISAM2, EstimatorMode.FILTER])
def test_fixes_two_seconds_late_on_turns_are_flagged(tmp_path, mode):
    ev = _run(tmp_path, Scenario.AGGRESSIVE_TURNS, 2, mode, late_s=2.0)
    assert len(ev) == 1
    d = float(ev[0].detail.split("offset ")[1].split(" ")[0])
    assert -2.5 < d < -1.5, ev[0].detail


@pytest.mark.parametrize("scenario,seed,mode", [
    (Scenario.AGGRESSIVE_TURNS, 2, EstimatorMode.ISAM2),
    (Scenario.HOVER_THEN_GO, 2, EstimatorMode.FILTER),
    (Scenario.HOVER_THEN_GO, 1, EstimatorMode.ISAM2),
    (Scenario.SLOW_APPROACH, 2, EstimatorMode.FILTER),
])
def test_clean_flights_have_no_clock_fault(tmp_path, scenario, seed, mode):
    assert _run(tmp_path, scenario, seed, mode) == []
