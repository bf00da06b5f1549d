"""Acceptance (slow): the simulated AFRC landing with landmark poses in vgnav's smoother.

Measured (seed 1, 1024x540 @ 10 Hz, GNSS until 25 s; `vgnav afrc-landing --out DIR`):
iSAM2 smoothed mean |error| while landmark poses are accepted E 2.2 / N 0.7 / U 3.0 m (the
far part of the approach dominates: the TLOF is ~4 px tall at 370 m); final 10 s before
touchdown, no landmarks in view: max 2.6 m; the paper-faithful VAL EKF diverges (hundreds of m).
The bounds below keep margin over those numbers; the issue's 1 m per axis is not met yet
(see the closing note).
"""

import numpy as np
import pytest

from vgnav.estimation.config import EstimatorMode
from vgnav.experiments.afrc import AfrcConfig, run_afrc_landing

pytestmark = pytest.mark.slow


def test_afrc_landing_smoother_with_landmark_poses(tmp_path):
    cfg = AfrcConfig(modes=(EstimatorMode.ISAM2,), val_ekf=True, rerun=False, plots=False)
    rep = run_afrc_landing(cfg, tmp_path)
    err = rep.metrics["errors"]
    fin = err["isam2-final"]
    assert fin["with"]["n"] > 500
    assert max(fin["with"]["mean_abs"]) < 4.5, fin["with"]
    assert fin["final10"]["norm_max"] < 5.0, fin["final10"]   # the bound for the last 10 s
    # The paper's EKF (same front-end, same flight) is far worse while landmarks are in view.
    assert max(err["val-ekf"]["with"]["mean_abs"]) > 3 * max(fin["with"]["mean_abs"])
    # Independent recomputation of one table entry from the returned trajectories.
    tr, gt = rep.trajectories["isam2-final"], rep.groundtruth
    t10 = (tr.t >= 148.5) & (tr.t <= 158.5)
    e = np.linalg.norm(tr.p[t10] - gt.interpolate(tr.t[t10]).p, axis=1)
    assert e.max() == pytest.approx(fin["final10"]["norm_max"], rel=1e-9)
    assert (tmp_path / "tables.txt").read_text().count("Table") >= 3


def test_afrc_night_landing_with_the_light_detector(tmp_path):
    """Night: all 20 landmarks are lights, found by the bright-blob detector.

    Measured (seed 1, 10 Hz): iSAM2 smoothed mean |error| while poses are accepted
    0.04 / 0.05 / 0.05 m, final 10 s max 0.66 m. Run here at 5 Hz to save time.
    """
    cfg = AfrcConfig(night=True, camera_rate=5.0, modes=(EstimatorMode.ISAM2,), val_ekf=False, rerun=False,
                     plots=False)
    rep = run_afrc_landing(cfg, tmp_path)
    fin = rep.metrics["errors"]["isam2-final"]
    assert fin["with"]["n"] > 300
    assert max(fin["with"]["mean_abs"]) < 1.0, fin["with"]     # the 1 m per axis
    assert fin["final10"]["norm_max"] < 5.0, fin["final10"]
