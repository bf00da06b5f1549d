"""Pure model functions of the VAL 9-state EKF: Euler conventions, prediction, Jacobians.

State ``x = [E N U vE vN vU roll pitch yaw]`` (world ENU, body FLU); see
:mod:`vgnav.estimation.val_ekf` for the filter and docs/val-ekf.md for the choices.
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

__all__ = ["EulerConvention", "euler_rate_matrix", "euler_to_matrix", "matrix_to_euler", "noise_jacobian",
           "predict_state", "transition_jacobian", "wrap_angle", "x0_from_pose"]

class EulerConvention(Enum):
    """Meaning of ``x[6:9] = (roll, pitch, yaw)``. Both are ZYX (yaw, then pitch, then roll, intrinsic).

    ``ZYX_ENU_FLU``: ``world_R_body = Rz(yaw) Ry(pitch) Rx(roll)`` with world ENU, body
    FLU: yaw 0 = east, counter-clockwise positive; pitch positive = nose DOWN; roll
    positive = right side down.
    ``ZYX_NED_FRD``: the aerospace / Pixhawk angles: ``ned_R_frd = Rz Ry Rx``; yaw 0 =
    north, clockwise positive; pitch positive = nose up; roll positive = right side down.
    Relation: roll equal, pitch negated, yaw_ned = pi/2 - yaw_enu.
    """

    ZYX_ENU_FLU = "zyx-enu-flu"
    ZYX_NED_FRD = "zyx-ned-frd"


_ENU_R_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_R_FLU = np.diag([1.0, -1.0, -1.0])  # also FLU_R_FRD


def _outer(conv: EulerConvention) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(A, B) with world_R_body = A Rz Ry Rx B (None = identity)."""
    if conv is EulerConvention.ZYX_ENU_FLU:
        return None, None
    return _ENU_R_NED, _FRD_R_FLU


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi) [rad]."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_matrix(theta: np.ndarray, euler: EulerConvention = EulerConvention.ZYX_ENU_FLU) -> np.ndarray:
    """``world_R_body`` (world ENU <- body FLU) from (roll, pitch, yaw) [rad] in ``euler``."""
    r = _rz(theta[2]) @ _ry(theta[1]) @ _rx(theta[0])
    a, b = _outer(euler)
    return r if a is None else a @ r @ b


