"""The barometer plug-in (vgnav.sensors.baro) and the plug-in registry seen from the core."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from vgnav.errors import FormatError
from vgnav.estimation.stream import StreamOptions, flight_stream
from vgnav.io.flight_reader import read_flight
from vgnav.io.flight_writer import write_flight
from vgnav.sensors import PLUGINS, known_blocks, plugin
from vgnav.sensors.baro import BARO_BIAS, BaroAltitude, BaroOptions
from vgnav.sim import Scenario, SimConfig, simulate


@pytest.fixture(scope="module")
def flight_dir(tmp_path_factory):
    fl = simulate(SimConfig(Scenario.SURVEY, seed=1, duration=6.0))
    return write_flight(fl, tmp_path_factory.mktemp("baro") / "f")


def _rewrite_altitudes(d, edit) -> None:
    p = d / "mav0" / "baro0" / "data.csv"
    lines = p.read_text().splitlines()
    lines[1:] = [edit(k, ln) for k, ln in enumerate(lines[1:])]
    p.write_text("\n".join(lines) + "\n")


def test_registry_and_blocks() -> None:
    assert plugin("baro").folder == "baro0" and plugin("baro") in PLUGINS
    assert BARO_BIAS in known_blocks() and BaroAltitude.blocks == (BARO_BIAS,)
    with pytest.raises(KeyError, match="registered"):
        plugin("no-such-sensor")


def test_stream_options_switch_the_sensor_off(flight_dir) -> None:
    fl = read_flight(flight_dir)
    on = [m for m in flight_stream(fl).measurements if isinstance(m, BaroAltitude)]
    off = [m for m in flight_stream(fl, StreamOptions(sensors={"baro": BaroOptions(use=False)})).measurements
           if isinstance(m, BaroAltitude)]
    assert len(on) == fl.sensor("baro").stamps_ns.size and off == []


def test_a_few_impossible_altitudes_are_dropped_and_counted(flight_dir, tmp_path) -> None:
    d = write_flight(read_flight(flight_dir), tmp_path / "one-bad")
    _rewrite_altitudes(d, lambda k, ln: (ln.split(",")[0] + ",50000.0") if k == 10 else ln)
    fl = read_flight(d)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        stream = flight_stream(fl)
    n = sum(isinstance(m, BaroAltitude) for m in stream.measurements)
    assert n == fl.sensor("baro").stamps_ns.size - 1
    assert any("1 impossible altitude" in str(x.message) for x in w)
    # ... and flagged: one event spanning the dropped sample's neighbours (A10d)
    ev = [e for e in stream.faults if e.kind == "baro_impossible"]
    tb = (fl.sensor("baro").stamps_ns - fl.t0_ns) * 1e-9
    assert len(ev) == 1 and ev[0].count == 1
    assert ev[0].t_start == pytest.approx(tb[9]) and ev[0].t_end == pytest.approx(tb[11])


def test_mostly_impossible_altitudes_are_an_error_at_the_first(flight_dir, tmp_path) -> None:
    d = write_flight(read_flight(flight_dir), tmp_path / "all-bad")
    _rewrite_altitudes(d, lambda k, ln: ln.split(",")[0] + ",nan")
    with pytest.raises(FormatError, match=r"baro0/data.csv:2: field 'altitude \[m\]'.*impossible"):
        read_flight(d)


def test_an_unreadable_optional_sensor_file_is_an_error_not_an_absent_sensor(flight_dir, tmp_path) -> None:
    d = write_flight(read_flight(flight_dir), tmp_path / "loop")
    p = d / "mav0" / "baro0" / "data.csv"
    p.unlink()
    os.symlink(p, p)                                          # a symlink loop
    with pytest.raises(FormatError, match="baro0/data.csv"):
        read_flight(d)


@pytest.mark.parametrize("sigma", ["1e-300", "1e200"])
def test_fix_sigma_out_of_bounds_is_an_error_naming_the_bound(flight_dir, tmp_path, sigma) -> None:
    d = write_flight(read_flight(flight_dir), tmp_path / f"fix{sigma}")
    p = d / "mav0" / "fix0" / "data.csv"
    lines = p.read_text().splitlines()
    f = lines[2].split(",")
    f[5] = sigma
    lines[2] = ",".join(f)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=r"fix0/data.csv:3: field 'sigma_x \[m\]'.*outside \[0.001, 100000\]"):
        read_flight(d)


def test_a_flight_without_the_sensor_has_no_entry(flight_dir, tmp_path) -> None:
    fl = read_flight(flight_dir)
    from dataclasses import replace
    bare = write_flight(replace(fl, sensors={}), tmp_path / "bare")
    assert not (bare / "mav0" / "baro0").exists() and read_flight(bare).sensor("baro") is None
    assert np.array_equal(read_flight(bare).imu.stamps_ns, fl.imu.stamps_ns)
