"""IMU data quality (faults issue A10, B5, B6, A26; robust-core issue, "Real IMUs"): impossible
values dropped and counted, spikes replaced, saturation plateaus dropped, an early IMU end
reported, and no false alarms on a vibrating 50 Hz consumer IMU. Every input is a simulated
flight; the checks compare against the simulator's own samples and ground truth."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.imu_quality import clean_imu
from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
from vgnav.flight import ns_to_s
from vgnav.io.flight_writer import write_flight
from vgnav.sim import Scenario, SimConfig, simulate
from vgnav.sim.imu_grades import ADIS16448, MPU6000, TACTICAL, apply_grade

BASE = SimConfig(Scenario.SURVEY, seed=2, duration=30.0)


@pytest.fixture(scope="module")
def flight():
    return simulate(BASE)


def _t(fl):
    return ns_to_s(fl.imu.stamps_ns, fl.t0_ns)


def _with_imu(fl, gyro=None, accel=None):
    return replace(fl, imu=replace(fl.imu, gyro=fl.imu.gyro if gyro is None else gyro,
                                   accel=fl.imu.accel if accel is None else accel))


def _rmse(traj, gt):
    e = np.linalg.norm(traj.p - gt.interpolate(traj.t).p, axis=1)
    return float(np.sqrt(np.mean(e ** 2)))


def _run(fl, mode):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_estimator(flight_stream(fl), EstimatorConfig(mode=mode))
    return r, _rmse(r.final, groundtruth_trajectory(fl)), (None if r.online is None
                                                           else _rmse(r.online, groundtruth_trajectory(fl)))


def test_clean_flight_is_left_as_it_is(flight):
    c = clean_imu(_t(flight), flight.imu.gyro, flight.imu.accel)
    assert c.faults == () and c.gaps == () and not c.dropped.any() and c.spikes == 0
    np.testing.assert_array_equal(c.accel, flight.imu.accel)
    np.testing.assert_array_equal(c.gyro, flight.imu.gyro)


def test_one_1e300_value_is_dropped_counted_and_flagged(flight):
    """A10: the row is dropped (only it), counted, its states flagged, and the run completes sane."""
    a = flight.imu.accel.copy()
    a[2000, 2] = 1e300
    bad = _with_imu(flight, accel=a)
    c = clean_imu(_t(bad), bad.imu.gyro, bad.imu.accel)
    assert np.flatnonzero(c.dropped).tolist() == [2000]
    ev = [e for e in c.faults if e.kind == "imu_impossible"]
    assert len(ev) == 1 and ev[0].count == 1 and ev[0].t_start == pytest.approx(_t(flight)[2000])
    assert np.isfinite(c.accel).all() and c.t.size == flight.imu.stamps_ns.size - 1
    with pytest.warns(UserWarning, match="impossible"):
        flight_stream(bad)
    r0, fin0, onl0 = _run(flight, EstimatorMode.FILTER)
    r, fin, onl = _run(bad, EstimatorMode.FILTER)
    assert np.isfinite(r.final.p).all() and np.isfinite(r.online.p).all()
    assert fin <= 2 * fin0 + 2.0 and onl <= 3 * onl0 + 5.0
    assert any(e.kind == "imu_impossible" for e in r.faults)
    flagged = [s for s, f in zip(r.health_online.t, r.health_online.flags) if "fault_imu_impossible" in f]
    assert flagged and all(abs(s - 10.0) < 1.0 for s in flagged)


def test_a_file_of_mostly_impossible_samples_is_an_exit_2_error(flight, tmp_path, capsys):
    d = write_flight(flight, tmp_path / "f")
    csv = d / "mav0" / "imu0" / "data.csv"
    head, *rows = csv.read_text().rstrip("\n").split("\n")
    for i in range(0, len(rows), 2):  # half of the rows get an accel x of 1e300 (as written by hand)
        cells = rows[i].split(",")
        cells[4] = "1e300"
        rows[i] = ",".join(cells)
    csv.write_text("\n".join([head, *rows]) + "\n")
    rc = main(["run", str(d), "--mode", "filter", "--out", str(tmp_path / "o")])
    assert rc == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert len(err) == 1 and "imu0" in err[0] and "impossible" in err[0]


def test_accel_spikes_are_detected_replaced_and_batch_stays_sane(flight):
    """B5: six 500 m/s^2 spikes are found exactly, replaced by a value near the true one."""
    rows = [3000, 3001, 4500, 5000, 5001, 5002]
    a = flight.imu.accel.copy()
    a[rows, 0] = 500.0
    bad = _with_imu(flight, accel=a)
    c = clean_imu(_t(bad), bad.imu.gyro, bad.imu.accel)
    assert c.spikes == len(rows) and not c.dropped.any()
    assert sum(e.count for e in c.faults if e.kind == "imu_spike") == len(rows)
    assert {e.kind for e in c.faults} == {"imu_spike"}
    # the replacement is the neighbourhood median: within a few noise sigmas of the sample as simulated
    np.testing.assert_allclose(c.accel[rows, 0], flight.imu.accel[rows, 0], atol=0.3)
    untouched = np.setdiff1d(np.arange(a.shape[0]), rows)
    np.testing.assert_array_equal(c.accel[untouched], a[untouched])
    _, fin0, _ = _run(flight, EstimatorMode.BATCH)
    r, fin, _ = _run(bad, EstimatorMode.BATCH)
    assert fin <= 2 * fin0 + 2.0 and fin <= fin0 * 1.05 + 0.05
    assert r.health_final.any_flag("fault_imu_spike")


def test_saturation_plateau_is_dropped_and_becomes_a_gap(flight):
    """B6 on the data: a 0.5 s plateau at gyro 34.9 rad/s / accel 156.9 m/s^2 is dropped whole."""
    g, a = flight.imu.gyro.copy(), flight.imu.accel.copy()
    g[4000:4100, 0] = 34.9
    a[4000:4100, 0] = 156.9
    c = clean_imu(_t(flight), g, a)
    assert np.flatnonzero(c.dropped).tolist() == list(range(4000, 4100))
    clip = [e for e in c.faults if e.kind == "imu_clip"]
    assert len(clip) == 1 and clip[0].count == 100
    assert len(c.gaps) == 1
    t = _t(flight)
    assert c.gaps[0] == pytest.approx((t[3999], t[4100]))


@pytest.mark.parametrize("grade", [MPU6000, ADIS16448, TACTICAL], ids=lambda g: g.name)
def test_no_false_alarms_on_clean_real_grade_imus(grade):
    """A vibrating 50 Hz MPU6000-class log (and the 200 Hz grades): at most 1 % of the samples
    and of the estimator's states carry a spike or clip finding."""
    fl = simulate(apply_grade(SimConfig(Scenario.FIGURE8, seed=1, duration=40.0), grade))
    c = clean_imu(_t(fl), fl.imu.gyro, fl.imu.accel)
    n = fl.imu.stamps_ns.size
    assert c.spikes <= 0.01 * n and c.dropped.sum() <= 0.01 * n
    if grade is MPU6000:
        assert 45.0 < 1.0 / np.median(np.diff(_t(fl))) < 55.0 and grade.realities.vibration
        r, _, _ = _run(fl, EstimatorMode.FILTER)
        for h in (r.health_online, r.health_final):
            bad = np.mean([any(k in f for k in ("fault_imu_spike", "fault_imu_clip")) for f in h.flags])
            assert bad <= 0.01


