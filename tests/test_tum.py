"""TUM trajectory and covariance-CSV IO."""

from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.errors import FormatError, VgnavError
from vgnav.io import tum
from vgnav.io.tum import read_cov_csv, read_tum, write_cov_csv, write_tum
from vgnav.trajectory import Trajectory


def _random_traj(rng: np.random.Generator, n: int = 50, t0: float = 1403636579.758555) -> Trajectory:
    t = t0 + np.cumsum(rng.uniform(0.01, 0.2, n))
    p = rng.normal(scale=500.0, size=(n, 3))
    q_xyzw = Rotation.random(n, random_state=1).as_quat()
    return Trajectory(t=t, p=p, q_wxyz=q_xyzw[:, [3, 0, 1, 2]])


def test_round_trip(tmp_path):
    traj = _random_traj(np.random.default_rng(0))
    path = tmp_path / "sub" / "est.tum"
    write_tum(path, traj)
    back = read_tum(path)
    np.testing.assert_array_equal(back.t, traj.t)  # %.9f round-trips float seconds
    np.testing.assert_allclose(back.p, traj.p, atol=1e-9)
    np.testing.assert_allclose(back.q_wxyz, traj.q_wxyz, atol=1e-11)
    assert [p.name for p in path.parent.iterdir()] == ["est.tum"]  # no temp left


def test_quaternion_order_on_disk_is_xyzw(tmp_path):
    # 90 deg about z: xyzw = (0, 0, s, c)
    s = np.sqrt(0.5)
    path = tmp_path / "a.tum"
    path.write_text(f"# header\n\n1.0 1 2 3 0 0 {s} {s}  # trailing comment\n2.5 4 5 6 0 0 0 1\n")
    traj = read_tum(path)
    np.testing.assert_allclose(traj.q_wxyz[0], [s, 0, 0, s])
    np.testing.assert_allclose(traj.rotations[0].apply([1, 0, 0]), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(traj.p, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(traj.t, [1.0, 2.5])
    write_tum(tmp_path / "b.tum", traj)
    first = [ln for ln in (tmp_path / "b.tum").read_text().splitlines() if not ln.startswith("#")][0]
    cols = [float(c) for c in first.split()]
    np.testing.assert_allclose(cols[4:], [0, 0, s, s], atol=1e-12)
    assert first.split()[0] == "1.000000000"


@pytest.mark.parametrize("content, line, field, words", [
    ("1 2 3 4 0 0 0 1\n2 2 3 4 0 0 1\n", 2, None, "expected 8 columns"),
    ("1 2 3 4 0 0 0 1\n2 2 abc 4 0 0 0 1\n", 2, "y", "expected a number"),
    ("1 2 3 nan 0 0 0 1\n", 1, "z", "finite"),
    ("1 2 3 4 0 0 0 1\n1 2 3 4 0 0 0 1\n", 2, "t", "strictly increase"),
    ("# c\n1 2 3 4 0 0 0 1\n0.5 2 3 4 0 0 0 1\n", 3, "t", "strictly increase"),
    ("1 2 3 4 0 0 0 1.1\n", 1, "qw", "unit length"),
    ("# only a comment\n\n", None, None, "no poses"),
])
def test_bad_lines(tmp_path, content, line, field, words):
    path = tmp_path / "bad.tum"
    path.write_text(content)
    with pytest.raises(FormatError) as info:
        read_tum(path)
    err = info.value
    assert err.line == line and err.field == field
    assert words in str(err) and str(path) in str(err)


def test_missing_file(tmp_path):
    with pytest.raises(VgnavError, match="no such file"):
        read_tum(tmp_path / "nope.tum")


def test_failed_write_leaves_old_file(tmp_path, monkeypatch):
    path = tmp_path / "est.tum"
    path.write_text("old\n")
    traj = _random_traj(np.random.default_rng(1), n=3)

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(tum.os, "replace", boom)
    with pytest.raises(OSError):
        write_tum(path, traj)
    assert path.read_text() == "old\n"
    assert sorted(os.listdir(tmp_path)) == ["est.tum"]


def _random_cov(rng, n):
    a = rng.normal(size=(n, 3, 3))
    return a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(3)


def test_cov_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    t = 1.7e9 + np.arange(20) * 0.1
    cov = _random_cov(rng, 20)
    path = tmp_path / "cov.csv"
    write_cov_csv(path, t, cov)
    lines = path.read_text().splitlines()
    assert lines[0] == "#t [s],c_xx,c_xy,c_xz,c_yy,c_yz,c_zz"
    assert len(lines[1].split(",")) == 7
    t2, cov2 = read_cov_csv(path)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_allclose(cov2, cov, rtol=1e-11)
    np.testing.assert_array_equal(cov2, np.swapaxes(cov2, 1, 2))


def test_cov_layout(tmp_path):
    path = tmp_path / "cov.csv"
    path.write_text("#t [s],c_xx,c_xy,c_xz,c_yy,c_yz,c_zz\n0.5, 4, 1, 0.5, 9, 2, 16\n")
    t, cov = read_cov_csv(path)
    np.testing.assert_allclose(cov[0], [[4, 1, 0.5], [1, 9, 2], [0.5, 2, 16]])
    assert t[0] == 0.5


@pytest.mark.parametrize("row, field, words", [
    ("1,1,0,0,1,0", None, "expected 7 columns"),
    ("1,1,0,0,1,0,x", "c_zz", "expected a number"),
    ("1,1,0,0,1,0,inf", "c_zz", "finite"),
    ("1,1,2,0,1,0,1", None, "positive definite"),
])
def test_cov_bad_rows(tmp_path, row, field, words):
    path = tmp_path / "cov.csv"
    path.write_text("#t [s],c_xx,c_xy,c_xz,c_yy,c_yz,c_zz\n0,1,0,0,1,0,1\n" + row + "\n")
    with pytest.raises(FormatError) as info:
        read_cov_csv(path)
    assert info.value.line == 3 and info.value.field == field
    assert words in str(info.value)


def test_cov_write_rejects_bad_shape(tmp_path):
    with pytest.raises(ValueError):
        write_cov_csv(tmp_path / "c.csv", np.arange(3.0), np.zeros((2, 3, 3)))
    assert not (tmp_path / "c.csv").exists()
