"""The KITTI IMU+GPS example on real data: held-out GPS points are the truth.

On the first 60 s of the sequence (fixes every 10 s, 36 held-out GPS points
after initialisation) the estimators must stay within bounds that the same
IMU without the later fixes (dead reckoning from the initial state) misses by
far. Measured here: batch final 1.15 m, fixed-lag final 1.27 m and online 26 m
(the first 40 s after initialisation are the hardest part of the drive);
dead reckoning 125 m.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from vgnav.errors import FormatError
from vgnav.estimation.config import EstimatorMode
from vgnav.estimation.driver import run_estimator

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "kitti_imu_gps.py"
FINAL_BOUND_M = 5.0    # batch / fixed-lag smoothed estimate at the held-out points
ONLINE_BOUND_M = 50.0  # newest-state estimate, up to 9 s of pure IMU prediction


@pytest.fixture(scope="module")
def K():
    spec = importlib.util.spec_from_file_location("kitti_imu_gps_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


@pytest.fixture(scope="module")
def seq60(K):
    return K.truncate(K.load_kitti(), 60.0)


def test_fixes_and_held_out_points_partition_the_gps(K, seq60):
    stream, truth = K.make_stream(seq60, every=10)
    fix_t = np.array([m.t for m in stream.measurements])
    assert np.all(seq60.gps_index[np.isin(seq60.gps_t, fix_t)] % 10 == 0)
    assert len(fix_t) + len(truth) == len(seq60.gps_t)
    assert not np.isin(truth.t, fix_t).any()
    # Sample intervals: the IMU holds each sample until the next one, 100 Hz.
    assert np.median(np.diff(seq60.imu_t)) == pytest.approx(0.01, abs=1e-4)


def test_estimators_beat_dead_reckoning_on_held_out_gps(K, seq60):
    batch, _ = K.run_mode(seq60, EstimatorMode.BATCH)
    lag, _ = K.run_mode(seq60, EstimatorMode.FIXED_LAG)
    # Dead reckoning: the same start (the two fixes that initialise), then IMU only.
    stream, truth = K.make_stream(seq60, every=10)
    dr_stream = dataclasses.replace(stream, measurements=stream.measurements[:2])
    dr = run_estimator(dr_stream, K.kitti_config(EstimatorMode.FIXED_LAG, seq60))
    dr_rmse, n_dr = K.heldout_rmse(dr.final, truth)

    assert batch.n_final >= 30 and lag.n_online >= 30 and n_dr == batch.n_final
    assert dr_rmse > 1.5 * ONLINE_BOUND_M  # the bounds below are far out of reach of the IMU alone
    assert batch.rmse_final < FINAL_BOUND_M
    assert lag.rmse_final < FINAL_BOUND_M
    assert lag.rmse_online < ONLINE_BOUND_M
    assert np.isnan(batch.rmse_online)


def test_main_prints_table_and_writes_strict_json(K, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert K.main(["--modes", "batch", "filter", "--duration", "40", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "vgnav batch" in text and "vgnav filter" in text and "GTSAM example" in text
    data = json.loads(out.read_text())  # strict JSON: NaN written as null
    assert [r["mode"] for r in data["results"]] == ["batch", "filter"]
    assert data["results"][0]["rmse_online"] is None
    assert data["results"][1]["rmse_online"] > 0


def test_malformed_gps_file_names_file_and_line(K, tmp_path):
    bad = tmp_path / "gps.txt"
    bad.write_text("Time,X,Y,Z\n1.0,2.0,3.0,4.0\n2.0,2.0,oops,4.0\n")
    with pytest.raises(FormatError) as exc:
        K.load_kitti(gps_path=bad)
    assert "gps.txt:3" in str(exc.value) and "not a number" in str(exc.value)
