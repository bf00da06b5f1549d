"""IMU noise scale (robust-core issue, "Real IMUs"; ``--imu-noise auto|fixed``): the scale
measured from the flight's own samples matches a known inflation of the simulated noise, is
~1 when sensor.yaml is right, is causal for online modes, and brings batch's NEES closer to 3."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.factors import ImuModelConfig
from vgnav.estimation.imu_noise import ImuNoiseConfig, ImuNoiseMode, estimate_imu_noise, scale_at
from vgnav.estimation.stream import flight_stream, groundtruth_trajectory
from vgnav.flight import ImuNoise, ns_to_s
from vgnav.io.flight_writer import write_flight
from vgnav.sim import FixParams, Scenario, SimConfig, simulate

NOMINAL = ImuNoise()
AUTO = ImuNoiseConfig(mode=ImuNoiseMode.AUTO)


def _flight(k: float, seed: int = 1, **kw):
    """A flight whose true white noise is ``k`` x NOMINAL, with NOMINAL in its sensor.yaml."""
    true = replace(NOMINAL, gyro_noise_density=k * NOMINAL.gyro_noise_density,
                   accel_noise_density=k * NOMINAL.accel_noise_density)
    fl = simulate(SimConfig(Scenario.SURVEY, seed=seed, duration=30.0, imu_noise=true, **kw))
    return replace(fl, imu=replace(fl.imu, noise=NOMINAL))


def _estimate(fl, cfg=AUTO):
    return estimate_imu_noise(ns_to_s(fl.imu.stamps_ns, fl.t0_ns), fl.imu.gyro, fl.imu.accel, fl.imu.noise, cfg)


@pytest.mark.parametrize("k", [4.0, 1.0])
def test_scale_matches_the_simulated_inflation(k):
    e = _estimate(_flight(k))
    for raw, applied in ((e.raw_gyro, e.scale_gyro), (e.raw_accel, e.scale_accel)):
        assert k / 1.5 <= raw <= k * 1.5
        assert applied == pytest.approx(max(raw, 1.0))
    if k == 1.0:
        assert 0.85 <= e.raw_gyro <= 1.15 and 0.85 <= e.raw_accel <= 1.15
    assert e.blocks >= 25


def test_fixed_keeps_the_file_values():
    e = _estimate(_flight(4.0), ImuNoiseConfig(mode=ImuNoiseMode.FIXED))
    assert (e.scale_gyro, e.scale_accel) == (1.0, 1.0) and e.schedule == ((-np.inf, 1.0, 1.0),)


def test_online_schedule_uses_only_past_samples():
    """The scale in force at T equals the estimate from the samples up to T alone."""
    fl = _flight(4.0)
    t = ns_to_s(fl.imu.stamps_ns, fl.t0_ns)
    e = _estimate(fl)
    assert scale_at(e.schedule, 0.5)[1:] == (1.0, 1.0)  # before the first block ends: the file's values
    for T in (3.0, 12.0, 25.0):
        m = t < T
        past = estimate_imu_noise(t[m], fl.imu.gyro[m], fl.imu.accel[m], fl.imu.noise, AUTO)
        _, g, a = scale_at(e.schedule, T)
        assert g == pytest.approx(past.scale_gyro, rel=AUTO.schedule_step + 1e-9)
        assert a == pytest.approx(past.scale_accel, rel=AUTO.schedule_step + 1e-9)


def _nees(traj, gt) -> float:
    e = traj.p - gt.interpolate(traj.t).p
    return float(np.mean([x @ np.linalg.solve(c, x) for x, c in zip(e, traj.cov_p)]))


def test_auto_brings_batch_nees_closer_to_3():
    """Precise fixes (5 cm, 1 Hz, no delay) make the IMU noise between them matter."""
    fl = _flight(4.0, fix=FixParams(rate_hz=1.0, delay_s=0.0, sigma_h=0.05, sigma_v=0.05),
                 accel_turn_on_sigma=0.005, gyro_turn_on_sigma=2e-4)
    gt = groundtruth_trajectory(fl)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stream = flight_stream(fl)
        out = {}
        for mode in (ImuNoiseMode.FIXED, ImuNoiseMode.AUTO):
            cfg = EstimatorConfig(mode=EstimatorMode.BATCH, imu=ImuModelConfig(noise=NOMINAL),
                                  imu_noise=ImuNoiseConfig(mode=mode))
            out[mode] = run_estimator(stream, cfg)
    auto, fixed = out[ImuNoiseMode.AUTO], out[ImuNoiseMode.FIXED]
    assert 4.0 / 1.5 <= auto.imu_noise.scale_accel <= 6.0 and fixed.imu_noise.scale_accel == 1.0
    assert abs(_nees(auto.final, gt) - 3.0) < abs(_nees(fixed.final, gt) - 3.0)


def test_cli_reports_the_scale_in_metrics(tmp_path):
    d = write_flight(_flight(4.0), tmp_path / "f")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", str(d), "--mode", "filter", "--out", str(tmp_path / "a")]) == 0
        assert main(["run", str(d), "--mode", "filter", "--imu-noise", "fixed", "--out", str(tmp_path / "b")]) == 0
    auto = json.loads((tmp_path / "a" / "metrics.json").read_text())["filter"]["imu_noise"]
    fixed = json.loads((tmp_path / "b" / "metrics.json").read_text())["filter"]["imu_noise"]
    assert auto["mode"] == "auto" and 4.0 / 1.5 <= auto["scale_gyro"] <= 6.0 and auto["source"]
    assert len(auto["schedule"]) >= 2 and auto["schedule"][0][0] is None  # -inf: the file's values first
    assert fixed["mode"] == "fixed" and fixed["scale_gyro"] == 1.0 and fixed["scale_accel"] == 1.0
