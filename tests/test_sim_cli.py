"""``vgnav simulate``: writes a flight that reads back identical to the in-memory simulation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.io.flight_reader import read_flight
from vgnav.sim import FixParams, Scenario, SimConfig, simulate


def _assert_same(read, mem):
    for name in ("imu", "baro", "fix", "groundtruth"):
        get = (lambda fl: fl.sensor(name)) if name == "baro" else (lambda fl: getattr(fl, name))
        a, b = get(read), get(mem)
        for f in dataclasses.fields(b):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if isinstance(vb, np.ndarray):
                np.testing.assert_array_equal(va, vb, err_msg=f"{name}.{f.name}")


def test_cli_survey_reads_back(tmp_path, capsys):
    out = tmp_path / "survey"
    rc = main(["simulate", "survey", "--out", str(out), "--duration", "60", "--seed", "1", "--no-camera"])
    assert rc == 0
    summary = capsys.readouterr().out
    assert str(out) in summary and "12001 samples" in summary
    flight = read_flight(out)
    mem = simulate(SimConfig(Scenario.SURVEY, seed=1, duration=60.0))
    _assert_same(flight, mem)
    assert flight.origin == mem.origin
    assert flight.name == "sim_survey_seed1"
    assert flight.imu.noise == mem.imu.noise
    assert flight.extra["simulator"]["seed"] == 1


def test_cli_landing_with_fix_options(tmp_path, capsys):
    out = tmp_path / "landing"
    rc = main(["simulate", "landing", "--out", str(out), "--seed", "4", "--noise-free", "--no-camera",
               "--fix-rate", "2", "--fix-delay", "0.25", "--fix-outage", "30:20",
               "--fix-outage", "100:10", "--fix-outlier-rate", "0.2", "--name", "demo"])
    assert rc == 0
    flight = read_flight(out)
    assert flight.name == "demo"
    assert len(flight.landmarks.names) == 20
    mem = simulate(SimConfig(Scenario.LANDING, seed=4, noise_free=True, name="demo",
                             fix=FixParams(rate_hz=2.0, delay_s=0.25, outlier_rate=0.2,
                                           outages=((30.0, 20.0), (100.0, 10.0)))))
    _assert_same(flight, mem)
    t = (flight.fix.stamps_ns - flight.t0_ns) / 1e9
    assert not np.any((t >= 30) & (t < 50)) and not np.any((t >= 100) & (t < 110))
    np.testing.assert_array_equal(flight.fix.arrival_ns - flight.fix.stamps_ns, 250_000_000)
    np.testing.assert_allclose(flight.landmarks.lla, mem.landmarks.lla)


def test_cli_refuses_non_empty_output_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "f"
    args = ["simulate", "survey", "--out", str(out), "--duration", "5", "--no-camera"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args + ["--seed", "2"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(args + ["--seed", "2", "--overwrite"]) == 0
    mem = simulate(SimConfig(Scenario.SURVEY, seed=2, duration=5.0))
    np.testing.assert_array_equal(read_flight(out).imu.accel, mem.imu.accel)


@pytest.mark.parametrize("extra, message", [
    (["--fix-rate", "0"], "fix rate"),
    (["--fix-outlier-rate", "2"], "outlier rate"),
    (["--seed", "-3"], "seed"),
    (["--duration", "0"], "duration"),
])
def test_cli_bad_values_are_one_line_errors(tmp_path, capsys, extra, message):
    out = tmp_path / "bad"
    assert main(["simulate", "survey", "--out", str(out)] + extra) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_cli_bad_outage_syntax(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "survey", "--out", str(tmp_path / "x"), "--fix-outage", "10"])
    assert exc.value.code == 2
    assert "START:DURATION" in capsys.readouterr().err


def test_cli_cameras_write_frames_and_map(tmp_path):
    """Landing: forward cam0 frames; survey: nadir cam0 frames plus the satellite map named in flight.yaml."""
    from vgnav.io.flight_reader import read_flight
    from vgnav.maps import map_spec_from_flight_extra
    from vgnav.maps.tiles import read_tiles

    land = tmp_path / "land"
    assert main(["simulate", "landing", "--out", str(land), "--duration", "2", "--camera-rate", "2",
                 "--resolution", "160x84", "--night"]) == 0
    fl = read_flight(land)
    assert fl.cam0 is not None and fl.cam0.stamps_ns.size == 5 and fl.cam0.info.resolution == (160, 84)
    assert fl.extra["simulator"]["cam0"]["night"] is True
    surv = tmp_path / "surv"
    assert main(["simulate", "survey", "--out", str(surv), "--duration", "2", "--camera-rate", "2",
                 "--resolution", "160x120"]) == 0
    fs = read_flight(surv)
    assert fs.cam0 is not None and fs.cam0.stamps_ns.size == 5
    path, _fmt = map_spec_from_flight_extra(fs.extra, surv)
    assert len(read_tiles(path).tiles) >= 1


def test_cli_camera_option_errors(tmp_path):
    assert main(["simulate", "survey", "--out", str(tmp_path / "a"), "--night"]) == 2
    assert main(["simulate", "landing", "--out", str(tmp_path / "b"), "--map", str(tmp_path)]) == 2
    assert main(["simulate", "landing", "--out", str(tmp_path / "c"), "--resolution", "12x"]) == 2
