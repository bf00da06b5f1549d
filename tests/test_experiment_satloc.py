"""SatLoc survey experiment: a tiny end-to-end run whose tables, files and numbers are checked against
an independent recomputation from the returned trajectories and ground truth; the CLI wrapper; and (slow)
the acceptance run on a full-size flight."""

import argparse
import json

import numpy as np
import pytest
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from vgnav.cli.cmd_satloc_survey import config_from_args, register
from vgnav.errors import VgnavError
from vgnav.estimation.config import EstimatorMode
from vgnav.experiments.satloc_survey import Ablation, Estimator, SatlocSurveyConfig, run_satloc_survey
from vgnav.pipelines.satloc import LayerId

TINY = SatlocSurveyConfig(seeds=(1,), duration=30.0, gnss_until=10.0, camera_rate=5.0, resolution=(320, 240),
                          configs=(Ablation.FULL, Ablation.NO_LAYER1), workers=2)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("satloc_survey")
    return out, run_satloc_survey(TINY, out)


def _ref_metrics(traj, gt, t_from, threshold=25.0):
    """MLE, success and rate written out independently (np.interp per axis, explicit segment loop)."""
    sel = (traj.t >= t_from) & (traj.t <= gt.t[-1])
    t, p = traj.t[sel], traj.p[sel]
    g = np.column_stack([np.interp(t, gt.t, gt.p[:, k]) for k in range(3)])
    e = np.hypot(p[:, 0] - g[:, 0], p[:, 1] - g[:, 1])
    good = total = 0.0
    for i in range(len(t) - 1):
        seg = float(np.linalg.norm(g[i + 1] - g[i]))
        total += seg
        if e[i] < threshold and e[i + 1] < threshold:
            good += seg
    return float(np.sqrt(np.mean(e ** 2))), good / total, (len(t) - 1) / (t[-1] - t[0])


def test_tiny_survey_writes_every_output(tiny):
    out, rep = tiny
    names = {"tables.txt", "metrics.json", "trajectories_seed1.png", "layer_confidence_seed1.png",
             "horizontal_error_seed1.png", "ablation_error_seed1.png", "satloc_survey.rrd"}
    assert names <= {p.name for p in out.iterdir()}
    assert {p.name for p in rep.files} == names
    assert not list(out.glob(".*.tmp"))
    for p in rep.files:
        assert p.stat().st_size > 0
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(rep.metrics))
    assert (out / "tables.txt").read_text() == rep.tables
    summary = str(RrdReader(out / "satloc_survey.rrd").store().summary())
    for entity in ("/camera/image", "/satloc/pair", "/satloc/inliers", "/world/groundtruth/path",
                   "/world/fixed-lag/online", "/world/satloc-kf/covariance", "/bounds/fixed-lag/east/plus3sigma",
                   "/layers/confidence/layer1", "/layers/error/layer3", "/horizontal_error/satloc-kf/online"):
        assert entity in summary, entity


def test_tiny_survey_numbers_match_an_independent_recomputation(tiny):
    _out, rep = tiny
    gt = rep.groundtruth[1]
    rows = rep.metrics["seeds"]["1"]["rows"]
    assert len(rep.runs) == 4
    for run in rep.runs:
        m = rows[run.config.value][run.estimator.value]
        for kind, traj in (("online", run.online), ("final", run.final)):
            if traj is None:
                assert m[kind] is None
                continue
            mle, succ, rate = _ref_metrics(traj, gt, TINY.gnss_until)
            assert m[kind]["mle"] == pytest.approx(mle, rel=1e-6)
            assert m[kind]["success"] == pytest.approx(succ, abs=1e-9)
            assert m[kind]["rate_hz"] == pytest.approx(rate, rel=1e-9)
        for layer in LayerId:
            rs = [r for r in run.records if r.layer is layer]
            ok = [r for r in rs if r.ok]
            lm = m["layers"][layer.name.lower()]
            assert (lm["attempts"], lm["accepted"]) == (len(rs), len(ok))
            if ok:
                assert lm["mean_confidence"] == pytest.approx(np.mean([r.confidence for r in ok]))
        # The table row carries the same numbers.
        line = next(x for x in rep.tables.splitlines() if x.strip().startswith(run.config.label))
        key = "final" if run.final is not None else "online"
        assert f"{m[key]['mle']:.2f}" in line
    # The SatLoc KF outputs one estimate per frame.
    kf = rows["full"]["satloc-kf"]["online"]
    assert kf["rate_hz"] == pytest.approx(TINY.camera_rate, rel=0.02)