def matrix_to_euler(world_R_body: np.ndarray,
                    euler: EulerConvention = EulerConvention.ZYX_ENU_FLU) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of a rotation matrix; pitch in [-pi/2, pi/2], roll and yaw in (-pi, pi]."""
    r = np.asarray(world_R_body, dtype=float)
    a, b = _outer(euler)
    if a is not None:
        r = a.T @ r @ b.T
    pitch = -math.asin(min(1.0, max(-1.0, r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return np.array([roll, pitch, yaw])


def euler_rate_matrix(theta: np.ndarray, euler: EulerConvention = EulerConvention.ZYX_ENU_FLU) -> np.ndarray:
    """``E`` with ``d(roll, pitch, yaw)/dt = E @ omega_body`` (omega in body FLU [rad/s]).

    Raises:
        ValueError: at pitch = +-90 deg (gimbal lock: E is singular).
    """
    sr, cr = math.sin(theta[0]), math.cos(theta[0])
    cp = math.cos(theta[1])
    if abs(cp) < 1e-9:
        raise ValueError("pitch at +-90 deg: the Euler-rate matrix is singular (gimbal lock)")
    tp = math.tan(theta[1])
    e = np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])
    _, b = _outer(euler)
    return e if b is None else e @ b


def _d_euler_rate(theta: np.ndarray, w: np.ndarray) -> np.ndarray:
    """d(E_zyx(theta) w)/d(theta) for the plain ZYX matrix (w already in the convention's body axes)."""
    sr, cr = math.sin(theta[0]), math.cos(theta[0])
    sp, cp = math.sin(theta[1]), math.cos(theta[1])
    tp = sp / cp
    a = sr * w[1] + cr * w[2]  # d/d(roll) of (cr w1 - sr w2) is -a
    b = cr * w[1] - sr * w[2]
    return np.array([
        [tp * b, a / cp ** 2, 0.0],
        [-a, 0.0, 0.0],
        [b / cp, a * sp / cp ** 2, 0.0],
    ])


# ----------------------------------------------------------------------------- model (pure)

def predict_state(x: np.ndarray, gyro: np.ndarray, accel: np.ndarray, dt: float,
                  gravity: np.ndarray = (0.0, 0.0, -9.80665),
                  euler: EulerConvention = EulerConvention.ZYX_ENU_FLU,
                  half_accel_position: bool = True) -> np.ndarray:
    """One prediction step with a held IMU sample.

    Args:
        x: (9,) state at the start of the interval.
        gyro: body angular rate (FLU) [rad/s]. accel: body specific force (FLU) [m/s^2].
        dt: interval [s].
        gravity: world ENU gravity [m/s^2].
        euler: convention of x[6:9].
        half_accel_position: add 1/2 a dt^2 to the position.

    Returns:
        (9,) state at the end (angles not wrapped).
    """
    x = np.asarray(x, dtype=float)
    a = euler_to_matrix(x[6:9], euler) @ np.asarray(accel, float) + np.asarray(gravity, float)
    out = np.empty(9)
    out[0:3] = x[0:3] + x[3:6] * dt + (0.5 * a * dt * dt if half_accel_position else 0.0)
    out[3:6] = x[3:6] + a * dt
    out[6:9] = x[6:9] + euler_rate_matrix(x[6:9], euler) @ np.asarray(gyro, float) * dt
    return out


def _d_rot_f(theta: np.ndarray, f: np.ndarray, euler: EulerConvention) -> np.ndarray:
    """d(R(theta) f)/d(theta), (3, 3): columns Rz Ry Rx (e1 x f'), Rz Ry (e2 x Rx f'), Rz (e3 x Ry Rx f')."""
    a, b = _outer(euler)
    fb = f if b is None else b @ f
    rz, ry, rx = _rz(theta[2]), _ry(theta[1]), _rx(theta[0])
    u = rx @ fb
    w = ry @ u
    out = np.empty((3, 3))
    out[:, 0] = rz @ (ry @ (rx @ np.array([0.0, -fb[2], fb[1]])))  # e1 x fb
    out[:, 1] = rz @ (ry @ np.array([u[2], 0.0, -u[0]]))           # e2 x u
    out[:, 2] = rz @ np.array([-w[1], w[0], 0.0])                  # e3 x w
    return out if a is None else a @ out


def transition_jacobian(x: np.ndarray, gyro: np.ndarray, accel: np.ndarray, dt: float,
                        euler: EulerConvention = EulerConvention.ZYX_ENU_FLU,
                        half_accel_position: bool = True) -> np.ndarray:
    """``F = d predict_state / d x`` (9, 9) at the interval start (analytic)."""
    x = np.asarray(x, dtype=float)
    theta = x[6:9]
    drf = _d_rot_f(theta, np.asarray(accel, float), euler)
    _, b = _outer(euler)
    w = np.asarray(gyro, float)
    wb = w if b is None else b @ w
    F = np.eye(9)
    F[0:3, 3:6] = np.eye(3) * dt
    if half_accel_position:
        F[0:3, 6:9] = 0.5 * dt * dt * drf
    F[3:6, 6:9] = dt * drf
    F[6:9, 6:9] += dt * _d_euler_rate(theta, wb)
    return F


def noise_jacobian(x: np.ndarray, dt: float, euler: EulerConvention = EulerConvention.ZYX_ENU_FLU,
                   half_accel_position: bool = True) -> np.ndarray:
    """``L = d predict_state / d (accel, gyro)`` (9, 6): how IMU errors enter the state."""
    x = np.asarray(x, dtype=float)
    r = euler_to_matrix(x[6:9], euler)
    L = np.zeros((9, 6))
    if half_accel_position:
        L[0:3, 0:3] = 0.5 * dt * dt * r
    L[3:6, 0:3] = dt * r
    L[6:9, 3:6] = dt * euler_rate_matrix(x[6:9], euler)
    return L


def x0_from_pose(world_T_body: np.ndarray, v_world: np.ndarray,
                 euler: EulerConvention = EulerConvention.ZYX_ENU_FLU) -> np.ndarray:
    """Initial state (9,) from a 4x4 ``world_T_body`` and a world ENU velocity [m/s]."""
    T = np.asarray(world_T_body, dtype=float)
    v = np.asarray(v_world, dtype=float).reshape(-1)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError("x0_from_pose needs a finite 4x4 world_T_body and a finite (3,) velocity")
    return np.concatenate([T[:3, 3], v, matrix_to_euler(T[:3, :3], euler)])


# ----------------------------------------------------------------------------- the filter
