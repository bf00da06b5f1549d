"""A noise-free simulated IMU, integrated back, reproduces the ground truth.

Two independent integrations: gtsam's PreintegratedImuMeasurements (zero-order
hold between samples, so its error is first order in the sample period) and a
hand-written RK4 (samples k, k+1, k+2 as begin/middle/end of a 2*dt step).
Also checks the flight's ground truth against finite differences of itself.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgnav.flight import ns_to_s
from vgnav.sim import Scenario, SimConfig, simulate

G_W = np.array([0.0, 0.0, -9.80665])
WINDOW_S = 60.0


@pytest.fixture(scope="module", params=[Scenario.LANDING, Scenario.SURVEY], ids=lambda s: s.value)
def flight(request):
    duration = None if request.param is Scenario.LANDING else 70.0
    return simulate(SimConfig(request.param, seed=5, duration=duration, noise_free=True))


def _gtsam_predict(flight, i0: int, n: int):
    imu, gt = flight.imu, flight.groundtruth
    params = gtsam.PreintegrationParams.MakeSharedU(9.80665)  # z up (ENU)
    params.setAccelerometerCovariance(np.eye(3) * 1e-6)
    params.setGyroscopeCovariance(np.eye(3) * 1e-8)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    t = ns_to_s(imu.stamps_ns, imu.stamps_ns[0])
    for k in range(i0, i0 + n):
        pim.integrateMeasurement(imu.accel[k], imu.gyro[k], t[k + 1] - t[k])
    w, x, y, z = gt.q_wxyz[i0]
    start = gtsam.NavState(gtsam.Rot3.Quaternion(w, x, y, z), gt.p[i0], gt.v[i0])
    return pim.predict(start, gtsam.imuBias.ConstantBias())


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _quat_to_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _rk4_integrate(flight, i0: int, n: int):
    """RK4 on (q_wxyz, v, p) with q' = q (0, w)/2, v' = R f + g, p' = v."""
    imu, gt = flight.imu, flight.groundtruth
    t = ns_to_s(imu.stamps_ns, imu.stamps_ns[0])
    q, v, p = gt.q_wxyz[i0].copy(), gt.v[i0].copy(), gt.p[i0].copy()

    def rates(q, w, f):
        return 0.5 * _quat_mul(q, np.array([0.0, *w])), _quat_to_matrix(q) @ f + G_W

    assert n % 2 == 0
    for k in range(i0, i0 + n, 2):
        h = t[k + 2] - t[k]
        w0, w1, w2 = imu.gyro[k], imu.gyro[k + 1], imu.gyro[k + 2]
        f0, f1, f2 = imu.accel[k], imu.accel[k + 1], imu.accel[k + 2]
        dq1, dv1 = rates(q, w0, f0)
        dp1 = v
        dq2, dv2 = rates(q + 0.5 * h * dq1, w1, f1)
        dp2 = v + 0.5 * h * dv1
        dq3, dv3 = rates(q + 0.5 * h * dq2, w1, f1)
        dp3 = v + 0.5 * h * dv2
        dq4, dv4 = rates(q + h * dq3, w2, f2)
        dp4 = v + h * dv3
        q = q + h / 6 * (dq1 + 2 * dq2 + 2 * dq3 + dq4)
        q /= np.linalg.norm(q)
        p = p + h / 6 * (dp1 + 2 * dp2 + 2 * dp3 + dp4)
        v = v + h / 6 * (dv1 + 2 * dv2 + 2 * dv3 + dv4)
    return q, v, p


def _windows(flight):
    """Start indices of 60 s windows: the start, and (landing) the last 60 s with the landing."""
    n = int(round(WINDOW_S * flight.imu.rate_hz))
    starts = [0]
    if flight.imu.stamps_ns.size > 2 * n:
        starts.append(flight.imu.stamps_ns.size - 1 - n)
    return n, starts


def test_gtsam_preintegration_reproduces_groundtruth(flight):
    n, starts = _windows(flight)
    gt = flight.groundtruth
    for i0 in starts:
        nav = _gtsam_predict(flight, i0, n)
        err = np.linalg.norm(nav.position() - gt.p[i0 + n])
        print(f"\n{flight.name} gtsam 60 s from t={i0 / flight.imu.rate_hz:.0f} s: "
              f"|dp| = {err * 1e3:.2f} mm, |dv| = "
              f"{np.linalg.norm(nav.velocity() - gt.v[i0 + n]) * 1e3:.3f} mm/s")
        assert err < 1.0
        assert err < 0.1  # far below the 1 m requirement


