"""Flight logs in: PX4 .ulg and ArduPilot .bin through vgnav.loaders, `vgnav convert`, and the
GNSS velocity plug-in (docs/logs.md).

The real logs live in ../shared/data (or $VGNAV_SHARED_DATA); tests that need them skip
cleanly when that folder is absent. The bad-log inputs are made from the real logs: a
ULog cut to half its bytes, the hover log with every GPS/GPA message removed, the small
PX4 log with its sensor_combined messages removed (message framing walked here, nothing
else touched), so the loader sees the genuine format, only without that part.
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.errors import FormatError, VgnavError
from vgnav.flight import Flight, ImuData
from vgnav.io.flight_reader import read_flight
from vgnav.io.flight_writer import write_flight
from vgnav.loaders import LoadOptions, load_any, load_log
from vgnav.loaders.common import (RawGnss, RawImu, RawLog, assemble, attitude_ned_frd_to_enu_flu,
                                  frd_to_flu, ned_to_enu)
from vgnav.sensors import gnss_vel, plugin
from vgnav.sensors.base import StreamContext

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VGNAV_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
ULG_SMALL = DATA / "px4" / "sample_log_small.ulg"
ULG_ESC = DATA / "px4" / "esc_status_log.ulg"
BIN_HOVER = DATA / "ardupilot" / "arducopter-hexa-hover.bin"
EUROC = DATA / "euroc-v101-excerpt"
LOGS = (ULG_SMALL, ULG_ESC, BIN_HOVER)


def _need(*paths: Path) -> None:
    """Skip without the shared data, or without the parser a log needs (the 'logs' extra)."""
    for p in paths:
        if not p.exists():
            pytest.skip(f"shared test data not available: {p}")
        if p.suffix == ".ulg":
            pytest.importorskip("pyulog", reason="pip install 'vgnav[logs]'")
        if p.suffix == ".bin":
            pytest.importorskip("pymavlink.mavutil", reason="pip install 'vgnav[logs]'")


@pytest.fixture(scope="module")
def loaded():
    """Each real log loaded once (warnings silenced)."""
    cache: dict[Path, object] = {}

    def get(p: Path):
        _need(p)
        if p not in cache:
            cache[p] = load_log(p, emit_warnings=False)
        return cache[p]

    return get


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err, err
    return err


# --------------------------------------------------------------------------- frames (no data)

def test_frame_conversions_are_the_documented_axis_maps():
    assert np.array_equal(frd_to_flu([[1.0, 2.0, 3.0]]), [[1.0, -2.0, -3.0]])
    assert np.array_equal(ned_to_enu([[1.0, 2.0, 3.0]]), [[2.0, 1.0, -3.0]])
    # level, facing north in NED/FRD: body x is north, so in ENU the body x axis is +y
    from scipy.spatial.transform import Rotation
    q = attitude_ned_frd_to_enu_flu([[1.0, 0.0, 0.0, 0.0]])
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()[0]
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0]) and np.allclose(R @ [0, 0, 1], [0, 0, 1])
    # yaw 90 deg in NED (facing east), pitched up 10 deg: body x points east and up in ENU
    qn = Rotation.from_euler("ZYX", [90, 10, 0], degrees=True).as_quat()[[3, 0, 1, 2]]
    R = Rotation.from_quat(attitude_ned_frd_to_enu_flu([qn])[:, [1, 2, 3, 0]]).as_matrix()[0]
    c, s = np.cos(np.radians(10)), np.sin(np.radians(10))
    assert np.allclose(R @ [1, 0, 0], [c, 0, s], atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)


def _raw(stamps_ns, n_fix=5) -> RawLog:
    s = np.asarray(stamps_ns, np.int64)
    acc = np.tile([0.0, 0.0, -9.81], (s.size, 1))  # FRD at rest: z down reads -g
    t = np.arange(n_fix, dtype=np.int64) * 200_000_000 + 1_000_000_000
    gn = RawGnss("test", t, np.ones(n_fix, bool), np.full(n_fix, 47.0), np.full(n_fix, 8.0), np.full(n_fix, 400.0),
                 np.full(n_fix, 447.0), np.full(n_fix, 0.5), np.full(n_fix, 0.8), "test")
    return RawLog(Path("synthetic.ulg"), "px4-ulog", "test", RawImu("imu", s, np.zeros((s.size, 3)), acc), gn,
                  gnss_delay_s=0.1, gnss_delay_from="test")


def test_imu_duplicates_and_backward_stamps_are_dropped_and_counted():
    s = 1_000_000_000 + np.arange(400, dtype=np.int64) * 5_000_000
    s = np.insert(s, 100, s[100])          # an exact duplicate
    s = np.insert(s, 201, s[150])          # a stamp that goes back
    s = np.delete(s, np.arange(300, 340))  # a 0.2 s gap
    out = assemble(_raw(s), LoadOptions())
    imu = out.flight.imu
    assert np.all(np.diff(imu.stamps_ns) > 0) and imu.stamps_ns.size == s.size - 2
    text = "\n".join(out.warnings)
    assert "1 sample(s) with an exact duplicate stamp dropped" in text
    assert "1 sample(s) whose stamp goes back in time dropped" in text
    assert "1 gap(s)" in text and "0.205 s" in text
    assert np.allclose(imu.accel, [0.0, 0.0, 9.81])  # FRD -> FLU: +g on z up
    # fixes: arrival = logged time, capture = arrival - delay; origin = the first fix
    fx = out.flight.fix
    assert np.all(fx.arrival_ns - fx.stamps_ns == 100_000_000)
    assert np.allclose(fx.position, 0.0, atol=1e-6) and out.flight.origin.alt == 447.0
    assert np.allclose(fx.sigma[0], [0.5, 0.5, 0.8])
    assert np.allclose(assemble(_raw(s), LoadOptions(fix_sigma_scale=2.0)).flight.fix.sigma[0], [1.0, 1.0, 1.6])


def test_missing_imu_or_gnss_is_a_one_line_format_error():
    raw = _raw(1_000_000_000 + np.arange(10, dtype=np.int64) * 5_000_000)
    with pytest.raises(FormatError, match="no IMU samples"):
        assemble(dataclasses.replace(raw, imu=None), LoadOptions())
    with pytest.raises(FormatError, match="no GNSS fixes"):
        assemble(dataclasses.replace(raw, gnss=None), LoadOptions())
    bad = dataclasses.replace(raw.gnss, valid=np.zeros(5, bool))
    with pytest.raises(FormatError, match="no valid GNSS fix"):
        assemble(dataclasses.replace(raw, gnss=bad), LoadOptions())


# --------------------------------------------------------------------------- GNSS velocity plug-in

def _vel_data() -> gnss_vel.GnssVelData:
    s = np.array([10, 10, 30, 50], np.int64) * 100_000_000
    v = np.array([[1.0, -2.0, 0.5], [1.1, -2.1, 0.4], [0.1, 0.2, -0.3], [3.0, 4.0, 0.0]])
    sig = np.array([[0.3, 0.3, 0.5], [0.2, 0.2, 0.4], [0.1, 0.1, 0.2], [1.0, 1.0, 2.0]])
    return gnss_vel.GnssVelData(stamps_ns=s, arrival_ns=s + 110_000_000, v_enu=v, sigma=sig)


def test_gnss_vel_is_registered_optional_and_without_a_simulator():
    p = plugin("gnss_vel")
    assert p is gnss_vel.PLUGIN and p.folder == "gnssvel0" and p.simulate is None and not p.simulate_by_default
    assert p.blocks == () and p.options_type is gnss_vel.GnssVelOptions and not gnss_vel.GnssVelOptions().use


def test_gnss_vel_file_round_trip_is_exact(tmp_path):
    d = _vel_data()
    gnss_vel.write(tmp_path / "gnssvel0", d)
    assert (tmp_path / "gnssvel0" / "data.csv").read_text().splitlines()[0] == (
        "#timestamp [ns],arrival_timestamp [ns],v_e [m/s],v_n [m/s],v_u [m/s],sigma_e [m/s],sigma_n [m/s],"
        "sigma_u [m/s]")
    back = gnss_vel.read(tmp_path / "gnssvel0")
    for f in ("stamps_ns", "arrival_ns", "v_enu", "sigma"):
        assert np.array_equal(getattr(back, f), getattr(d, f)), f
    # ...and inside a whole flight
    imu = ImuData(stamps_ns=np.arange(100, dtype=np.int64) * 10_000_000, gyro=np.zeros((100, 3)),
                  accel=np.tile([0, 0, 9.81], (100, 1)), rate_hz=100.0)
    write_flight(Flight(name="v", imu=imu, sensors={"gnss_vel": d}), tmp_path / "f")
    assert np.array_equal(read_flight(tmp_path / "f").sensor("gnss_vel").v_enu, d.v_enu)


@pytest.mark.parametrize("column, value, what", [(5, "0.0", "sigma_e"), (2, "2000.0", "v_e"), (1, "0", "arrival")])
def test_gnss_vel_reader_refuses_impossible_values(tmp_path, column, value, what):
    gnss_vel.write(tmp_path / "gnssvel0", _vel_data())
    f = tmp_path / "gnssvel0" / "data.csv"
    lines = f.read_text().splitlines()
    cells = lines[2].split(",")
    cells[column] = value
    lines[2] = ",".join(cells)
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=what) as info:
        gnss_vel.read(tmp_path / "gnssvel0")
    assert info.value.line == 3


def test_gnss_vel_measurements_only_when_asked():
    d = _vel_data()
    t0 = 500_000_000
    assert gnss_vel.measurements(d, StreamContext(t0_ns=t0)) == []
    ms = gnss_vel.measurements(d, StreamContext(t0_ns=t0, options=gnss_vel.GnssVelOptions(use=True, sigma_scale=2.0)))
    from vgnav.estimation.measurements import WorldVelocity
    assert len(ms) == 4 and all(isinstance(m, WorldVelocity) and m.axes == (0, 1, 2) for m in ms)
    assert ms[0].t == pytest.approx(0.5) and ms[0].arrival == pytest.approx(0.61)
    assert np.allclose(ms[2].v_world, [0.1, 0.2, -0.3])
    assert np.allclose(ms[3].cov, np.diag([4.0, 4.0, 16.0]))
    with pytest.raises(ValueError):
        gnss_vel.GnssVelOptions(sigma_scale=0.0)


# --------------------------------------------------------------------------- every real file

def _shared_inputs() -> list[Path]:
    if not DATA.is_dir():
        return []
    found = sorted(p for p in DATA.rglob("*") if p.is_file() and p.suffix.lower() in (".ulg", ".bin"))
    found += sorted(p.parent for p in DATA.rglob("mav0") if p.is_dir())
    return found


@pytest.mark.parametrize("path", _shared_inputs() or [pytest.param(None, marks=pytest.mark.skip("no shared data"))],
                         ids=lambda p: "none" if p is None else p.name)
def test_every_shared_input_loads_and_vgnav_info_reads_it(path, capsys):
    _need(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flight = load_any(path)
    assert flight.imu.stamps_ns.size > 100 and np.all(np.diff(flight.imu.stamps_ns) > 0)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "imu0" in out
    if path.is_file():
        assert flight.origin is not None and flight.fix is not None
        assert "log instances" in out and "* " in out
        assert main(["info", "--json", str(path)]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["log"]["instances"]["imu"][0]["loaded"] is True


def test_a_tum_file_is_not_a_flight(capsys):
    tum = EUROC / "V101_groundtruth.tum"
    _need(tum)
    with pytest.raises(VgnavError, match="not a flight directory"):
        load_any(tum)
    assert main(["info", str(tum)]) == 2
    assert str(tum) in _one_line_error(capsys)


EXPECTED = {  # what each real log yields: IMU rate (median interval), fix count, sensors, autopilot track
    "sample_log_small.ulg": (204.6, 32, {"baro", "mag", "gnss_vel"}, False, "ellipsoidal"),
    "esc_status_log.ulg": (9.6, 179, {"baro", "mag", "gnss_vel"}, True, "ellipsoidal"),
    "arducopter-hexa-hover.bin": (24.9, 421, {"baro", "mag", "gnss_vel"}, True, "amsl"),
}


@pytest.mark.parametrize("path", LOGS, ids=lambda p: p.name)
def test_what_each_real_log_yields(path, loaded):
    L = loaded(path)
    rate, n_fix, sensors, has_ap, height = EXPECTED[path.name]
    f = L.flight
    assert f.imu.rate_hz == pytest.approx(rate, abs=0.1)
    assert f.fix.stamps_ns.size == n_fix and set(f.sensors) == sensors
    assert (L.autopilot is not None) == has_ap
    assert f.extra["log"]["origin_height"] == height
    # stamps are the log's boot-relative clock in ns
    assert 1e9 < f.t0_ns < 1e13
    assert np.all(f.fix.arrival_ns - f.fix.stamps_ns == round(f.extra["log"]["gnss_delay_s"] * 1e9))
    assert np.array_equal(f.fix.position[0], [0.0, 0.0, 0.0]) or np.allclose(f.fix.position[0], 0.0, atol=1e-6)


def test_several_instances_are_listed_and_selectable(loaded, capsys):
    _need(BIN_HOVER)
    L = loaded(BIN_HOVER)
    imu = L.instances["imu"]
    assert [e["instance"] for e in imu] == [0, 1, 2] and [e["loaded"] for e in imu] == [True, False, False]
    assert all(e["rate_hz"] == pytest.approx(24.5, abs=0.5) for e in imu)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        other = load_log(BIN_HOVER, LoadOptions(imu_instance=2), emit_warnings=False)
    assert other.flight.extra["log"]["imu"] == "IMU[2]"
    assert not np.array_equal(other.flight.imu.accel, L.flight.imu.accel)
    assert main(["info", str(BIN_HOVER), "--imu-instance", "4"]) == 2
    err = _one_line_error(capsys)
    assert "--imu-instance 4" in err and "instances: 0, 1, 2" in err


def test_slow_imu_loads_with_a_warning_naming_its_rate():
    _need(ULG_ESC, BIN_HOVER)
    with pytest.warns(UserWarning, match=r"logged at 9\.6 Hz, too slow for IMU preintegration"):
        load_any(ULG_ESC)
    with pytest.warns(UserWarning, match=r"logged at 24\.9 Hz"):
        load_any(BIN_HOVER)


# --------------------------------------------------------------------------- physics

def _rotate_into_world(L, stamps_ns, body):
    from scipy.spatial.transform import Slerp

    ap = L.autopilot
    t = np.asarray(stamps_ns) / 1e9
    inside = (t >= ap.t[0]) & (t <= ap.t[-1])
    return Slerp(ap.t, ap.rotations)(t[inside]).apply(np.asarray(body)[inside])


def test_accelerometer_at_rest_reads_plus_g_up(loaded):
    L = loaded(ULG_SMALL)  # on the ground for ~2 s before its takeoff at 22.68 s
    f = L.flight
    still = f.imu.stamps_ns < 22.0e9
    a = np.median(f.imu.accel[still], axis=0)
    assert a[2] == pytest.approx(9.8, abs=0.3) and np.hypot(a[0], a[1]) < 0.5
    assert np.all(np.abs(np.median(f.imu.gyro[still], axis=0)) < 0.02)


@pytest.mark.parametrize("path", (ULG_ESC, BIN_HOVER), ids=lambda p: p.name)
def test_imu_and_autopilot_attitude_agree_on_gravity_and_north(path, loaded):
    """Body FRD->FLU and the attitude's NED/FRD->ENU/FLU together: the specific force rotated
    into the world averages +g up; the magnetometer rotated into the world points north
    (within the declination, +2.5 deg Zurich, -7.5 deg Chiba, and the hard iron)."""
    L = loaded(path)
    f = L.flight
    aw = _rotate_into_world(L, f.imu.stamps_ns, f.imu.accel).mean(axis=0)
    assert aw[2] == pytest.approx(9.8, abs=0.8) and np.hypot(aw[0], aw[1]) < 0.6
    m = f.sensors["mag"]
    mw = _rotate_into_world(L, m.stamps_ns, m.field_body).mean(axis=0)
    assert abs(np.degrees(np.arctan2(mw[0], mw[1]))) < 20.0
    assert mw[2] < 0  # northern hemisphere: the field dips down
    # autopilot body z (FLU up) points up
    up = L.autopilot.rotations.apply([0.0, 0.0, 1.0])
    assert np.all(up[:, 2] > 0.8)


@pytest.mark.parametrize("path", (ULG_ESC, BIN_HOVER), ids=lambda p: p.name)
def test_velocities_match_finite_differences_of_positions(path, loaded):
    L = loaded(path)
    for traj, tol in ((L.gnss_track, 0.25), (L.autopilot, 0.25)):
        t, p, v = traj.t, traj.p, traj.v
        fd = (p[2:] - p[:-2]) / (t[2:] - t[:-2])[:, None]
        ok = np.isfinite(v[1:-1]).all(axis=1)
        rms = np.sqrt(np.mean((fd[ok] - v[1:-1][ok]) ** 2, axis=0))
        assert np.all(rms < tol), rms
    if path == ULG_ESC:  # it moves: 29 x 18 m at up to 5.8 m/s
        assert np.sqrt(np.nanmean(L.gnss_track.v[:, :2] ** 2)) > 1.5


def test_autopilot_estimate_and_gnss_agree_horizontally(capsys):
    """`vgnav eval LOG LOG`: the autopilot track (EST) against the GNSS track (GT), two
    independent routes through the geodesy (EKF2's ref_lat/lon vs the first fix)."""
    _need(ULG_ESC)
    assert main(["eval", str(ULG_ESC), str(ULG_ESC), "--align", "none", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["matching"]["n_matched"] > 300
    e, n, u = rep["position_error_m"]["per_axis_rmse"]
    assert e < 0.5 and n < 0.5 and u < 4.0  # U differs by EKF2's baro-based height (~2 m)


def test_barometer_is_levelled_to_the_fixes(loaded):
    L = loaded(ULG_ESC)
    f = L.flight
    b = f.sensors["baro"]
    hb = np.interp(f.fix.stamps_ns.astype(float), b.stamps_ns.astype(float), b.altitude)
    assert np.median(np.abs(hb - f.fix.position[:, 2])) < 1.5
    assert f.extra["log"]["baro_offset_removed_m"] == pytest.approx(-153.4, abs=1.0)


# --------------------------------------------------------------------------- round trip

def test_converted_flight_reads_back_identical(loaded, tmp_path):
    from vgnav.loaders.convert import write_loaded

    for path in LOGS:
        L = loaded(path)
        write_loaded(L, tmp_path / path.stem)
        back = read_flight(tmp_path / path.stem)
        _assert_same(L.flight, back)


def _assert_same(a, b, where="flight"):
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            if f.name != "path":
                _assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype.kind == np.asarray(b).dtype.kind and np.array_equal(a, b), where
    else:
        assert a == b, where


def test_run_on_the_log_and_on_its_conversion_give_identical_outputs(tmp_path, capsys):
    _need(ULG_ESC)
    flight = tmp_path / "esc"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["convert", str(ULG_ESC), "--out", str(flight)]) == 0
        assert (flight / "autopilot.tum").is_file() and (flight / "gnss_track.tum").is_file()
        assert main(["run", str(ULG_ESC), "--mode", "filter", "--out", str(tmp_path / "a")]) == 0
        assert main(["run", str(flight), "--mode", "filter", "--out", str(tmp_path / "b")]) == 0
    a, b = (tmp_path / "a" / "filter.tum").read_bytes(), (tmp_path / "b" / "filter.tum").read_bytes()
    assert a == b and len(a.splitlines()) > 100
    assert (tmp_path / "a" / "filter_online.tum").read_bytes() == (tmp_path / "b" / "filter_online.tum").read_bytes()
    # every output, the autopilot's track and metrics.json included (complete.json names the inputs)
    names = sorted(p.name for p in (tmp_path / "a").iterdir() if p.name != "complete.json")
    assert names == sorted(p.name for p in (tmp_path / "b").iterdir() if p.name != "complete.json")
    assert "autopilot.tum" in names and "metrics.json" in names
    for n in names:
        if n != "metrics.json":
            assert (tmp_path / "a" / n).read_bytes() == (tmp_path / "b" / n).read_bytes(), n
    ma, mb = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("a", "b"))
    for m in (ma, mb):  # the run's own timings differ, everything else is the same
        for k in ("wall_time_s", "update_ms_median", "update_ms_p95"):
            m["filter"].pop(k)
    assert ma == mb and ma["autopilot"]["final"] is not None
    # output stamps are the log's boot-relative seconds, like the flight's
    first = float(a.splitlines()[1].split()[0])
    assert 5080.0 < first < 5121.0
    # the converted flight's autopilot.tum is the log's autopilot track
    assert main(["eval", str(flight), str(flight), "--align", "none", "--json"]) == 0
    capsys.readouterr()


def test_convert_refuses_a_non_flight_folder_and_leaves_it(tmp_path, capsys):
    _need(ULG_SMALL)
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert main(["convert", str(ULG_SMALL), "--out", str(out)]) == 2
    assert "not empty" in _one_line_error(capsys)
    assert main(["convert", str(ULG_SMALL), "--out", str(out), "--overwrite"]) == 2
    assert "not a flight" in _one_line_error(capsys)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert main(["convert", str(EUROC if EUROC.is_dir() else tmp_path), "--out", str(tmp_path / "x")]) == 2
    capsys.readouterr()


# --------------------------------------------------------------------------- bad logs

def _ulog_without(src: Path, dst: Path, topic: str) -> None:
    """Copy a ULog dropping every message of ``topic`` (its subscription and its data)."""
    b = src.read_bytes()
    out, pos, dropped = [b[:16]], 16, set()
    while pos + 3 <= len(b):
        size, kind = struct.unpack_from("<HB", b, pos)
        msg = b[pos:pos + 3 + size]
        if kind == ord("A") and msg[6:].decode("ascii", "replace") == topic:
            dropped.add(struct.unpack_from("<H", msg, 4)[0])
        elif not (kind == ord("D") and struct.unpack_from("<H", msg, 3)[0] in dropped):
            out.append(msg)
        pos += 3 + size
    dst.write_bytes(b"".join(out))


def _dataflash_without(src: Path, dst: Path, names: set[str]) -> None:
    """Copy a DataFlash log dropping every message whose FMT name is in ``names``."""
    b = src.read_bytes()
    lengths, nm, out, pos = {128: 89}, {128: "FMT"}, [], 0
    while pos + 3 <= len(b):
        if b[pos] != 0xA3 or b[pos + 1] != 0x95:
            out.append(b[pos:pos + 1])
            pos += 1
            continue
        t = b[pos + 2]
        if t == 128:
            typ, ln = b[pos + 3], b[pos + 4]
            lengths[typ], nm[typ] = ln, b[pos + 5:pos + 9].rstrip(b"\0").decode()
        n = lengths.get(t)
        if n is None:
            break
        if nm.get(t) not in names:
            out.append(b[pos:pos + n])
        pos += n
    dst.write_bytes(b"".join(out))


def test_truncated_ulog_is_a_one_line_error(tmp_path, capsys):
    _need(ULG_ESC)
    half = tmp_path / "half.ulg"
    data = ULG_ESC.read_bytes()
    half.write_bytes(data[:len(data) // 2])
    assert main(["info", str(half)]) == 2
    err = _one_line_error(capsys)
    assert str(half) in err and "truncated" in err
    assert main(["convert", str(half), "--out", str(tmp_path / "f")]) == 2
    assert not (tmp_path / "f").exists() and not any(p.name.startswith(".f.") for p in tmp_path.iterdir())
    capsys.readouterr()


def test_dataflash_without_gps_is_a_one_line_error(tmp_path, capsys):
    _need(BIN_HOVER)
    nogps = tmp_path / "nogps.bin"
    _dataflash_without(BIN_HOVER, nogps, {"GPS", "GPS2", "GPA", "GPA2"})
    assert main(["info", str(nogps)]) == 2
    err = _one_line_error(capsys)
    assert str(nogps) in err and "no GNSS fixes" in err and "GPS messages" in err
    assert main(["run", str(nogps), "--out", str(tmp_path / "r")]) == 2
    capsys.readouterr()


def test_ulog_without_imu_is_a_one_line_error(tmp_path, capsys):
    _need(ULG_SMALL)
    noimu = tmp_path / "noimu.ulg"
    _ulog_without(ULG_SMALL, noimu, "sensor_combined")
    assert main(["info", str(noimu)]) == 2
    err = _one_line_error(capsys)
    assert str(noimu) in err and "no IMU samples" in err and "sensor_combined" in err


def test_files_that_only_look_like_logs(tmp_path, capsys):
    fake = tmp_path / "fake.ulg"
    fake.write_bytes(b"not a log at all\n" * 4)
    assert main(["info", str(fake)]) == 2
    assert "not a ULog file" in _one_line_error(capsys)
    fake_bin = tmp_path / "fake.bin"
    fake_bin.write_bytes(b"\0" * 64)
    assert main(["info", str(fake_bin)]) == 2
    assert "not an ArduPilot DataFlash log" in _one_line_error(capsys)
    other = tmp_path / "notes.txt"
    other.write_text("hello")
    assert main(["info", str(other)]) == 2
    assert "not a flight directory" in _one_line_error(capsys)


def test_log_options_on_a_flight_directory_are_refused(tmp_path, capsys):
    imu = ImuData(stamps_ns=np.arange(50, dtype=np.int64) * 10_000_000, gyro=np.zeros((50, 3)),
                  accel=np.tile([0, 0, 9.81], (50, 1)), rate_hz=100.0)
    write_flight(Flight(name="tiny", imu=imu), tmp_path / "f")
    assert main(["info", str(tmp_path / "f"), "--gnss-instance", "1"]) == 2
    assert "--gnss-instance applies to flight logs" in _one_line_error(capsys)
    assert main(["run", str(tmp_path / "f"), "--gnss-delay", "0.2", "--out", str(tmp_path / "r")]) == 2
    assert "--gnss-delay" in _one_line_error(capsys)


def test_missing_parser_names_the_extra(tmp_path, monkeypatch, capsys):
    _need(ULG_SMALL, BIN_HOVER)
    monkeypatch.setitem(sys.modules, "pyulog", None)  # import pyulog -> ImportError
    monkeypatch.setitem(sys.modules, "pymavlink.mavutil", None)
    for path, package in ((ULG_SMALL, "pyulog"), (BIN_HOVER, "pymavlink.mavutil")):
        assert main(["info", str(path)]) == 2
        err = _one_line_error(capsys)
        assert str(path) in err and f"'{package}'" in err and "pip install 'vgnav[logs]'" in err


def test_info_on_a_flight_directory_imports_no_log_parser(tmp_path):
    imu = ImuData(stamps_ns=np.arange(50, dtype=np.int64) * 10_000_000, gyro=np.zeros((50, 3)),
                  accel=np.tile([0, 0, 9.81], (50, 1)), rate_hz=100.0)
    write_flight(Flight(name="tiny", imu=imu), tmp_path / "f")
    probe = textwrap.dedent("""
        import json, sys
        from vgnav.cli.main import main
        assert main(["info", sys.argv[1]]) == 0
        print(json.dumps(sorted(m for m in ("pyulog", "pymavlink", "scipy", "pyproj", "gtsam") if m in sys.modules)))
    """)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", probe, str(tmp_path / "f")], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == []


# --------------------------------------------------------------------------- field generations (synthetic)

def test_px4_gnss_field_generations_read_the_same():
    from vgnav.loaders import ulog

    n = 3
    common = {"timestamp": np.array([1_000_000, 1_200_000, 1_400_000], np.uint64),
              "eph": np.full(n, 0.5, np.float32), "epv": np.full(n, 0.8, np.float32),
              "fix_type": np.full(n, 3, np.uint8), "vel_n_m_s": np.full(n, 1.0, np.float32),
              "vel_e_m_s": np.full(n, 2.0, np.float32), "vel_d_m_s": np.full(n, -0.5, np.float32),
              "vel_ned_valid": np.ones(n, np.int8), "s_variance_m_s": np.full(n, 0.3, np.float32),
              "time_utc_usec": np.array([1_600_000_000_000_000 + k * 200_000 for k in range(n)], np.uint64)}
    old = {**common, "lat": np.array([473565765] * n, np.int32), "lon": np.array([85189121] * n, np.int32),
           "alt": np.array([428924] * n, np.int32), "alt_ellipsoid": np.array([476264] * n, np.int32)}
    new = {**common, "latitude_deg": np.full(n, 47.3565765), "longitude_deg": np.full(n, 8.5189121),
           "altitude_msl_m": np.full(n, 428.924), "altitude_ellipsoid_m": np.full(n, 476.264)}
    a, utc_a = ulog._gnss(Path("x.ulg"), {"vehicle_gps_position": {0: old}}, "vehicle_gps_position", 0)
    b, utc_b = ulog._gnss(Path("x.ulg"), {"sensor_gps": {0: new}}, "sensor_gps", 0)
    for f in ("stamps_ns", "lat", "lon", "alt_amsl", "alt_ellipsoid", "sigma_h", "sigma_v", "vel_ned", "vel_sigma"):
        assert np.allclose(getattr(a, f), getattr(b, f), rtol=0, atol=1e-9), f
    assert a.lat[0] == 47.3565765 and a.sigma_h[0] == 0.5 and utc_a == utc_b == 1_599_999_999_000_000_000


def test_ardupilot_3x_stamps_use_timems_and_the_gps_boot_time():
    from vgnav.loaders import dataflash

    imu = [{"TimeMS": 1000 + 20 * k, "GyrX": 0.0, "GyrY": 0.0, "GyrZ": 0.0, "AccX": 0.0, "AccY": 0.0,
            "AccZ": -9.8} for k in range(5)]
    raw = dataflash._imu(Path("x.bin"), {0: imu}, 0)
    assert np.array_equal(raw.stamps_ns, (1000 + 20 * np.arange(5)) * 1_000_000)
    week_ms = 345_600_000
    gps = [{"Status": 3, "TimeMS": week_ms + 200 * k, "Week": 1800, "NSats": 9, "HDop": 1.2, "Lat": 47.0,
            "Lng": 8.0, "RelAlt": 0.0, "Alt": 400.0, "Spd": 2.0, "GCrs": 90.0, "VZ": -0.5, "T": 5000 + 200 * k}
           for k in range(4)]
    g, utc = dataflash._gnss(Path("x.bin"), {0: gps}, {}, 0)
    assert np.array_equal(g.stamps_ns, (5000 + 200 * np.arange(4)) * 1_000_000)
    assert np.allclose(g.vel_ned[0], [0.0, 2.0, -0.5], atol=1e-12)  # course 90 deg: east
    assert not g.vel_valid.any() and np.all(np.isnan(g.sigma_h))     # no GPA: no accuracies
    boot_utc = (dataflash.GPS_EPOCH_UNIX_S - dataflash.GPS_UTC_LEAP_S + 1800 * 604800) * 10**9 + week_ms * 10**6 - 5 * 10**9
    assert utc == boot_utc
    # a 4.1+ log names the instance in the field I
    assert dataflash._instance("IMU", {"I": 2}) == 2 and dataflash._instance("IMU3", {}) == 2
