"""load_trajectory(): TUM files, EuRoC ground-truth CSV, flight directories."""

from __future__ import annotations

import numpy as np
import pytest

from vgnav.errors import FormatError, VgnavError
from vgnav.flight import GroundTruth
from vgnav.io.tum import write_tum
from vgnav.metrics import load as load_mod
from vgnav.metrics.load import load_trajectory
from vgnav.trajectory import Trajectory

EUROC_HEADER = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
                "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
                "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
                "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]")
STAMPS = [1403636579758555392, 1403636579763555584, 1403636579768555520]


def _write_euroc(path):
    s = np.sqrt(0.5)
    rows = [f"{STAMPS[i]},{i + 1.0},{2.0 * i},{-3.0},{s},0,0,{s},1,2,3,0,0,0,0,0,0"
            for i in range(3)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(EUROC_HEADER + "\n" + "\n".join(rows) + "\n")


def _check_euroc(traj):
    np.testing.assert_allclose(traj.t, np.array(STAMPS, dtype=np.int64) / 1e9, rtol=0, atol=1e-6)
    assert traj.t[1] - traj.t[0] == pytest.approx(0.005000192, abs=1e-6)
    np.testing.assert_allclose(traj.p[:, 0], [1, 2, 3])
    s = np.sqrt(0.5)
    np.testing.assert_allclose(traj.q_wxyz[0], [s, 0, 0, s])  # wxyz on disk, kept as wxyz
    np.testing.assert_allclose(traj.rotations[0].apply([1, 0, 0]), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(traj.v[2], [1, 2, 3])


def test_tum_file(tmp_path):
    traj = Trajectory(t=[1.0, 2.0], p=[[0, 0, 0], [1, 1, 1]], q_wxyz=[[1, 0, 0, 0]] * 2)
    write_tum(tmp_path / "a.txt", traj)
    back = load_trajectory(tmp_path / "a.txt")
    np.testing.assert_allclose(back.p, traj.p)


def test_euroc_csv_and_flight_dir(tmp_path):
    csv = tmp_path / "flight" / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    _write_euroc(csv)
    _check_euroc(load_trajectory(csv))
    _check_euroc(load_trajectory(tmp_path / "flight"))
    _check_euroc(load_trajectory(tmp_path / "flight" / "mav0"))


def test_dispatch_calls_flight_reader(tmp_path, monkeypatch):
    calls = []

    def fake(path):
        calls.append(path)
        return GroundTruth(stamps_ns=np.array([10**9, 2 * 10**9], dtype=np.int64),
                           p=np.zeros((2, 3)), q_wxyz=np.tile([1.0, 0, 0, 0], (2, 1)),
                           v=np.zeros((2, 3)), b_w=np.zeros((2, 3)), b_a=np.zeros((2, 3)))

    import vgnav.io.flight_reader as fr
    monkeypatch.setattr(fr, "read_groundtruth_csv", fake)
    csv = tmp_path / "gt.csv"
    csv.write_text("1000000000,0,0,0,1,0,0,0\n")  # no header: comma means CSV
    traj = load_mod.load_trajectory(csv)
    assert calls == [csv]
    np.testing.assert_array_equal(traj.t, [1.0, 2.0])


def test_errors(tmp_path):
    with pytest.raises(VgnavError, match="no such file"):
        load_trajectory(tmp_path / "missing.tum")
    (tmp_path / "empty_flight").mkdir()
    with pytest.raises(VgnavError, match="no ground truth"):
        load_trajectory(tmp_path / "empty_flight")
    bad = tmp_path / "bad.tum"
    bad.write_text("1 2 3\n")
    with pytest.raises(FormatError, match="bad.tum:1"):
        load_trajectory(bad)
