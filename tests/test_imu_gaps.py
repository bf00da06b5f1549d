"""IMU gaps and saturation (faults issue A7 and B6; robust-core issue, "Real IMUs"): every mode
completes across a gap of 0.3 s, 2 s and 10 s (the simulator's IMU dropout) and across a
dropped 0.5 s saturation plateau; the states at the gap carry ``fault_imu_gap`` /
``fault_imu_clip``; the estimate is sane against the clean flight's ground truth
(batch RMSE <= 2x clean + 2 m, online <= 3x clean + 5 m, covariance positive definite)."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.health import covariance_ok
from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
from vgnav.io.flight_writer import write_flight
from vgnav.sim import Scenario, SimConfig, simulate
from vgnav.sim.imu import ImuRealities

BASE = SimConfig(Scenario.SURVEY, seed=0, duration=30.0)
QUICK = (EstimatorMode.BATCH, EstimatorMode.FILTER)
GAP_START = 10.0


def _rmse(traj, gt):
    e = np.linalg.norm(traj.p - gt.interpolate(traj.t).p, axis=1)
    return float(np.sqrt(np.mean(e ** 2)))


def _run_all(fl, modes=tuple(EstimatorMode)):
    gt = groundtruth_trajectory(fl)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stream = flight_stream(fl)
        out = {}
        for mode in modes:
            r = run_estimator(stream, EstimatorConfig(mode=mode))
            out[mode] = (r, _rmse(r.final, gt), None if r.online is None else _rmse(r.online, gt))
    return out


@pytest.fixture(scope="module")
def clean():
    fl = simulate(BASE)
    return fl, _run_all(fl)


def _check(clean_runs, runs, flag, t0, t1):
    for mode, (r, fin, onl) in runs.items():
        _, fin0, onl0 = clean_runs[mode]
        assert fin <= 2 * fin0 + 2.0, (mode, fin, fin0)
        if onl is not None:
            assert onl <= 3 * onl0 + 5.0, (mode, onl, onl0)
        for traj in (r.final, r.online):
            if traj is not None:
                assert np.isfinite(traj.p).all()
                if traj.cov_p is not None:
                    assert all(covariance_ok(c) for c in traj.cov_p), mode
        for h in (r.health_final, r.health_online):
            if h is None:
                continue
            flagged = np.array([flag in f for f in h.flags])
            at_gap = (h.t >= t0 - 1e-6) & (h.t <= t1 + 1e-6)
            assert flagged[at_gap].all() and at_gap.any(), (mode, flag)
            near = (h.t >= t0 - 0.5) & (h.t <= t1 + 0.5)  # the event widens to the nearest state each side
            assert not flagged[~near].any(), (mode, "flagged away from the gap")
            assert flagged.mean() <= 0.1


@pytest.mark.parametrize("length", [10.0, 2.0, 0.3])
def test_imu_gap_is_bridged_and_flagged_in_every_mode(clean, length) -> None:
    fl0, clean_runs = clean
    fl = simulate(replace(BASE, imu_realities=ImuRealities(dropouts=((GAP_START, length),))))
    runs = _run_all(fl, tuple(EstimatorMode) if length >= 2.0 else QUICK)
    for r, *_ in runs.values():
        ev = [e for e in r.faults if e.kind == "imu_gap"]
        assert len(ev) == 1
        # the gap spans the last sample before the dropout to the first after it
        assert ev[0].t_start == pytest.approx(GAP_START - 0.005, abs=1e-6)
        assert ev[0].t_end == pytest.approx(GAP_START + length, abs=1e-6)
        # the states inside the gap (keyframes of the smoothers) are finite and flagged (_check)
        inside = (r.final.t > ev[0].t_start + 1e-6) & (r.final.t < ev[0].t_end - 1e-6)
        assert np.isfinite(r.final.p[inside]).all()
    _check(clean_runs, runs, "fault_imu_gap", GAP_START - 0.005, GAP_START + length)
    # sane after: once the fixes have pulled it back (5 s), the batch error is that of the clean run
    gt = groundtruth_trajectory(fl0)
    r, *_ = runs[EstimatorMode.BATCH]
    after = r.final.t > GAP_START + length + 5.0
    e = np.linalg.norm(r.final.p[after] - gt.interpolate(r.final.t[after]).p, axis=1)
    assert np.sqrt(np.mean(e ** 2)) <= 2 * clean_runs[EstimatorMode.BATCH][1] + 2.0


def test_saturation_plateau_is_bridged_and_flagged(clean) -> None:
    """B6: 0.5 s of gyro x 34.9 rad/s and accel x 156.9 m/s^2 (a 2000 deg/s / 16 g clip)."""
    fl0, clean_runs = clean
    g, a = fl0.imu.gyro.copy(), fl0.imu.accel.copy()
    g[2400:2500, 0] = 34.9
    a[2400:2500, 0] = 156.9
    fl = replace(fl0, imu=replace(fl0.imu, gyro=g, accel=a))
    runs = _run_all(fl)
    t = (fl0.imu.stamps_ns - fl0.t0_ns) * 1e-9
    for r, *_ in runs.values():
        ev = [e for e in r.faults if e.kind == "imu_clip"]
        assert len(ev) == 1 and ev[0].count == 100  # dropped: the hole is bridged as a gap
    _check(clean_runs, runs, "fault_imu_clip", t[2399], t[2500])  # the bridged span


def test_cli_runs_every_mode_across_a_10s_gap(tmp_path, capsys) -> None:
    """A7 through `vgnav run --mode all`: every mode's files are written (batch used to raise)."""
    fl = simulate(replace(BASE, imu_realities=ImuRealities(dropouts=((GAP_START, 10.0),))))
    d = write_flight(fl, tmp_path / "A7")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["run", str(d), "--mode", "all", "--out", str(tmp_path / "o")])
    assert rc == 0
    for mode in ("batch", "isam2", "fixed-lag", "filter"):
        assert (tmp_path / "o" / f"{mode}.tum").is_file()
        text = (tmp_path / "o" / f"{mode}_health.csv").read_text()
        assert "fault_imu_gap" in text
    assert (tmp_path / "o" / "complete.json").is_file()
