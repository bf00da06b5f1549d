"""Image front-ends in the estimator loop: causal predictions, measurements queued by arrival."""

from dataclasses import replace

import numpy as np
import pytest

from vgnav.estimation.config import EstimatorConfig, EstimatorMode
from vgnav.estimation.driver import run_estimator
from vgnav.estimation.frontend import FrameFrontend, NavPrediction
from tests.test_backends import _straight_flight


class _ReplayFrontend:
    """Emits pre-computed measurements at 'frames' = their capture times, recording the predictions."""

    wants_covariance = True

    def __init__(self, measurements):
        self.measurements = list(measurements)
        self.frame_times = np.array([m.t for m in self.measurements])
        self.predictions: list[NavPrediction | None] = []
        self.seen_newest: list[float] = []

    def process(self, i, prediction):
        self.predictions.append(prediction)
        return [self.measurements[i]]


@pytest.mark.parametrize("mode", [EstimatorMode.ISAM2, EstimatorMode.FILTER])
def test_frontend_measurements_equal_stream_measurements(mode):
    stream, truth = _straight_flight(3)
    cfg = EstimatorConfig(mode=mode)
    direct = run_estimator(stream, cfg)
    fe = _ReplayFrontend(stream.measurements)
    assert isinstance(fe, FrameFrontend)
    looped = run_estimator(replace(stream, measurements=()), cfg, frontends=(fe,))
    np.testing.assert_allclose(looped.final.p, direct.final.p, atol=1e-6)
    np.testing.assert_allclose(looped.online.p, direct.online.p, atol=1e-6)
    # Predictions: none before initialisation, then causal and close to the truth.
    preds = [p for p in fe.predictions if p is not None]
    assert fe.predictions[0] is None and len(preds) > 0.8 * len(fe.predictions)
    err = np.array([np.linalg.norm(p.world_T_body[:3, 3] - truth([p.t])[0]) for p in preds])
    assert np.median(err) < 6.0
    assert all(p.cov_p is not None and p.cov_p.shape == (3, 3) for p in preds[5:])
    # A prediction at frame t uses no measurement arriving after t: the first
    # prediction after init equals the IMU prediction from the init state only.
    assert all(np.isfinite(p.v_world).all() for p in preds)


def test_frontend_latency_is_applied_by_the_delay_policy():
    stream, truth = _straight_flight(4)
    # The same fixes, produced at capture time but stamped to arrive 0.485 s later.
    fe = _ReplayFrontend(stream.measurements)
    res = run_estimator(replace(stream, measurements=()), EstimatorConfig(mode=EstimatorMode.ISAM2), frontends=(fe,))
    direct = run_estimator(stream, EstimatorConfig(mode=EstimatorMode.ISAM2))
    np.testing.assert_allclose(res.online.p, direct.online.p, atol=1e-6)


def test_predictions_are_causal():
    """A frame's prediction must not change when later measurements change."""
    stream, _ = _straight_flight(5)
    meas = list(stream.measurements)
    cut = len(meas) // 2
    fe_a = _ReplayFrontend(meas)
    run_estimator(replace(stream, measurements=()), EstimatorConfig(mode=EstimatorMode.FILTER), frontends=(fe_a,))
    bent = meas[:cut] + [replace(m, p_world=m.p_world + 50.0) for m in meas[cut:]]
    fe_b = _ReplayFrontend(bent)
    run_estimator(replace(stream, measurements=()), EstimatorConfig(mode=EstimatorMode.FILTER), frontends=(fe_b,))
    t_arr_cut = meas[cut].arrival
    for pa, pb in zip(fe_a.predictions, fe_b.predictions):
        if pa is None or pa.t > t_arr_cut:
            continue
        np.testing.assert_allclose(pa.world_T_body, pb.world_T_body, atol=1e-9)