def test_tiny_survey_ablation_switches_and_layer1_at_this_resolution(tiny):
    _out, rep = tiny
    gt = rep.groundtruth[1]
    full = rep.run(1, Ablation.FULL, Estimator.VGNAV)
    no_l1 = rep.run(1, Ablation.NO_LAYER1, Estimator.VGNAV)
    assert not [r for r in no_l1.records if r.layer is LayerId.ABSOLUTE]
    assert not [r for r in rep.run(1, Ablation.NO_LAYER1, Estimator.SATLOC_KF).records
                if r.layer is LayerId.ABSOLUTE]
    fixes = [r for r in full.records if r.layer is LayerId.ABSOLUTE and r.ok]
    assert len(fixes) >= 10  # Layer 1 works at 320x240
    # Fix error against the true camera centre (independent of the module's helper).
    t = np.array([r.t for r in fixes])
    q = np.column_stack([np.interp(t, gt.t, gt.q_wxyz[:, k]) for k in range(4)])
    p = np.column_stack([np.interp(t, gt.t, gt.p[:, k]) for k in range(3)])
    from vgnav.vision.camera import nadir_body_T_cam

    cam = p + Rotation.from_quat(q[:, [1, 2, 3, 0]]).apply(nadir_body_T_cam()[:3, 3])
    err = np.linalg.norm(np.array([r.value for r in fixes]) - cam[:, :2], axis=1)
    lm = rep.metrics["seeds"]["1"]["rows"]["full"]["vgnav"]["layers"]["absolute"]
    assert lm["error_median"] == pytest.approx(float(np.median(err)), rel=1e-3)
    assert lm["error_median"] < 25.0
    assert full.views, "Layer 1 views kept for Rerun"


def test_bad_configuration_is_a_user_error(tmp_path):
    with pytest.raises(VgnavError, match="gnss_until"):
        run_satloc_survey(SatlocSurveyConfig(duration=20.0, gnss_until=20.0), tmp_path / "x")
    with pytest.raises(VgnavError, match="seeds"):
        run_satloc_survey(SatlocSurveyConfig(seeds=()), tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_cli_options_map_onto_the_config():
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["satloc-survey", "--out", "d", "--seeds", "2", "3", "--duration", "90",
                              "--no-ablation", "--no-rerun", "--mode", "isam2", "--resolution", "320x240"])
    cfg = config_from_args(args)
    assert cfg.seeds == (2, 3) and cfg.duration == 90.0 and cfg.rows == (Ablation.FULL,)
    assert cfg.mode is EstimatorMode.ISAM2 and not cfg.rerun and cfg.plots and cfg.resolution == (320, 240)
    with pytest.raises(VgnavError, match="resolution"):
        config_from_args(parser.parse_args(["satloc-survey", "--out", "d", "--resolution", "big"]))
    with pytest.raises(SystemExit):
        parser.parse_args(["satloc-survey", "--out", "d", "--mode", "ekf"])


@pytest.mark.slow
def test_acceptance_default_survey_seed1(tmp_path):
    """The default 180 s flight (640x480 @ 10 Hz), full pipeline, both estimators (the ablation rows
    are covered by the tiny test; the full ablation runs with ``vgnav satloc-survey``).

    Measured (fixed-lag, horizontal, t >= 20 s), seeds 1 / 2 / 3, with Layer 1's heading fed to the
    estimator (``layer1_heading``): vgnav final MLE 3.26 / 2.52 / 3.23 m, online 3.91 / 2.84 / 3.37 m,
    success 100 % each (online and final); SatLoc KF (its INS with the simulated compass)
    20.3 / 25.2 / 16.1 m, without the compass 241 / 213 / 77 m. Without the heading measurement
    seed 1 gave 5.65 m final, 7.02 m online. The final-MLE bound is the issue's target (5 m; ~50 %
    margin over seed 1, the worst of the three), and so is the KF ratio (at most half).
    """
    cfg = SatlocSurveyConfig(seeds=(1,), configs=(Ablation.FULL,), rerun=False, plots=False)
    rep = run_satloc_survey(cfg, tmp_path)
    rows = rep.metrics["seeds"]["1"]["rows"]
    v, kf = rows["full"]["vgnav"], rows["full"]["satloc-kf"]
    assert v["final"]["mle"] <= 5.0
    assert v["final"]["success"] == 1.0
    assert v["online"]["mle"] <= 6.0
    assert v["online"]["success"] >= 0.95
    assert v["online"]["mle"] <= 0.5 * kf["online"]["mle"]
    assert rep.metrics["config"]["kf_compass"] is not None     # the baseline's INS has its compass
    assert v["layers"]["absolute"]["accepted"] >= 50
