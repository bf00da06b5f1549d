"""Health files, metrics and ``--strict`` of ``vgnav run`` (no ground truth is used for the flags)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.estimation.health import VOCABULARY
from vgnav.io.flight_writer import write_flight
from vgnav.io.health_csv import HEALTH_HEADER, INNOVATIONS_HEADER, read_health_csv
from vgnav.io.tum import read_tum
from vgnav.sim import FixParams, Scenario, SimConfig, simulate


@pytest.fixture(scope="module")
def flight_dir(tmp_path_factory):
    fl = simulate(SimConfig(scenario=Scenario.SURVEY, seed=4, duration=40.0, fix=FixParams(rate_hz=1.0)))
    return write_flight(fl, tmp_path_factory.mktemp("hflight") / "survey")


def test_health_files_share_the_tum_stamps_and_mark_the_denial(flight_dir, tmp_path, capsys) -> None:
    out = tmp_path / "res"
    assert main(["run", str(flight_dir), "--mode", "fixed-lag", "--out", str(out), "--fix-until", "15"]) == 0
    table = capsys.readouterr().out
    assert "health" in table.splitlines()[0]
    for name in ("fixed-lag", "fixed-lag_online"):
        tum = read_tum(out / f"{name}.tum")
        assert (out / f"{name}_health.csv").read_text().splitlines()[0] == HEALTH_HEADER
        stamps, flags, unaided = read_health_csv(out / f"{name}_health.csv")
        np.testing.assert_array_equal(stamps, np.round(tum.t * 1e9).astype(np.int64))  # same stamps
        t_rel = (stamps - stamps[0]) / 1e9
        dr = np.array(["dead_reckoning" in f for f in flags])
        assert dr[t_rel > 20.0].all() and not dr[t_rel < 12.0].any()
        assert np.all(unaided[t_rel > 20.0] > 5.0)
        assert all(k in VOCABULARY or k.startswith("fault_") for f in flags for k in f)
    lines = (out / "fixed-lag_innovations.csv").read_text().splitlines()
    assert lines[0] == INNOVATIONS_HEADER and 8 <= len(lines) - 1 <= 16
    m = json.loads((out / "metrics.json").read_text())["fixed-lag"]
    h = m["health"]
    assert h["vocabulary"] == list(VOCABULARY)
    assert h["online"]["states"] == len(read_tum(out / "fixed-lag_online.tum"))
    assert h["online"]["dead_reckoning"] > 0 and h["online"]["inconsistent"] == 0
    assert m["innovations"]["count"] == len(lines) - 1


def test_strict_exits_3_only_when_an_output_is_inconsistent(flight_dir, tmp_path, capsys) -> None:
    # dead reckoning alone is not a failure
    assert main(["run", str(flight_dir), "--mode", "batch", "--out", str(tmp_path / "a"), "--fix-until", "15",
                 "--strict"]) == 0
    # from 25 s on every fix is 40 m east of where it says it is (sigma 3 m): the innovations are far
    # larger than the estimator's covariance allows, whatever it then does with them
    bad = tmp_path / "shifted"
    import shutil
    shutil.copytree(flight_dir, bad)
    p = bad / "mav0" / "fix0" / "data.csv"
    rows = p.read_text().splitlines()
    t0 = int(rows[1].split(",")[0])
    out_rows = [rows[0]]
    for r in rows[1:]:
        f = r.split(",")
        if int(f[0]) - t0 >= 25_000_000_000:
            f[2] = repr(float(f[2]) + 40.0)
        out_rows.append(",".join(f))
    p.write_text("\n".join(out_rows) + "\n")
    capsys.readouterr()
    rc = main(["run", str(bad), "--mode", "filter", "--out", str(tmp_path / "b"), "--strict"])
    err = capsys.readouterr().err
    assert rc == 3 and "inconsistent" in err
    assert (tmp_path / "b" / "complete.json").is_file()  # the files are written either way
    _, flags, _ = read_health_csv(tmp_path / "b" / "filter_online_health.csv")
    assert any("inconsistent" in f for f in flags)
