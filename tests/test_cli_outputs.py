"""Output folders and option values of the CLI: bad --out/--rerun and absurd numbers fail before any
work (exit 2, one line), stale results are removed, complete.json is written last and only after
everything else, Ctrl-C gives exit 130, ``vgnav eval`` refuses incomplete folders and absurd TUM values."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from vgnav.cli.main import build_parser, main
from vgnav.errors import VgnavError
from vgnav.io.results_dir import (COMPLETE_JSON, INCOMPLETE_MARKER, check_result_file, config_digest,
                                  is_complete, prepare_results_dir, read_complete, write_complete)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A 20 s survey without camera (IMU, baro, fixes, ground truth)."""
    d = tmp_path_factory.mktemp("flight") / "f20"
    assert main(["simulate", "survey", "--no-camera", "--duration", "20", "--seed", "2", "--out", str(d)]) == 0
    return d


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if anything reads a flight or estimates."""
    import vgnav.io.flight_reader
    import vgnav.runner

    def boom(*_a, **_k):
        raise AssertionError("work started although the arguments are invalid")

    monkeypatch.setattr(vgnav.runner, "run_flight", boom)
    monkeypatch.setattr(vgnav.io.flight_reader, "read_flight", boom)


def _usage_error(capsys, argv) -> str:
    """Run ``main(argv)`` expecting argparse's exit 2; returns the one stderr line."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _run(flight, out, *extra) -> list[str]:
    return ["run", str(flight), "--mode", "filter", "--out", str(out), *extra]


# --------------------------------------------------------------------------- fail before the work


def test_out_is_a_file(flight, tmp_path, capsys, no_work):
    f = tmp_path / "results"
    f.write_text("not a folder\n")
    line = _usage_error(capsys, _run(flight, f))
    assert "--out" in line and str(f) in line and "not a directory" in line
    assert f.read_text() == "not a folder\n"


def test_out_below_a_file(flight, tmp_path, capsys, no_work):
    f = tmp_path / "file"
    f.write_text("x")
    line = _usage_error(capsys, _run(flight, f / "sub"))
    assert "--out" in line and "is not a directory" in line


def test_out_read_only(flight, tmp_path, capsys, no_work):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        try:  # root (or a filesystem that ignores modes) can still write: nothing to test then
            (ro / "probe").write_text("x")
            (ro / "probe").unlink()
            pytest.skip("this user can write into a 0o500 directory (root)")
        except PermissionError:
            pass
        line = _usage_error(capsys, _run(flight, ro))
        assert "--out" in line and "not writable" in line
        line = _usage_error(capsys, _run(flight, ro / "new"))
        assert "--out" in line and "not writable" in line
    finally:
        ro.chmod(0o700)


def test_out_read_only_as_root_without_dac_override(flight, tmp_path):
    """Root passes mode bits; with CAP_DAC_OVERRIDE dropped (setpriv) it cannot, and --out must say so."""
    import shutil

    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for out in (ro, ro / "new"):
            r = subprocess.run(["setpriv", "--bounding-set", "-dac_override,-dac_read_search", "--",
                                sys.executable, "-m", "vgnav.cli.main", *_run(flight, out)],
                               capture_output=True, text=True, timeout=120, cwd=tmp_path,
                               env=dict(os.environ, PYTHONPATH=str(ROOT)))
            if r.returncode != 2 and "Operation not permitted" in r.stderr:
                pytest.skip("setpriv cannot change the bounding set here")
            assert r.returncode == 2, r.stderr
            err = r.stderr.strip().splitlines()
            assert len(err) == 1 and "--out" in err[0] and "not writable" in err[0]
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_rerun_is_a_directory(flight, tmp_path, capsys, no_work):
    (tmp_path / "rec").mkdir()
    line = _usage_error(capsys, _run(flight, tmp_path / "out", "--rerun", str(tmp_path / "rec")))
    assert "--rerun" in line and "is a directory" in line
    assert not (tmp_path / "out").exists()


def test_rerun_below_a_file(flight, tmp_path, capsys, no_work):
    (tmp_path / "file").write_text("x")
    line = _usage_error(capsys, _run(flight, tmp_path / "out", "--rerun", str(tmp_path / "file" / "a.rrd")))
    assert "--rerun" in line and "not a directory" in line


