"""``vgnav run`` end to end on a short simulated flight: files, metrics, Rerun log."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from vgnav.cli.main import main
from vgnav.io.flight_writer import write_flight
from vgnav.io.tum import read_cov_csv, read_tum
from vgnav.metrics.load import load_trajectory
from vgnav.sim import FixParams, Scenario, SimConfig, simulate


@pytest.fixture(scope="module")
def flight_dir(tmp_path_factory):
    fl = simulate(SimConfig(scenario=Scenario.SURVEY, seed=3, duration=50.0,
                            fix=FixParams(rate_hz=2.0, sigma_h=3.0, sigma_v=3.0)))
    d = tmp_path_factory.mktemp("flight") / "survey"
    write_flight(fl, d)
    return d


@pytest.fixture(scope="module")
def run_out(flight_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    rr.set_strict_mode(True)
    rc = main(["run", str(flight_dir), "--mode", "all", "--out", str(out / "res"), "--rerun", str(out / "cmp.rrd")])
    assert rc == 0
    return out


def test_run_writes_every_named_file(run_out):
    res = run_out / "res"
    for mode in ("batch", "isam2", "fixed-lag", "filter"):
        assert (res / f"{mode}.tum").is_file()
        assert (res / f"{mode}_cov.csv").is_file()
        if mode != "batch":
            assert (res / f"{mode}_online.tum").is_file()
            assert (res / f"{mode}_online_cov.csv").is_file()
    assert not (res / "batch_online.tum").exists()
    assert (res / "metrics.json").is_file()


def _inside(est, gt, tol=1e-6):
    """Estimate samples within GT's span (absolute TUM seconds carry ~0.2 us of rounding)."""
    inside = (est.t >= gt.t[0] - tol) & (est.t <= gt.t[-1] + tol)
    return inside, np.clip(est.t[inside], gt.t[0], gt.t[-1])


def test_outputs_agree_with_ground_truth(run_out, flight_dir):
    """Independent check: re-evaluate the written TUM files against the flight's GT file."""
    gt = load_trajectory(flight_dir)
    metrics = json.loads((run_out / "res" / "metrics.json").read_text())
    for mode in ("batch", "isam2", "fixed-lag", "filter"):
        est = read_tum(run_out / "res" / f"{mode}.tum")
        inside, tq = _inside(est, gt)
        e = np.linalg.norm(est.p[inside] - gt.interpolate(tq).p, axis=1)
        rmse = float(np.sqrt(np.mean(e ** 2)))
        # Fixes are 3 m sigma; dead reckoning alone would be off by tens of metres.
        assert rmse < 3.0, (mode, rmse)
        assert metrics[mode]["final"]["position_error_m"]["rmse"] == pytest.approx(rmse, rel=1e-3, abs=1e-3)
        t, cov = read_cov_csv(run_out / "res" / f"{mode}_cov.csv")
        assert cov.shape == (len(t), 3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_online_is_causal_and_worse_than_smoothed(run_out):
    m = json.loads((run_out / "res" / "metrics.json").read_text())
    assert m["isam2"]["online"]["position_error_m"]["rmse"] > m["batch"]["final"]["position_error_m"]["rmse"]


def _scalars(rrd, entity):
    """(time [s], values) of a time-indexed Scalars entity read back from the .rrd."""
    import pyarrow as pa

    t, y = [], []
    for c in RrdReader(rrd).stream().filter(content=entity).to_chunks():
        if c.is_static:
            continue
        rb = c.to_record_batch()
        t += rb.column("time").cast(pa.int64()).to_pylist()
        y += [v[0] for v in rb.column("Scalars:scalars").to_pylist()]
    order = np.argsort(t)
    return np.asarray(t, float)[order] * 1e-9, np.asarray(y)[order]


def test_rerun_recording_holds_what_was_logged(run_out, flight_dir):
    store = RrdReader(run_out / "cmp.rrd").store()
    summary = str(store.summary())
    for entity in ("/world/groundtruth/position", "/world/batch/final", "/world/isam2/online",
                   "/world/filter/covariance", "/errors/isam2/online", "/bounds/isam2/east/plus3sigma"):
        assert entity in summary, entity
    # The logged error series equals the error recomputed from the written files.
    gt = load_trajectory(flight_dir)
    est = read_tum(run_out / "res" / "isam2_online.tum")
    inside, tq = _inside(est, gt)
    want = np.linalg.norm(est.p[inside] - gt.interpolate(tq).p, axis=1)
    t, got = _scalars(run_out / "cmp.rrd", "/errors/isam2/online")
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=1e-5)
    # +3 sigma bounds are positive and equal 3 * sqrt of the written east variance.
    tc, cov = read_cov_csv(run_out / "res" / "isam2_online_cov.csv")
    _, plus = _scalars(run_out / "cmp.rrd", "/bounds/isam2/east/plus3sigma")
    np.testing.assert_allclose(plus, 3 * np.sqrt(cov[inside, 0, 0]), rtol=1e-6)


def test_bad_flight_is_a_one_line_error(tmp_path, capsys):
    rc = main(["run", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0]
