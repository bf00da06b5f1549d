"""``vgnav convert FLIGHT --out F --fixes-from-truth``: fixes = ground truth + noise (docs/logs.md)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from vgnav.cli.main import main
from vgnav.io.flight_reader import read_flight
from vgnav.io.flight_writer import write_flight
from vgnav.metrics import load_trajectory
from vgnav.sim import FixParams, Scenario, SimConfig, simulate

DATA = Path(os.environ.get("VGNAV_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
EUROC = DATA / "euroc-v101-excerpt"


@pytest.fixture(scope="module")
def no_fix_flight(tmp_path_factory):
    """A simulated flight without fix0 (only IMU and its ground truth)."""
    fl = simulate(SimConfig(scenario=Scenario.SURVEY, seed=2, duration=30.0, fix=FixParams(rate_hz=1.0)))
    fl = dataclasses.replace(fl, fix=None)
    return write_flight(fl, tmp_path_factory.mktemp("nofix") / "f")


def test_fixes_are_the_truth_plus_noise_of_the_given_sigma(no_fix_flight, tmp_path):
    out = tmp_path / "f"
    assert main(["convert", str(no_fix_flight), "--out", str(out), "--fixes-from-truth", "--fix-rate", "10",
                 "--fix-sigma", "0.7", "--seed", "3"]) == 0
    f = read_flight(out)
    gt = load_trajectory(no_fix_flight)  # the truth, read independently
    t = f.fix.stamps_ns / 1e9
    assert np.all(np.diff(f.fix.stamps_ns) == 100_000_000)  # 10 Hz on whole ns
    assert t[0] >= gt.t[0] and t[-1] <= gt.t[-1]
    assert f.fix.stamps_ns.size == int(np.floor((min(gt.t[-1], f.imu.stamps_ns[-1] / 1e9) - t[0]) * 10 + 1e-6)) + 1
    np.testing.assert_array_equal(f.fix.arrival_ns, f.fix.stamps_ns)
    np.testing.assert_allclose(f.fix.sigma, 0.7)
    resid = f.fix.position - gt.interpolate(t).p
    assert resid.size > 600
    assert abs(resid.std() / 0.7 - 1.0) < 0.1 and abs(resid.mean()) < 0.1
    rec = yaml.safe_load((out / "flight.yaml").read_text())["fixes_from_truth"]
    assert rec["seed"] == 3 and rec["rate_hz"] == 10.0 and rec["count"] == f.fix.stamps_ns.size


def test_the_seed_decides_the_noise(no_fix_flight, tmp_path):
    for name, seed in (("a", "5"), ("b", "5"), ("c", "6")):
        assert main(["convert", str(no_fix_flight), "--out", str(tmp_path / name), "--fixes-from-truth",
                     "--seed", seed]) == 0
    fix = {n: (tmp_path / n / "mav0" / "fix0" / "data.csv").read_bytes() for n in "abc"}
    assert fix["a"] == fix["b"] and fix["a"] != fix["c"]


def test_refusals_are_one_line_and_write_nothing(no_fix_flight, tmp_path, capsys):
    assert main(["convert", str(no_fix_flight), "--out", str(tmp_path / "o"), "--fixes-from-truth",
                 "--truth", str(tmp_path / "missing.tum")]) == 2
    assert "--truth" in capsys.readouterr().err
    assert main(["convert", str(no_fix_flight), "--out", str(tmp_path / "o"), "--fixes-from-truth",
                 "--gnss-delay", "0.1"]) == 2
    assert "flight-log options" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_euroc_as_shipped_gets_fixes_from_its_tum_truth(tmp_path):
    if not EUROC.exists():
        pytest.skip(f"shared test data not available: {EUROC}")
    out = tmp_path / "euroc"
    assert main(["convert", str(EUROC), "--out", str(out), "--fixes-from-truth", "--fix-rate", "1",
                 "--fix-sigma", "0.5", "--seed", "1"]) == 0
    f = read_flight(out)
    truth = load_trajectory(EUROC / "V101_groundtruth.tum")
    assert f.groundtruth is not None and f.groundtruth.stamps_ns.size == len(truth)
    t = f.fix.stamps_ns / 1e9
    assert 140 <= t.size <= 146  # 1 Hz over the 144.7 s the truth and the IMU share
    resid = f.fix.position - truth.interpolate(t).p
    assert 0.35 < resid.std() < 0.65
    assert main(["info", str(out)]) == 0


def test_euroc_runs_with_defaults_and_batch_beats_interpolation(tmp_path):
    """`vgnav run` with its defaults on the real, slow EuRoC flight: it used to refuse to start
    (no course above 2 m/s); it now starts with the heading unknown after 20 s and the batch
    smoother beats linear interpolation of the same noisy 1 Hz fixes (seed 1: 0.32 m against
    0.66 m; the issue asks for at most half, median over seeds, measured 0.49)."""
    if not EUROC.exists():
        pytest.skip(f"shared test data not available: {EUROC}")
    out, res = tmp_path / "euroc", tmp_path / "res"
    assert main(["convert", str(EUROC), "--out", str(out), "--fixes-from-truth", "--fix-rate", "1",
                 "--fix-sigma", "0.5", "--seed", "1"]) == 0
    assert main(["run", str(out), "--mode", "batch", "--out", str(res)]) == 0
    f = read_flight(out)
    truth = load_trajectory(EUROC / "V101_groundtruth.tum")
    est = load_trajectory(res / "batch.tum")
    ft = f.fix.stamps_ns / 1e9
    inside = (est.t >= max(truth.t[0], ft[0])) & (est.t <= min(truth.t[-1], ft[-1]))
    assert inside.sum() > 500
    t = est.t[inside]
    err = np.linalg.norm(est.p[inside] - truth.interpolate(t).p, axis=1)
    interp = np.stack([np.interp(t, ft, f.fix.position[:, a]) for a in range(3)], 1)
    err_i = np.linalg.norm(interp - truth.interpolate(t).p, axis=1)
    rmse, rmse_i = np.sqrt(np.mean(err ** 2)), np.sqrt(np.mean(err_i ** 2))
    assert rmse < 0.6 * rmse_i, (rmse, rmse_i)