@pytest.mark.parametrize("value", ["1e9", "0", "-5", "nan", "inf", "fast"])
def test_keyframe_rate_out_of_range(flight, tmp_path, capsys, no_work, value):
    line = _usage_error(capsys, _run(flight, tmp_path / "out", "--keyframe-rate", value))
    assert "--keyframe-rate" in line and "(0, 1000] Hz" in line and repr(value) in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, option", [
    (["run", "F", "--out", "O", "--lag", "1e12"], "--lag"),
    (["run", "F", "--out", "O", "--filter-lag", "-1"], "--filter-lag"),
    (["run", "F", "--out", "O", "--fix-until", "nan"], "--fix-until"),
    (["demo", "--duration", "1e9"], "--duration"),
    (["demo", "--outage", "10", "inf"], "--outage"),
    (["demo", "--seed", "-1"], "--seed"),
    (["eval", "a.tum", "b.tum", "--rpe-delta", "inf"], "--rpe-delta"),
    (["eval", "a.tum", "b.tum", "--threshold", "nan"], "--threshold"),
    (["eval", "a.tum", "b.tum", "--max-gap", "0"], "--max-gap"),
    (["simulate", "survey", "--out", "O", "--fix-delay", "1e9"], "--fix-delay"),
    (["simulate", "survey", "--out", "O", "--fix-sigma", "0"], "--fix-sigma"),
    (["simulate", "survey", "--out", "O", "--camera-rate", "1e6"], "--camera-rate"),
    (["simulate", "survey", "--out", "O", "--fix-outage", "0:1e300"], "--fix-outage"),
    (["afrc-landing", "--out", "O", "--camera-rate", "0"], "--camera-rate"),
    (["afrc-landing", "--out", "O", "--gnss-until", "-inf"], "--gnss-until"),
    (["satloc-survey", "--out", "O", "--workers", "0"], "--workers"),
    (["satloc-survey", "--out", "O", "--duration", "nan"], "--duration"),
])
def test_every_command_bounds_its_numbers(tmp_path, capsys, monkeypatch, no_work, argv, option):
    monkeypatch.chdir(tmp_path)
    line = _usage_error(capsys, argv)
    assert option in line
    assert not (tmp_path / "O").exists()


@pytest.mark.parametrize("command", ["demo", "afrc-landing", "satloc-survey", "simulate"])
def test_every_command_checks_out(tmp_path, capsys, no_work, command):
    f = tmp_path / "file"
    f.write_text("x")
    argv = [command, "--out", str(f)] if command != "simulate" else ["simulate", "survey", "--out", str(f)]
    assert "--out" in _usage_error(capsys, argv)


# Options that keep their historical check after parsing (a VgnavError, ``main`` returns 2;
# tests/test_sim_cli.py pins that) instead of a bounded argparse type.
CHECKED_AFTER_PARSING = {("simulate", "--duration"), ("simulate", "--fix-rate"),
                         ("simulate", "--fix-outlier-rate"), ("simulate", "--seed")}