def test_imu_ending_early_is_reported_by_info_and_run(flight, tmp_path, capsys):
    """A26: the IMU ends at 10 s of a 30 s flight: `info` says so, `run` warns and writes it
    into metrics.json (the fixes after the IMU's end are counted, not silently unused)."""
    keep = flight.imu.stamps_ns < flight.t0_ns + 10 * 10 ** 9
    short = replace(flight, imu=replace(flight.imu, stamps_ns=flight.imu.stamps_ns[keep],
                                        gyro=flight.imu.gyro[keep], accel=flight.imu.accel[keep]))
    d = write_flight(short, tmp_path / "f")
    assert main(["info", str(d)]) == 0
    out = capsys.readouterr().out
    assert "warning: imu0 ends at 9.995 s" in out
    assert main(["info", str(d), "--json"]) == 0
    assert any("imu0 ends" in w for w in json.loads(capsys.readouterr().out)["warnings"])
    with pytest.warns(UserWarning, match="the IMU ends at 9.995 s"):
        rc = main(["run", str(d), "--mode", "filter", "--out", str(tmp_path / "o")])
    assert rc == 0
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())["filter"]
    ev = [e for e in m["health"]["faults"] if e["kind"] == "imu_end"]
    n_after = int(np.sum(flight.fix.stamps_ns >= flight.t0_ns + 10 * 10 ** 9))
    assert len(ev) == 1 and ev[0]["t_start_s"] == pytest.approx(9.995) and ev[0]["count"] >= n_after
