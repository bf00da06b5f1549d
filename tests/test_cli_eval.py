"""`vgnav eval` command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.io.tum import write_cov_csv, write_tum
from vgnav.trajectory import Trajectory


@pytest.fixture
def files(tmp_path):
    t = 1.7e9 + np.arange(0.0, 30.0, 0.1)
    s = t - t[0]
    p = np.column_stack([10 * s, 50 * np.sin(0.1 * s), 100 + s])
    q = np.tile([1.0, 0, 0, 0], (t.size, 1))
    gt = Trajectory(t=t, p=p, q_wxyz=q)
    est = Trajectory(t=t[::3], p=p[::3] + [0.0, 6.0, 8.0], q_wxyz=q[::3])  # |offset| 10 m
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", est)
    write_cov_csv(tmp_path / "cov.csv", est.t, np.tile(np.diag([1.0, 4.0, 16.0]), (len(est), 1, 1)))
    return tmp_path


def test_json(files, capsys):
    rc = main(["eval", str(files / "est.tum"), str(files / "gt.tum"), "--align", "none", "--json",
               "--cov", str(files / "cov.csv")])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["position_error_m"]["rmse"] == pytest.approx(10.0, abs=1e-6)
    assert d["ate_m"]["rmse"] == pytest.approx(10.0, abs=1e-6)
    assert d["success"]["rate"] == 1.0
    assert d["nees"]["mean"] == pytest.approx(36 / 4 + 64 / 16, abs=1e-5)  # 9 + 4
    assert d["matching"]["n_matched"] == 100


def test_text_with_se3(files, capsys):
    rc = main(["eval", str(files / "est.tum"), str(files / "gt.tum"), "--threshold", "5"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "RMSE (MLE)            10.000 m" in out
    assert "alignment: se3" in out and "0.0 % of path length" in out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("RMSE ") and "MLE" not in ln)
    assert float(line.split()[1]) == pytest.approx(0.0, abs=1e-5)


def test_bad_file_exits_2_with_one_line(files, capsys):
    (files / "bad.tum").write_text("1 2 3 4 0 0 0 1\n2 x 3 4 0 0 0 1\n")
    rc = main(["eval", str(files / "bad.tum"), str(files / "gt.tum")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "bad.tum:2" in err and "'x'" in err
    rc = main(["eval", str(files / "nope.tum"), str(files / "gt.tum")])
    assert rc == 2 and "no such file" in capsys.readouterr().err


def test_disjoint_clocks_exit_2(files, tmp_path, capsys):
    t = np.arange(10.0)
    write_tum(tmp_path / "rel.tum", Trajectory(t=t, p=np.zeros((10, 3)),
                                              q_wxyz=np.tile([1.0, 0, 0, 0], (10, 1))))
    rc = main(["eval", str(tmp_path / "rel.tum"), str(files / "gt.tum")])
    assert rc == 2 and "same clock" in capsys.readouterr().err


def test_bad_option_value(files):
    with pytest.raises(SystemExit) as info:
        main(["eval", str(files / "est.tum"), str(files / "gt.tum"), "--align", "bogus"])
    assert info.value.code == 2
