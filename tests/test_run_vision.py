"""`vgnav run` on flights with cameras: the landmark front-end and the val-ekf baseline through the CLI."""

import numpy as np
import pytest

from vgnav.cli.main import main
from vgnav.errors import VgnavError
from vgnav.io.flight_reader import read_flight
from vgnav.io.tum import read_tum
from vgnav.pipelines.flight_vision import VisionMode, resolve_vision


@pytest.fixture(scope="module")
def landing_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("vision") / "landing"
    # The approach to 135 s at 1 Hz (cheap). At 2048 px the cones are resolved from ~310 m
    # (t > ~40 s; at 1024 px only from ~110 m, after the heading has drifted by ~15 deg).
    assert main(["simulate", "landing", "--out", str(out), "--duration", "135", "--camera-rate", "1",
                 "--resolution", "2048x1080", "--seed", "5"]) == 0
    return out


def test_resolve_vision(landing_dir, tmp_path):
    fl = read_flight(landing_dir)
    assert resolve_vision(fl, VisionMode.AUTO) is VisionMode.LANDMARKS
    with pytest.raises(VgnavError, match="satellite map"):
        resolve_vision(fl, VisionMode.SATLOC)
    nocam = tmp_path / "nocam"
    assert main(["simulate", "landing", "--out", str(nocam), "--duration", "5", "--no-camera"]) == 0
    fl2 = read_flight(nocam)
    assert resolve_vision(fl2, VisionMode.AUTO) is VisionMode.NONE
    with pytest.raises(VgnavError, match="camera frames"):
        resolve_vision(fl2, VisionMode.LANDMARKS)


def test_run_val_ekf_and_filter_with_landmarks(landing_dir, tmp_path, capsys):
    out, out_val = tmp_path / "res", tmp_path / "res-val"  # a run replaces an older run's files in its DIR
    assert main(["run", str(landing_dir), "--mode", "val-ekf", "--out", str(out_val), "--fix-until", "25"]) == 0
    assert main(["run", str(landing_dir), "--mode", "filter", "--out", str(out), "--fix-until", "25"]) == 0
    table = capsys.readouterr().out
    assert "filter" in table
    fl = read_flight(landing_dir)
    gt_t = (fl.groundtruth.stamps_ns - fl.t0_ns) / 1e9
    val = read_tum(out_val / "val-ekf.tum")  # the paper's EKF: written, finite (its accuracy is the experiment's)
    assert len(val) > 100 and np.all(np.isfinite(val.p))
    for name in ("filter_online",):
        est = read_tum(out / f"{name}.tum")
        t = est.t - fl.t0_ns / 1e9
        late = (t > 100.0) & (t < 130.0)  # close to the pad, landmarks in view: landmark poses dominate
        assert late.sum() > 10
        p_gt = np.column_stack([np.interp(t[late], gt_t, fl.groundtruth.p[:, a]) for a in range(3)])
        err = np.linalg.norm(est.p[late] - p_gt, axis=1)
        # without landmarks (IMU + baro only after 25 s) the filter is off by hundreds of metres here
        assert np.median(err) < 3.0, (name, np.median(err))


def test_run_rejects_missing_vision_input(landing_dir, tmp_path):
    assert main(["run", str(landing_dir), "--mode", "satloc-kf", "--out", str(tmp_path / "x")]) == 2
