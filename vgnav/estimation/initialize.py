"""Initial state without ground truth.

Choices (documented in docs/estimation.md):

* position: least-squares line through the fixes of a short window (the last
  fix's fitted position), or a landmark pose fix, or the origin;
* velocity: the slope of that line (zero when no fix motion is available);
* roll/pitch: from the mean accelerometer over the window (gravity direction;
  valid while still or in unaccelerated flight);
* heading: a landmark pose's yaw, else the course of the fitted velocity when
  the horizontal speed exceeds ``min_speed`` (yaw = course), else the user's
  ``initial_heading``; without any of them the estimator keeps waiting;
* biases: zero with priors of a few times the expected turn-on bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from vgnav.estimation.factors import StatePrior
from vgnav.estimation.measurements import LandmarkPoseFix, PositionFix


@dataclass(frozen=True)
class InitConfig:
    """Options of the initialiser.

    Attributes:
        window: span of fixes used for the line fit [s].
        min_fixes: fixes needed in the window.
        min_speed: horizontal speed above which yaw = course [m/s].
        initial_heading: yaw [rad, ENU: 0 = body x east, counter-clockwise] if known.
        sigma_accel_bias, sigma_gyro_bias: initial bias sigmas.
        anchor_first: start at the window's first fix with loose priors (the
            driver then adds the window's fixes as factors), instead of at its
            last fix with a prior summarising the whole fit.
    """

    window: float = 3.0
    min_fixes: int = 4
    min_speed: float = 2.0
    initial_heading: float | None = None
    anchor_first: bool = True
    sigma_accel_bias: float = 0.1
    sigma_gyro_bias: float = 0.01


def roll_pitch_from_accel(accel_mean: np.ndarray) -> tuple[float, float]:
    """Roll and pitch [rad] (ZYX Euler, body FLU) from a mean specific force.

    At rest the accelerometer reads R^T (0, 0, g): roll = atan2(f_y, f_z),
    pitch = atan2(-f_x, sqrt(f_y^2 + f_z^2)).
    """
    fx, fy, fz = np.asarray(accel_mean, float)
    return float(np.arctan2(fy, fz)), float(np.arctan2(-fx, np.hypot(fy, fz)))


def pose_from_euler(roll: float, pitch: float, yaw: float, p: np.ndarray) -> np.ndarray:
    """world_T_body (4x4) from ZYX Euler angles [rad] and position [m]."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    T[:3, 3] = p
    return T


def try_initialize(fixes: list[PositionFix], poses: list[LandmarkPoseFix], accel: np.ndarray,
                   cfg: InitConfig) -> tuple[float, StatePrior] | None:
    """Initial time and prior from what has arrived so far, or None to keep waiting.

    Args:
        fixes: fixes arrived so far (capture order).
        poses: landmark pose fixes arrived so far.
        accel: (N, 3) accelerometer samples of the window before the start [m/s^2].
        cfg: options.
    """
    roll, pitch = roll_pitch_from_accel(accel.mean(axis=0)) if len(accel) else (0.0, 0.0)
    sig_b = dict(sigma_accel_bias=cfg.sigma_accel_bias, sigma_gyro_bias=cfg.sigma_gyro_bias)
    if poses:
        m = poses[-1]
        sd = np.sqrt(np.diag(m.cov))
        return m.t, StatePrior(world_T_body=m.world_T_body, v_world=np.zeros(3),
                               sigma_rot=tuple(np.maximum(sd[:3], 0.02)),
                               sigma_pos=tuple(np.maximum(sd[3:], 0.5)), sigma_vel=3.0, **sig_b)
    if not fixes:
        return None
    t_last = fixes[-1].t
    win = [f for f in fixes if f.t >= t_last - cfg.window]
    if len(win) < cfg.min_fixes and cfg.initial_heading is None:
        return None
    t = np.array([f.t for f in win])
    P = np.array([f.p_world for f in win])
    sig = float(np.sqrt(np.mean([np.trace(f.cov) / 3 for f in win])))
    if len(win) >= 2 and t[-1] - t[0] > 0:
        A = np.column_stack([np.ones_like(t), t - t_last])
        coef, *_ = np.linalg.lstsq(A, P, rcond=None)
        p0, v0 = coef[0], coef[1]
        span = t[-1] - t[0]
        sigma_v = 2.0 * np.sqrt(12.0 / len(win)) * sig / span + 1.0
        sigma_p = sig * 2.0 / np.sqrt(len(win)) + 1.0
    else:
        p0, v0, sigma_v, sigma_p = P[-1], np.zeros(3), 5.0, sig
    speed = float(np.hypot(v0[0], v0[1]))
    if speed >= cfg.min_speed:
        yaw = float(np.arctan2(v0[1], v0[0]))
        sigma_yaw = min(float(sigma_v / speed) + 0.05, 0.5)
    elif cfg.initial_heading is not None:
        yaw, sigma_yaw = float(cfg.initial_heading), 0.1
    else:
        return None
    t_start = t_last
    if cfg.anchor_first and len(win) >= 2:
        # The window's fixes are added again as factors: keep the prior loose so
        # that their information is not counted twice.
        t_start = float(t[0])
        p0 = p0 + v0 * (t_start - t_last)
        sigma_p, sigma_v, sigma_yaw = max(sig, sigma_p), max(3.0, sigma_v), max(0.5, sigma_yaw)
    T = pose_from_euler(roll, pitch, yaw, p0)
    return t_start, StatePrior(world_T_body=T, v_world=v0, sigma_rot=(0.05, 0.05, sigma_yaw),
                              sigma_pos=(sigma_p,) * 3, sigma_vel=float(sigma_v), **sig_b)