def test_no_numeric_option_is_unbounded():
    """Every float/int option has a bounded type (or is in CHECKED_AFTER_PARSING)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    loose = []
    for name, p in sub.choices.items():
        for a in p._actions:
            if a.type in (float, int) and (name, a.option_strings[0]) not in CHECKED_AFTER_PARSING:
                loose.append((name, a.option_strings[0]))
    assert loose == []


@pytest.mark.parametrize("extra, message", [
    (["--fix-rate", "1e9"], "fix rate"), (["--duration", "1e9"], "duration"), (["--seed", str(2 ** 40)], "seed"),
])
def test_simulate_upper_bounds(tmp_path, capsys, extra, message):
    out = tmp_path / "f"
    assert main(["simulate", "survey", "--no-camera", "--out", str(out)] + extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and ("in [" in err[0] or "in (" in err[0])
    assert not out.exists()


def test_simulate_refuses_non_empty_out_before_simulating(tmp_path, capsys, monkeypatch):
    import vgnav.sim

    monkeypatch.setattr(vgnav.sim, "simulate", lambda *a, **k: pytest.fail("simulated"))
    (tmp_path / "f").mkdir()
    (tmp_path / "f" / "x.txt").write_text("x")
    assert main(["simulate", "survey", "--no-camera", "--out", str(tmp_path / "f")]) == 2
    assert "not empty" in capsys.readouterr().err


# --------------------------------------------------------------------------- never half-write


def _stale(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in ("batch.tum", "batch_cov.csv", "isam2_health.csv", "isam2_innovations.csv", "metrics.json",
                 "report.png", "config.toml", "old.rrd"):
        (out / name).write_text("stale\n")
    (out / COMPLETE_JSON).write_text(json.dumps({"status": "ok", "files": ["batch.tum", "old.rrd"]}))
    (out / "notes.txt").write_text("mine\n")
    (out / ".map-cache").mkdir()
    (out / ".map-cache" / "vgnav_map_0.npz").write_text("cache\n")
    (out / "sub").mkdir()
    (out / "sub" / "keep.tum").write_text("nested\n")


KEPT = {"notes.txt", ".map-cache", "sub"}


def test_run_replaces_stale_results_and_writes_complete_last(flight, tmp_path, capsys):
    out = tmp_path / "res"
    _stale(out)
    rc = main(_run(flight, out, "--rerun", str(tmp_path / "cmp.rrd")))
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert KEPT <= names
    assert (out / ".map-cache" / "vgnav_map_0.npz").is_file() and (out / "sub" / "keep.tum").is_file()
    for gone in ("batch.tum", "batch_cov.csv", "isam2_health.csv", "isam2_innovations.csv", "report.png",
                 "config.toml", "old.rrd", INCOMPLETE_MARKER):
        assert gone not in names, gone
    doc = read_complete(out)
    assert doc["status"] == "ok" and is_complete(out)
    assert doc["command"][:2] == ["vgnav", "run"] and "--mode" in doc["command"]
    assert len(doc["config_digest"]) == 64 and doc["vgnav_version"]
    assert doc["finished_utc"].endswith("Z")
    results = {"filter.tum", "filter_cov.csv", "filter_online.tum", "filter_online_cov.csv", "filter_health.csv",
               "filter_online_health.csv", "filter_innovations.csv", "metrics.json"}
    assert names - KEPT == results | {COMPLETE_JSON}
    assert set(doc["files"]) == results | {str((tmp_path / "cmp.rrd").resolve())}
    assert json.loads((out / "metrics.json").read_text())["filter"]["final"] is not None  # rewritten, not stale
    t_complete = (out / COMPLETE_JSON).stat().st_mtime_ns
    assert all((out / f).stat().st_mtime_ns <= t_complete for f in results)
    # Same options => same digest; another keyframe rate => another digest.
    assert main(_run(flight, out, "--rerun", str(tmp_path / "cmp.rrd"))) == 0
    assert read_complete(out)["config_digest"] == doc["config_digest"]
    assert main(_run(flight, out, "--keyframe-rate", "4")) == 0
    assert read_complete(out)["config_digest"] != doc["config_digest"]
    capsys.readouterr()


def test_failure_while_writing_leaves_no_complete_json(flight, tmp_path, capsys, monkeypatch):
    import vgnav.runner

    out = tmp_path / "res"
    _stale(out)

    def disk_full(path, *_a, **_k):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(vgnav.runner, "write_cov_csv", disk_full)  # after filter.tum, before metrics.json
    rc = main(_run(flight, out))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "No space left on device" in err[0]
    assert not (out / COMPLETE_JSON).exists() and not is_complete(out)
    assert not (out / "metrics.json").exists()       # the stale one is gone, no new one was written
    assert not (out / "batch.tum").exists()
    assert (out / "filter.tum").is_file() and (out / INCOMPLETE_MARKER).is_file()
    assert KEPT <= {p.name for p in out.iterdir()}
    # ... and eval refuses what the failed run left.
    assert main(["eval", str(out / "filter.tum"), str(flight)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "incomplete" in err[0] and str(out) in err[0]


def test_out_blocked_by_a_directory_fails_before_estimating(flight, tmp_path, capsys, monkeypatch):
    import vgnav.runner

    monkeypatch.setattr(vgnav.runner, "run_flight", lambda *a, **k: pytest.fail("estimated"))
    out = tmp_path / "res"
    _stale(out)
    (out / "filter.tum").mkdir()
    assert main(_run(flight, out)) == 2
    assert "filter.tum" in capsys.readouterr().err
    assert (out / "metrics.json").read_text() == "stale\n"  # nothing removed
    assert main(_run(flight, flight)) == 2  # --out FLIGHT: would mix results into the flight
    assert "flight directory" in capsys.readouterr().err


def test_ctrl_c_during_estimation(flight, tmp_path, capsys, monkeypatch):
    import vgnav.runner

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    out = tmp_path / "res"
    _stale(out)
    monkeypatch.setattr(vgnav.runner, "run_flight", interrupted)
    assert main(_run(flight, out)) == 130
    assert capsys.readouterr().err == "vgnav: interrupted\n"
    assert not (out / COMPLETE_JSON).exists() and not (out / "metrics.json").exists()


def test_ctrl_c_while_building_the_parser(capsys, monkeypatch):
    import vgnav.cli.main as cli_main

    def interrupted(name, *_a):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_main.importlib, "import_module", interrupted)
    assert main(["--help"]) == 130
    assert capsys.readouterr().err == "vgnav: interrupted\n"


def _python(code: str, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], capture_output=True, text=True,
                          env=env, timeout=120)


def test_sigint_during_imports_and_during_a_run(flight, tmp_path):
    """A real SIGINT (the process signals itself at a known point): exit 130, one line, no complete.json."""
    code = """
        import importlib, os, signal, sys
        import vgnav.cli.main as m
        where, argv = sys.argv[1], sys.argv[2:]
        if where == "import":
            real = importlib.import_module
            def imp(name, *a):
                if name == "vgnav.cli.cmd_run":
                    os.kill(os.getpid(), signal.SIGINT)
                return real(name, *a)
            importlib.import_module = imp
        else:
            import vgnav.runner
            real_run = vgnav.runner.run_flight
            def run_flight(*a, **k):
                os.kill(os.getpid(), signal.SIGINT)
                return real_run(*a, **k)
            vgnav.runner.run_flight = run_flight
        sys.exit(m.main(argv))
    """
    out = tmp_path / "res"
    _stale(out)
    for where in ("import", "run"):
        r = _python(code, where, *_run(flight, out))
        assert r.returncode == 130, r.stderr
        assert r.stderr == "vgnav: interrupted\n"
    assert not (out / COMPLETE_JSON).exists() and not (out / "metrics.json").exists()


# --------------------------------------------------------------------------- readers


def _tum_lines(n: int = 30) -> list[str]:
    return [f"{1.7e9 + 0.1 * i:.9f} {i * 1.0:.3f} 2.000 3.000 0 0 0 1" for i in range(n)]


def test_eval_refuses_an_incomplete_results_folder(flight, tmp_path, capsys):
    out = tmp_path / "res"
    assert main(_run(flight, out)) == 0
    capsys.readouterr()
    assert main(["eval", str(out / "filter.tum"), str(flight), "--align", "none"]) == 0
    (out / COMPLETE_JSON).unlink()  # as after a run that did not finish
    for argv in (["eval", str(out / "filter.tum"), str(flight)],
                 ["eval", str(flight / "mav0" / "state_groundtruth_estimate0" / "data.csv"), str(out / "filter.tum")],
                 ["eval", str(tmp_path / "x.tum"), str(flight), "--cov", str(out / "filter_cov.csv")]):
        (tmp_path / "x.tum").write_text("\n".join(_tum_lines()) + "\n")
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "incomplete" in err[0] and COMPLETE_JSON in err[0]


def test_eval_reads_a_plain_tum_file(tmp_path, capsys):
    """No metrics.json, no complete.json: not a vgnav results folder, read as before."""
    (tmp_path / "a.tum").write_text("\n".join(_tum_lines()) + "\n")
    (tmp_path / "other.tum").write_text("\n".join(_tum_lines()) + "\n")
    assert main(["eval", str(tmp_path / "a.tum"), str(tmp_path / "other.tum"), "--align", "none"]) == 0
    assert "RMSE" in capsys.readouterr().out


@pytest.mark.parametrize("value, field", [("1e300", "x"), ("-2e7", "y"), ("nan", "z"), ("inf", "x")])
def test_eval_absurd_tum_value_names_file_and_line(tmp_path, capsys, value, field):
    lines = _tum_lines()
    parts = lines[19].split()
    parts["txyz".index(field)] = value
    lines[19] = " ".join(parts)
    bad = tmp_path / "bad.tum"
    bad.write_text("# t x y z qx qy qz qw\n" + "\n".join(lines) + "\n")
    (tmp_path / "gt.tum").write_text("\n".join(_tum_lines()) + "\n")
    assert main(["eval", str(bad), str(tmp_path / "gt.tum")]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and f"{bad}:21" in err[0] and f"'{field}'" in err[0]
    assert "RuntimeWarning" not in captured.err and captured.out == ""


# --------------------------------------------------------------------------- results_dir functions


def test_results_dir_functions(tmp_path):
    d = tmp_path / "r"
    assert prepare_results_dir(d) == d and (d / INCOMPLETE_MARKER).is_file()
    assert read_complete(d) is None and not is_complete(d)
    (d / "a.tum").write_text("x")
    with pytest.raises(VgnavError, match="incomplete"):
        check_result_file(d / "a.tum")
    write_complete(d, command=["vgnav", "x"], config={"b": 1, "a": [1.5, float("nan")]}, files=[d / "a.tum"])
    assert is_complete(d) and not (d / INCOMPLETE_MARKER).exists()
    check_result_file(d / "a.tum")
    doc = read_complete(d)
    assert doc["files"] == ["a.tum"] and doc["command"] == ["vgnav", "x"]
    assert doc["config_digest"] == config_digest({"a": [1.5, float("nan")], "b": 1})  # key order is irrelevant
    (d / COMPLETE_JSON).write_text("{not json")
    assert not is_complete(d)
    with pytest.raises(VgnavError, match="not valid JSON"):
        read_complete(d)
    (tmp_path / "file").write_text("x")
    with pytest.raises(VgnavError, match="not a directory"):
        prepare_results_dir(tmp_path / "file")
