"""The issue's check through files: a ``vgnav simulate --noise-free`` flight dead-reckons onto its GT."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from vgnav.cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def _example():
    spec = importlib.util.spec_from_file_location("integrate_imu", ROOT / "examples" / "integrate_imu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_noise_free_flight_from_cli_integrates_back_within_1m(tmp_path):
    for scenario in ("survey", "landing"):
        out = tmp_path / scenario
        assert main(["simulate", scenario, "--out", str(out), "--noise-free", "--duration", "65", "--no-camera"]) == 0
        dp, dv = _example().dead_reckon_error(str(out), 60.0)
        # GTSAM's zero-order hold costs ~2 cm over 60 s at 200 Hz; 1 m is the bound.
        assert dp < 1.0 and dv < 0.01, (scenario, dp, dv)
