"""``vgnav run LOG``: the autopilot's own estimate beside vgnav's modes, scoring against the
GNSS track, denial on a real log and the slow-IMU health flag (docs/logs.md).

Needs ../shared/data (or $VGNAV_SHARED_DATA) and pyulog; skips cleanly without them. The
expected numbers are recomputed here from the files the run wrote and the log itself.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.io.health_csv import read_health_csv
from vgnav.io.tum import read_tum

DATA = Path(os.environ.get("VGNAV_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
ULG_ESC = DATA / "px4" / "esc_status_log.ulg"


def _need(p: Path) -> None:
    if not p.exists():
        pytest.skip(f"shared test data not available: {p}")
    pytest.importorskip("pyulog", reason="pip install 'vgnav[logs]'")


@pytest.fixture(scope="module")
def esc():
    _need(ULG_ESC)
    from vgnav.loaders import load_log

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_log(ULG_ESC, emit_warnings=False)


@pytest.fixture(scope="module")
def esc_run(esc, tmp_path_factory):
    out = tmp_path_factory.mktemp("escrun") / "res"
    import contextlib
    import io

    buf = io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(buf):
        warnings.simplefilter("ignore")
        assert main(["run", str(ULG_ESC), "--mode", "filter", "--out", str(out), "--deny", "15:25"]) == 0
    return out, buf.getvalue()


def _gnss_ref(flight):
    """fix0 as (t [s since the first IMU sample], ENU positions)."""
    t = (flight.fix.stamps_ns - flight.imu.stamps_ns[0]) / 1e9
    return t, np.asarray(flight.fix.position, float)


def test_autopilot_track_is_written_and_is_ekf2s_estimate(esc, esc_run):
    out, table = esc_run
    ap = read_tum(out / "autopilot.tum")
    assert len(ap) == len(esc.autopilot) > 100
    np.testing.assert_allclose(ap.t, esc.autopilot.t, atol=1e-9)
    np.testing.assert_allclose(ap.p, esc.autopilot.p, atol=1e-8)
    assert not (out / "autopilot_health.csv").exists()  # a reference track: no health
    row = next(line for line in table.splitlines() if line.startswith("autopilot"))
    assert "reference track" in row and "vehicle_local_position" in row


def test_autopilot_is_scored_against_the_gnss_track(esc, esc_run):
    out, table = esc_run
    m = json.loads((out / "metrics.json").read_text())
    assert m["reference"] == "gnss_track" and "GNSS fixes" in table
    a = m["autopilot"]
    assert a["reference_track"] is True and a["online"] is None
    # independent: the GNSS fixes interpolated at the autopilot's stamps (within the fixes' span,
    # gaps over 1 s excluded as the evaluation does)
    tf, pf = _gnss_ref(esc.flight)
    ap = read_tum(out / "autopilot.tum")
    t = ap.t - esc.flight.imu.stamps_ns[0] / 1e9
    inside = (t >= tf[0]) & (t <= tf[-1])
    k = np.clip(np.searchsorted(tf, t[inside]), 1, tf.size - 1)
    ok = (tf[k] - tf[k - 1]) <= 1.0
    g = np.column_stack([np.interp(t[inside], tf, pf[:, i]) for i in range(3)])
    e = np.linalg.norm(ap.p[inside] - g, axis=1)[ok]
    assert a["final"]["position_error_m"]["rmse"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-3)
    # EKF2 fused these fixes: horizontally it sits on them (eph 0.45 m)
    assert a["final"]["position_error_m"]["per_axis_rmse"][0] < 1.0
    assert a["final"]["position_error_m"]["per_axis_rmse"][1] < 1.0


def test_denial_on_a_real_log_scores_every_mode_and_the_autopilot(esc, esc_run):
    out, table = esc_run
    m = json.loads((out / "metrics.json").read_text())
    tf, pf = _gnss_ref(esc.flight)
    sel = (tf >= 15) & (tf < 25)
    assert m["denial"]["withheld_fixes"] == int(sel.sum()) > 30
    for name in ("filter", "autopilot"):
        d = m[name]["denied"]["final"]["all"]
        est = read_tum(out / f"{name}.tum")
        te = est.t - esc.flight.imu.stamps_ns[0] / 1e9
        p = np.column_stack([np.interp(tf[sel], te, est.p[:, i]) for i in range(3)])
        e = np.linalg.norm(p - pf[sel], axis=1)
        assert d["n"] == int(sel.sum())
        assert d["rmse"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-6)
    assert m["autopilot"]["denied"]["final"]["all"]["rmse_horizontal"] < 1.0  # it had GNSS
    assert "NOT denied" in table


def test_slow_imu_is_a_health_flag_on_every_state(esc_run):
    out, _ = esc_run
    for name in ("filter", "filter_online"):
        _, flags, _ = read_health_csv(out / f"{name}_health.csv")
        assert flags and all("fault_imu_rate_low" in f for f in flags)
    m = json.loads((out / "metrics.json").read_text())
    kinds = [f["kind"] for f in m["filter"]["health"]["faults"]]
    assert "imu_rate_low" in kinds


def test_a_200hz_flight_has_no_slow_imu_flag(tmp_path, capsys):
    from vgnav.io.flight_writer import write_flight
    from vgnav.sim import FixParams, Scenario, SimConfig, simulate

    fl = simulate(SimConfig(scenario=Scenario.SURVEY, seed=3, duration=20.0, fix=FixParams(rate_hz=1.0)))
    d = write_flight(fl, tmp_path / "f")
    assert main(["run", str(d), "--mode", "filter", "--out", str(tmp_path / "r")]) == 0
    _, flags, _ = read_health_csv(tmp_path / "r" / "filter_health.csv")
    assert not any("fault_imu_rate_low" in f for f in flags)
    assert not (tmp_path / "r" / "autopilot.tum").exists()


def test_the_short_hop_log_runs_every_mode_from_its_first_fixes(tmp_path, capsys):
    """sample_log_small.ulg: 6.5 s, a 1.2 m hop, no course and shorter than the 20 s after which
    the course start gives up waiting. It used to be refused ("could not initialise"); its
    magnetometer now gives the start's heading at the first fixes (and a flight without one
    would start there at the stream's end). Every mode's track starts within 0.5 s of the
    first fix inside the IMU span and stays within a few metres of the GNSS track; the WMM
    date is the log's UTC (no 1970 warning)."""
    small = DATA / "px4" / "sample_log_small.ulg"
    _need(small)
    from vgnav.loaders import load_log

    out = tmp_path / "r"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["run", str(small), "--mode", "all", "--out", str(out)]) == 0
    capsys.readouterr()
    assert not [w for w in caught if "World Magnetic Model" in str(w.message)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fl = load_log(small, emit_warnings=False).flight
    t_fix, p_fix = _gnss_ref(fl)
    t_imu_end = (fl.imu.stamps_ns[-1] - fl.imu.stamps_ns[0]) / 1e9
    first = t_fix[(t_fix >= 0.0) & (t_fix <= t_imu_end)][0]
    boot0 = fl.imu.stamps_ns[0] / 1e9
    for name in ("batch", "isam2", "fixed-lag", "filter", "isam2_online", "filter_online"):
        tr = read_tum(out / f"{name}.tum")
        t = np.asarray(tr.t, float) - boot0
        assert t[0] - first < 0.5, name
        ref = np.column_stack([np.interp(t, t_fix, p_fix[:, k]) for k in range(3)])
        assert np.sqrt(np.mean(np.sum((np.asarray(tr.p) - ref) ** 2, axis=1))) < 3.0, name
