"""The log options of ``vgnav run/info/convert``: ``--gnss-delay S``, ``--fix-sigma-scale K``,
``--imu-instance N``, ``--gnss-instance N`` (docs/logs.md, docs/cli.md).

Each is checked against the raw log read here independently (pyulog / pymavlink), through
the files ``vgnav convert`` writes. Skips without ../shared/data or the parsers.
"""

from __future__ import annotations

import contextlib
import io
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.io.flight_reader import read_flight

DATA = Path(os.environ.get("VGNAV_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
ULG_ESC = DATA / "px4" / "esc_status_log.ulg"
BIN_HOVER = DATA / "ardupilot" / "arducopter-hexa-hover.bin"


def _need(p: Path, module: str) -> None:
    if not p.exists():
        pytest.skip(f"shared test data not available: {p}")
    pytest.importorskip(module, reason="pip install 'vgnav[logs]'")


def _convert(log: Path, out: Path, *extra: str):
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        assert main(["convert", str(log), "--out", str(out), *extra]) == 0
    return read_flight(out)


@pytest.fixture(scope="module")
def esc_gps():
    """vehicle_gps_position of the esc log, the 3-D fixes only, and EKF2_GPS_DELAY [s]."""
    _need(ULG_ESC, "pyulog")
    from pyulog import ULog

    with contextlib.redirect_stdout(io.StringIO()):
        u = ULog(str(ULG_ESC), ["vehicle_gps_position"])
    d = u.data_list[0].data
    ok = d["fix_type"] >= 3
    return ({k: np.asarray(d[k])[ok] for k in ("timestamp", "eph", "epv")},
            float(u.initial_parameters["EKF2_GPS_DELAY"]) / 1000.0)


def test_gnss_delay_default_is_the_logs_parameter_and_the_flag_overrides_it(esc_gps, tmp_path):
    gps, param = esc_gps
    logged_ns = gps["timestamp"].astype(np.int64) * 1000
    f = _convert(ULG_ESC, tmp_path / "a")
    assert param == pytest.approx(0.11)  # this log keeps PX4's default
    np.testing.assert_array_equal(f.fix.arrival_ns, logged_ns)
    np.testing.assert_array_equal(f.fix.stamps_ns, logged_ns - 110_000_000)
    g = _convert(ULG_ESC, tmp_path / "b", "--gnss-delay", "0.25")
    np.testing.assert_array_equal(g.fix.arrival_ns, logged_ns)
    np.testing.assert_array_equal(g.fix.stamps_ns, logged_ns - 250_000_000)
    assert g.extra["log"]["gnss_delay_from"] == "--gnss-delay"
    # the GNSS velocity is captured with the fix
    np.testing.assert_array_equal(g.sensor("gnss_vel").stamps_ns, g.fix.stamps_ns[:g.sensor("gnss_vel").stamps_ns.size])


def test_fix_sigma_is_eph_epv_times_the_scale(esc_gps, tmp_path):
    gps, _ = esc_gps
    for k in (1.0, 3.0):
        f = _convert(ULG_ESC, tmp_path / f"k{k:g}", "--fix-sigma-scale", f"{k:g}")
        np.testing.assert_allclose(f.fix.sigma[:, 0], k * gps["eph"], rtol=1e-6)
        np.testing.assert_allclose(f.fix.sigma[:, 1], k * gps["eph"], rtol=1e-6)
        np.testing.assert_allclose(f.fix.sigma[:, 2], k * gps["epv"], rtol=1e-6)


@pytest.mark.parametrize("flag,value", [("--fix-sigma-scale", "0"), ("--fix-sigma-scale", "-1"),
                                        ("--gnss-delay", "-0.1"), ("--gnss-delay", "11"),
                                        ("--imu-instance", "16"), ("--gnss-instance", "x")])
def test_out_of_range_log_options_are_usage_errors(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as exc:
        main(["convert", "whatever.ulg", "--out", str(tmp_path / "o"), flag, value])
    assert exc.value.code == 2 and flag in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_imu_instance_selects_that_imu(tmp_path):
    _need(BIN_HOVER, "pymavlink.mavutil")
    from pymavlink import mavutil

    with contextlib.redirect_stdout(io.StringIO()):
        m = mavutil.mavlink_connection(str(BIN_HOVER))
        rows = []
        while (msg := m.recv_match(type=["IMU2"])) is not None:
            rows.append((msg.TimeUS, msg.GyrX, msg.GyrY, msg.GyrZ, msg.AccX, msg.AccY, msg.AccZ))
    raw = np.array(rows, float)
    f = _convert(BIN_HOVER, tmp_path / "imu1", "--imu-instance", "1")
    np.testing.assert_array_equal(f.imu.stamps_ns, raw[:, 0].astype(np.int64) * 1000)
    # body FRD -> FLU: y and z negated
    np.testing.assert_allclose(f.imu.gyro, raw[:, 1:4] * [1, -1, -1], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(f.imu.accel, raw[:, 4:7] * [1, -1, -1], rtol=1e-6, atol=1e-9)
    g = _convert(BIN_HOVER, tmp_path / "imu0")
    assert not np.allclose(g.imu.accel[:100], f.imu.accel[:100])  # a different sensor


def test_gnss_instance_the_log_lacks_lists_the_ones_it_has(tmp_path, capsys):
    _need(BIN_HOVER, "pymavlink.mavutil")
    assert main(["convert", str(BIN_HOVER), "--out", str(tmp_path / "o"), "--gnss-instance", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--gnss-instance 1" in err[0] and "instances: 0" in err[0]
    assert not (tmp_path / "o").exists()


def test_gnss_instance_selects_that_receiver():
    """Two receivers in one ULog (as PX4 logs vehicle_gps_position multi-instances)."""
    from vgnav.loaders.ulog import _gnss

    def rx(lat0: float) -> dict:
        n = 4
        return {"timestamp": np.arange(n, dtype=np.uint64) * 200_000 + 1_000_000,
                "lat": np.full(n, int(lat0 * 1e7)), "lon": np.full(n, 85_000_000), "alt": np.full(n, 400_000),
                "fix_type": np.full(n, 3, np.uint8), "eph": np.full(n, 0.5, np.float32),
                "epv": np.full(n, 0.9, np.float32)}

    by_topic = {"vehicle_gps_position": {0: rx(47.0), 1: rx(47.5)}}
    g0, _ = _gnss(Path("x.ulg"), by_topic, "vehicle_gps_position", 0)
    g1, _ = _gnss(Path("x.ulg"), by_topic, "vehicle_gps_position", 1)
    assert np.allclose(g0.lat, 47.0) and np.allclose(g1.lat, 47.5)
    assert g1.source == "vehicle_gps_position[1]"
