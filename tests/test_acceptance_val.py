"""Acceptance (slow): the simulated AFRC landing with landmark poses in vgnav's smoother.

Measured (seed 1, the paper's 4096x2160 camera at 2 Hz, GNSS until 25 s; `vgnav afrc-landing
--out DIR`): iSAM2 smoothed mean |error| while landmark poses are accepted E 0.31 / N 0.15 /
U 0.06 m; final 10 s before touchdown, no landmarks in view: max 2.65 m; the paper-faithful
VAL EKF on the same flight and front-end drifts there (max 13 m). The bounds are
the issue's (1 m per axis, 5 m).
"""

import numpy as np
import pytest

from vgnav.estimation.config import EstimatorMode
from vgnav.experiments.afrc import AfrcConfig, run_afrc_landing

pytestmark = pytest.mark.slow


def test_afrc_landing_smoother_with_landmark_poses(tmp_path):
    cfg = AfrcConfig(modes=(EstimatorMode.ISAM2,), val_ekf=True, rerun=False, plots=False)
    assert cfg.resolution == (4096, 2160)
    rep = run_afrc_landing(cfg, tmp_path)
    err = rep.metrics["errors"]
    fin = err["isam2-final"]
    assert fin["with"]["n"] > 500
    assert max(fin["with"]["mean_abs"]) < 1.0, fin["with"]    # the 1 m per axis
    assert fin["final10"]["norm_max"] < 5.0, fin["final10"]   # the bound for the last 10 s
    # The paper's EKF (same front-end, same flight) drifts away once the landmarks leave the view.
    assert err["val-ekf"]["final10"]["norm_max"] > 3 * fin["final10"]["norm_max"], err["val-ekf"]["final10"]
    # Independent recomputation of one table entry from the returned trajectories.
    tr, gt = rep.trajectories["isam2-final"], rep.groundtruth
    t10 = (tr.t >= 148.5) & (tr.t <= 158.5)
    e = np.linalg.norm(tr.p[t10] - gt.interpolate(tr.t[t10]).p, axis=1)
    assert e.max() == pytest.approx(fin["final10"]["norm_max"], rel=1e-9)
    assert (tmp_path / "tables.txt").read_text().count("Table") >= 3


def test_afrc_night_landing_with_the_light_detector(tmp_path):
    """Night: all 20 landmarks are lights, found by the bright-blob detector.

    Measured (seed 1, 1024x540 @ 5 Hz: the lights are resolved at that size): iSAM2 smoothed
    mean |error| while poses are accepted 0.03 / 0.02 / 0.02 m, final 10 s max 0.70 m.
    """
    cfg = AfrcConfig(night=True, resolution=(1024, 540), camera_rate=5.0, modes=(EstimatorMode.ISAM2,),
                     val_ekf=False, rerun=False, plots=False)
    rep = run_afrc_landing(cfg, tmp_path)
    fin = rep.metrics["errors"]["isam2-final"]
    assert fin["with"]["n"] > 300
    assert max(fin["with"]["mean_abs"]) < 1.0, fin["with"]     # the 1 m per axis
    assert fin["final10"]["norm_max"] < 5.0, fin["final10"]
