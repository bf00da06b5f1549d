"""The simulated compass for the SatLoc KF baseline's INS: statistics against the truth it is made from."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.errors import VgnavError
from vgnav.experiments.heading_aid import CompassConfig, compass_fixes
from vgnav.trajectory import Trajectory


def _truth(n=2001):
    t = np.linspace(0.0, 2000.0, n)
    yaw = 0.002 * t + 0.3 * np.sin(0.01 * t)                  # turning, rad
    r = Rotation.from_euler("ZYX", np.column_stack([yaw, 0.02 * np.sin(0.05 * t), 0.03 * np.cos(0.03 * t)]))
    q = r.as_quat()                                            # xyzw
    p = np.column_stack([10.0 * t, np.sin(t), np.full(n, 120.0)])
    return Trajectory(t=t, p=p, q_wxyz=np.column_stack([q[:, 3], q[:, :3]])), yaw


def test_compass_error_is_a_constant_bias_plus_white_noise():
    gt, _ = _truth()
    cfg = CompassConfig(rate_hz=1.0, sigma_deg=1.5, bias_sigma_deg=2.0)
    fixes = compass_fixes(gt, 0.0, 2000.0, cfg, np.random.default_rng(4))
    assert len(fixes) == 2000 and fixes[0].t == 0.0 and fixes[1].t == 1.0
    g = gt.interpolate(np.array([f.t for f in fixes]))
    R = Rotation.from_quat(np.column_stack([g.q_wxyz[:, 1:], g.q_wxyz[:, :1]])).as_matrix()
    err = np.degrees(np.array([np.angle(np.exp(1j * (f.yaw - math.atan2(Rk[1, 0], Rk[0, 0]))))
                               for f, Rk in zip(fixes, R)]))
    # One bias for the flight (the same generator gives it first), then white noise of sigma_deg.
    bias = np.random.default_rng(4).normal(0.0, 2.0)
    assert np.mean(err) == pytest.approx(bias, abs=4 * 1.5 / math.sqrt(2000))
    assert np.std(err) == pytest.approx(1.5, rel=0.06)
    assert abs(np.corrcoef(err[:-1], err[1:])[0, 1]) < 0.1
    # Stated sigma: the total of noise and bias; a heading measures nothing else.
    f = fixes[10]
    assert f.sigma == pytest.approx(math.radians(2.5), rel=1e-9)
    assert f.robust


def test_compass_window_and_bad_config():
    gt, _ = _truth(101)                                      # truth spans 0..2000 s every 20 s
    assert compass_fixes(gt, 3000.0, 4000.0, CompassConfig(), np.random.default_rng(0)) == ()
    fx = compass_fixes(gt, -50.0, 10.5, CompassConfig(rate_hz=2.0), np.random.default_rng(0))
    assert [f.t for f in fx] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 7.5,
                                 8.0, 8.5, 9.0, 9.5, 10.0]
    for bad in (dict(rate_hz=0.0), dict(sigma_deg=-1.0), dict(bias_sigma_deg=float("nan"))):
        with pytest.raises(VgnavError):
            CompassConfig(**bad)
