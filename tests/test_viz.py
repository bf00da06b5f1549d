"""PNG plots and Rerun frame overlays: files are written and hold what was drawn/logged."""

import cv2
import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from vgnav.trajectory import Trajectory
from vgnav.viz import plots
from vgnav.viz.rerun_frames import log_landmark_overlay, log_satloc_match
from vgnav.viz.rerun_log import close_recording, log_series, log_trajectories, open_recording


@pytest.fixture()
def trajs():
    t = np.linspace(0, 10, 51)
    p = np.column_stack([t, 2 * t, np.ones_like(t)])
    q = np.tile([1.0, 0, 0, 0], (t.size, 1))
    gt = Trajectory(t=t, p=p, q_wxyz=q)
    est = Trajectory(t=t, p=p + 0.3, q_wxyz=q, cov_p=np.tile(np.eye(3) * 0.04, (t.size, 1, 1)))
    return gt, est


def _nonblank_png(path):
    img = cv2.imread(str(path))
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 5  # something was drawn


def test_plots_write_pngs(tmp_path, trajs):
    gt, est = trajs
    _nonblank_png(plots.plot_detections(tmp_path / "det.png", gt.t, {"detected": np.arange(51) % 7}))
    _nonblank_png(plots.plot_position_magnitude(tmp_path / "mag.png", gt, {"est": est}))
    _nonblank_png(plots.plot_error_bounds(tmp_path / "err.png", gt, est, name="est", shade=[(8, 10)]))
    _nonblank_png(plots.plot_trajectories_en(tmp_path / "en.png", gt, {"est": est}, points={"lm": gt.p[:3]}))
    _nonblank_png(plots.plot_series(tmp_path / "s.png", {"a": (gt.t, gt.t)}, ylabel="y", title="t"))
    assert not list(tmp_path.glob(".*.tmp"))


def test_rerun_overlays_and_bounds(tmp_path, trajs):
    gt, est = trajs
    rr.set_strict_mode(True)
    path = tmp_path / "x.rrd"
    rec = open_recording(path)
    log_trajectories(rec, gt, {"filter": (est, est)}, sigmas=(2.0, 3.0))
    img = np.random.default_rng(0).integers(0, 255, (540, 1024), dtype=np.uint8)
    log_landmark_overlay(rec, 1.0, img, [[10, 10], [20, 30]], [[11, 10]], [[10, 10]], [[11, 10]], max_width=512)
    log_satloc_match(rec, 1.0, img[:200, :300], img[:150, :150], [[5, 5]], [[7, 7]])
    log_series(rec, "confidence/layer1", gt.t, np.full(gt.t.size, 0.5), name="layer 1")
    close_recording(rec)
    summary = str(RrdReader(path).store().summary())
    for entity in ("/camera/image", "/camera/predicted", "/camera/matched", "/satloc/pair", "/satloc/inliers",
                   "/bounds/filter/east/plus2sigma", "/bounds/filter/up/minus3sigma", "/confidence/layer1"):
        assert entity in summary, entity
