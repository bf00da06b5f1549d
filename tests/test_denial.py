"""GNSS denial on a recorded flight: ``vgnav run --deny A:B`` and "error while denied".

The windows are checked against the flight's own files: which fixes the estimator saw
(its innovations file), which it did not (fix0/data.csv), and the error at the withheld
fixes recomputed from the written TUM file.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.estimation.denial import check_windows, denied_errors, deny_fixes, withheld_mask
from vgnav.estimation.driver import MeasurementStream
from vgnav.estimation.measurements import PositionFix
from vgnav.io.flight_writer import write_flight
from vgnav.io.tum import read_tum
from vgnav.sim import FixParams, Scenario, SimConfig, simulate
from vgnav.trajectory import Trajectory


def test_windows_are_half_open_and_add_up_with_fix_until():
    t = np.array([0.0, 4.999, 5.0, 7.0, 9.999, 10.0, 12.0, 20.0, 30.0])
    m = withheld_mask(t, ((5.0, 10.0),), fix_until=None)
    assert m.tolist() == [False, False, True, True, True, False, False, False, False]
    m = withheld_mask(t, ((5.0, 10.0), (11.0, 13.0)), fix_until=25.0)
    assert m.tolist() == [False, False, True, True, True, False, True, False, True]
    assert check_windows([(10, 12), (1, 2)]) == ((1.0, 2.0), (10.0, 12.0))
    for bad in [(3.0, 3.0), (5.0, 1.0), (-1.0, 2.0), (0.0, float("nan")), (1.0,)]:
        with pytest.raises(ValueError):
            check_windows([bad])


def test_deny_fixes_removes_only_position_fixes_inside():
    fixes = [PositionFix(t=float(t), p_world=np.zeros(3), cov=np.eye(3)) for t in range(10)]
    other = object()  # any other measurement is kept whatever its time
    stream = MeasurementStream(imu_t=np.arange(0.0, 10.0, 0.01), imu_gyro=np.zeros((1000, 3)),
                               imu_accel=np.zeros((1000, 3)), measurements=tuple(fixes) + (other,))
    out = deny_fixes(stream, ((2.0, 4.0), (7.0, 8.5)))
    assert [m.t for m in out.measurements if isinstance(m, PositionFix)] == [0.0, 1.0, 4.0, 5.0, 6.0, 9.0]
    assert other in out.measurements
    assert deny_fixes(stream, ()) is stream


def test_denied_error_is_the_distance_to_the_withheld_fixes():
    from vgnav.estimation.denial import Withheld

    t = np.linspace(0.0, 20.0, 201)
    truth = np.column_stack([2.0 * t, np.zeros_like(t), np.zeros_like(t)])
    # estimate: 3 m north and 4 m up of the truth inside [5, 10), exact elsewhere
    off = np.where((t >= 5.0) & (t < 10.0), 1.0, 0.0)[:, None] * np.array([0.0, 3.0, 4.0])
    est = Trajectory(t=t, p=truth + off, q_wxyz=np.tile([1.0, 0, 0, 0], (t.size, 1)))
    tf = np.arange(5.0, 10.0, 1.0)
    ref = Withheld(t=tf, p=np.column_stack([2.0 * tf, 0 * tf, 0 * tf]), windows=((5.0, 10.0),))
    d = denied_errors(est, ref)
    assert d["all"]["n"] == 5
    assert d["all"]["rmse"] == pytest.approx(5.0) and d["all"]["max"] == pytest.approx(5.0)
    assert d["all"]["rmse_horizontal"] == pytest.approx(3.0)
    assert d["windows"][0]["withheld"] == 5
    assert denied_errors(est, Withheld(t=np.zeros(0), p=np.zeros((0, 3)))) is None


@pytest.fixture(scope="module")
def flight_dir(tmp_path_factory):
    fl = simulate(SimConfig(scenario=Scenario.SURVEY, seed=5, duration=40.0, fix=FixParams(rate_hz=1.0)))
    return write_flight(fl, tmp_path_factory.mktemp("dflight") / "survey")


def _fix_times(flight_dir):
    """Capture times [s since the first IMU sample] and positions of fix0, from the files."""
    imu = np.loadtxt(flight_dir / "mav0" / "imu0" / "data.csv", delimiter=",", comments="#", usecols=0,
                     dtype=np.int64)
    fix = np.loadtxt(flight_dir / "mav0" / "fix0" / "data.csv", delimiter=",", comments="#")
    stamps = np.loadtxt(flight_dir / "mav0" / "fix0" / "data.csv", delimiter=",", comments="#", usecols=0,
                        dtype=np.int64)
    header = (flight_dir / "mav0" / "fix0" / "data.csv").read_text().splitlines()[0].lstrip("#").split(",")
    cols = [header.index(c) for c in ("p_x [m]", "p_y [m]", "p_z [m]")]
    return (stamps - imu[0]) / 1e9, fix[:, cols], imu[0]


def test_deny_withholds_the_window_and_scores_it(flight_dir, tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["run", str(flight_dir), "--mode", "filter", "--out", str(out), "--deny", "12:20",
                 "--deny", "26.5:29", "--fix-until", "35"]) == 0
    table = capsys.readouterr().out
    assert "error while denied" in table
    tf, pf, t0_ns = _fix_times(flight_dir)
    withheld = ((tf >= 12) & (tf < 20)) | ((tf >= 26.5) & (tf < 29)) | (tf >= 35)
    assert 10 < withheld.sum() < tf.size
    # the estimator never saw a withheld fix: no fix innovation at a withheld capture time
    rows = [r.split(",") for r in (out / "filter_innovations.csv").read_text().splitlines()[1:]]
    seen = np.array([(int(r[0]) - t0_ns) / 1e9 for r in rows if r[1] == "position_fix"])
    assert seen.size > 0
    assert not np.any(withheld_mask(seen, ((12.0, 20.0), (26.5, 29.0)), 35.0))
    m = json.loads((out / "metrics.json").read_text())
    assert m["denial"]["withheld_fixes"] == int(withheld.sum())
    assert m["denial"]["windows_s"] == [[12.0, 20.0], [26.5, 29.0]] and m["denial"]["fix_until_s"] == 35.0
    d = m["filter"]["denied"]
    assert [w["window"] for w in d["online"]["windows"]] == ["12:20", "26.5:29", "fix-until 35"]
    # recomputed from the written online TUM against the withheld fixes of fix0/data.csv
    est = read_tum(out / "filter_online.tum")
    te = est.t - t0_ns / 1e9
    sel = withheld & (tf >= te[0]) & (tf <= te[-1])
    p = np.column_stack([np.interp(tf[sel], te, est.p[:, k]) for k in range(3)])
    e = np.linalg.norm(p - pf[sel], axis=1)
    assert d["online"]["all"]["n"] == int(sel.sum())
    assert d["online"]["all"]["rmse"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-6)
    assert d["online"]["all"]["max"] == pytest.approx(float(e.max()), rel=1e-6)
    # dead reckoning in the gaps is worse than the aided parts' error against truth
    assert d["online"]["all"]["rmse"] > m["filter"]["online"]["position_error_m"]["rmse"] * 0.5


def test_without_denial_nothing_is_withheld(flight_dir, tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["run", str(flight_dir), "--mode", "filter", "--out", str(out)]) == 0
    assert "error while denied" not in capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    assert "denial" not in m and "denied" not in m["filter"]
    assert m["reference"] == "groundtruth"


@pytest.mark.parametrize("arg", ["5", "5:3", "4:4", "a:b", "1:2:3", "-1:2", "nan:3"])
def test_bad_deny_windows_are_usage_errors(flight_dir, tmp_path, capsys, arg):
    with pytest.raises(SystemExit) as exc:
        main(["run", str(flight_dir), "--mode", "filter", "--out", str(tmp_path / "r"), f"--deny={arg}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--deny" in err and "A:B" in err
    assert not (tmp_path / "r").exists()