def test_gtsam_error_is_only_discretisation(flight):
    """Doubling the IMU rate halves gtsam's error: it is the zero-order hold, not the data."""
    cfg = dict(scenario=Scenario(flight.extra["simulator"]["scenario"]), seed=5, noise_free=True,
               duration=flight.extra["simulator"]["duration_s"])
    fast = simulate(SimConfig(**cfg, imu_rate_hz=400.0))
    n = int(round(WINDOW_S * flight.imu.rate_hz))
    err_200 = np.linalg.norm(_gtsam_predict(flight, 0, n).position() - flight.groundtruth.p[n])
    err_400 = np.linalg.norm(_gtsam_predict(fast, 0, 2 * n).position() - fast.groundtruth.p[2 * n])
    np.testing.assert_allclose(fast.groundtruth.p[2 * n], flight.groundtruth.p[n], atol=1e-9)
    assert 1.8 < err_200 / err_400 < 2.2


def test_rk4_reproduces_groundtruth(flight):
    n, starts = _windows(flight)
    gt = flight.groundtruth
    for i0 in starts:
        q, v, p = _rk4_integrate(flight, i0, n)
        err = np.linalg.norm(p - gt.p[i0 + n])
        rot_err = (Rotation.from_quat(q[[1, 2, 3, 0]]).inv()
                   * Rotation.from_quat(gt.q_wxyz[i0 + n][[1, 2, 3, 0]])).magnitude()
        print(f"\n{flight.name} RK4 60 s from t={i0 / flight.imu.rate_hz:.0f} s: "
              f"|dp| = {err * 1e3:.2e} mm, |dv| = {np.linalg.norm(v - gt.v[i0 + n]):.1e} m/s, "
              f"rot {rot_err:.1e} rad")
        assert err < 1e-4
        assert np.linalg.norm(v - gt.v[i0 + n]) < 1e-5
        assert rot_err < 1e-6


def test_groundtruth_is_self_consistent(flight):
    """GT velocity = d(GT position)/dt; body z along the specific force; IMU = finite diffs."""
    gt, imu = flight.groundtruth, flight.imu
    np.testing.assert_array_equal(gt.stamps_ns, imu.stamps_ns)
    dt = 1.0 / imu.rate_hz
    v_fd = (gt.p[2:] - gt.p[:-2]) / (2 * dt)
    np.testing.assert_allclose(gt.v[1:-1], v_fd, atol=1e-4)
    a_fd = (gt.p[2:] - 2 * gt.p[1:-1] + gt.p[:-2]) / dt ** 2
    R = Rotation.from_quat(gt.q_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    f_W = a_fd - G_W
    z = R[1:-1, :, 2]
    cos = np.einsum("ij,ij->i", z, f_W) / np.linalg.norm(f_W, axis=1)
    assert np.arccos(np.clip(cos, -1, 1)).max() < 1e-4
    # Accelerometer (noise-free) = R^T (a - g) from finite differences of GT positions.
    np.testing.assert_allclose(imu.accel[1:-1], np.einsum("nji,nj->ni", R[1:-1], f_W), atol=1e-3)
    # Gyro (noise-free): the mean of two samples equals the GT rotation increment / dt.
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", R[:-1], R[1:])).as_rotvec() / dt
    np.testing.assert_allclose(0.5 * (imu.gyro[:-1] + imu.gyro[1:]), rel, atol=1e-5)
    np.testing.assert_array_equal(gt.b_a, 0.0)
    np.testing.assert_array_equal(gt.b_w, 0.0)


def test_at_rest_the_accelerometer_reads_plus_g():
    flight = simulate(SimConfig(Scenario.LANDING, noise_free=True))
    for k in (0, -1):  # hovering at the start, resting on the pad at the end
        np.testing.assert_allclose(flight.imu.accel[k], [0.0, 0.0, 9.80665], atol=1e-9)
        np.testing.assert_allclose(flight.imu.gyro[k], 0.0, atol=1e-8)
        np.testing.assert_allclose(flight.groundtruth.v[k], 0.0, atol=1e-9)
