"""Initial state without ground truth.

Choices (documented in docs/estimation.md):

* position: least-squares line through the fixes of a short window (the last
  fix's fitted position), or a landmark pose fix, or the origin;
* velocity: the slope of that line (zero when no fix motion is available);
* roll/pitch: from the mean accelerometer over the window (gravity direction;
  valid while still or in unaccelerated flight);
* heading: a landmark pose's yaw, else the course of the fitted velocity when
  the horizontal speed exceeds ``min_speed`` (yaw = course), else the user's
  ``initial_heading``, else a sensor's heading hint (a magnetometer's tilt-compensated
  heading: the linearisation point of a start whose yaw sigma stays ``UNKNOWN_YAW_SIGMA``,
  because the hard iron is not known yet), else, ``unknown_heading_after_s`` after the first
  fix (or when the stream ends), yaw 0 with that sigma; before that the estimator keeps
  waiting;
* biases: zero with priors of a few times the expected turn-on bias.

This is the :attr:`HeadingInit.COURSE` start (the default, also the start with a known
heading or a landmark pose). :attr:`HeadingInit.GSF` (opt-in) starts at the first fix with
the heading unknown and takes the heading from the yaw Gaussian-sum filter
(:mod:`vgnav.estimation.startup`, docs/yaw-alignment.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation

from vgnav.estimation.factors import StatePrior
from vgnav.estimation.measurements import LandmarkPoseFix, PositionFix
from vgnav.estimation.yaw_gsf_types import YawGsfConfig


UNKNOWN_YAW_SIGMA = 1.0
"""Yaw sigma [rad] of a start whose heading is unknown (``InitConfig.unknown_heading_after_s``)."""


class HeadingInit(Enum):
    """Where the initial heading (yaw) comes from when no landmark pose, magnetometer
    heading or ``initial_heading`` gives it."""

    GSF = "gsf"        # start at the first fix, yaw from the yaw-hypothesis bank once it converges
    COURSE = "course"  # wait for straight motion faster than ``min_speed``: yaw = course


@dataclass(frozen=True)
class InitConfig:
    """Options of the initialiser.

    Attributes:
        window: shortest span of fixes used for the line fit [s].
        max_window: the window grows (x1.5) up to this span [s] until the course of
            the fit is known to ``max_heading_sigma`` [rad] (slow flight needs longer).
        min_fixes: fixes needed in the window.
        min_speed: horizontal speed above which yaw = course [m/s].
        initial_heading: yaw [rad, ENU: 0 = body x east, counter-clockwise] if known.
        sigma_accel_bias, sigma_gyro_bias: initial bias sigmas.
        anchor_first: start at the window's first fix with loose priors (the
            driver then adds the window's fixes as factors), instead of at its
            last fix with a prior summarising the whole fit.
        pose_init_max_sigma_pos, pose_init_max_sigma_rot: a pose measurement starts
            the estimator only if it determines the pose this well [m], [rad] (every
            axis); looser ones (e.g. a yaw-only pose prior from a compass) wait for
            the start like any other measurement.
        heading: where the heading comes from (see :class:`HeadingInit`); a landmark
            pose that determines the pose, a magnetometer heading (``HeadingFix``, with
            GSF) and ``initial_heading`` take precedence.
        gsf: options of the yaw Gaussian-sum filter (GSF start).
        gsf_handover_deg: the factor-graph estimator starts, with the GSF's state as its
            prior, once the GSF's yaw sigma is below this [deg]; before, the output is the
            GSF's (flagged ``init``). The graph's diagonal prior drops the GSF's
            yaw-velocity correlation, so an early hand-over (at 15 deg) left the graph's
            yaw sigma at ~13 deg on hover-then-go while the GSF reached 3 deg.
        gsf_settle_deg, gsf_settle_s: ... or once its yaw sigma has stayed below
            ``gsf_settle_deg`` [deg] for ``gsf_settle_s`` [s] (slow flight without
            accelerations of ~1 m/s^2, where the gyro-bias uncertainty holds the sigma up).
        gsf_min_yaw_sigma_deg: floor of the prior's yaw sigma taken from the GSF [deg].
        gsf_timeout_s: ... and at the latest this long after the first fix [s], with the
            GSF's yaw and its (wide) sigma: a flight without horizontal acceleration (a
            straight leg, a hover) would otherwise get only the GSF's unsmoothed output;
            the graph's states keep the ``init`` flag until their own yaw sigma is small.
        unknown_heading_after_s: COURSE start: when no course (nor a heading) is known this
            long after the first fix [s], start anyway with the heading unknown (yaw 0, sigma
            ``UNKNOWN_YAW_SIGMA``) and leave it to the estimator: the smoothers re-linearise and
            the filter starts as a smoother (EuRoC V1_01, a slow flight: batch 0.31-0.44 m RMSE
            from a yaw 0 or 1.5 rad off, where ``vgnav run`` had refused to start). None: wait.
    """

    window: float = 3.0
    max_window: float = 20.0
    max_heading_sigma: float = 0.15
    min_fixes: int = 4
    min_speed: float = 2.0
    initial_heading: float | None = None
    anchor_first: bool = True
    sigma_accel_bias: float = 0.1
    sigma_gyro_bias: float = 0.003
    pose_init_max_sigma_pos: float = 10.0
    pose_init_max_sigma_rot: float = 0.2
    heading: HeadingInit = HeadingInit.COURSE
    gsf: YawGsfConfig = field(default_factory=YawGsfConfig)
    gsf_handover_deg: float = 5.0
    gsf_settle_deg: float = 15.0
    gsf_settle_s: float = 15.0
    gsf_min_yaw_sigma_deg: float = 1.0
    gsf_timeout_s: float = 20.0
    unknown_heading_after_s: float | None = 20.0

    def __post_init__(self) -> None:
        if not isinstance(self.heading, HeadingInit):
            raise ValueError(f"heading must be a HeadingInit, got {self.heading!r}")
        if self.unknown_heading_after_s is not None and not (
                np.isfinite(self.unknown_heading_after_s) and self.unknown_heading_after_s > 0):
            raise ValueError(f"unknown_heading_after_s must be > 0 s or None, got {self.unknown_heading_after_s!r}")
        for k in ("gsf_settle_s", "gsf_timeout_s"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be > 0 s, got {v!r}")
        for k in ("gsf_handover_deg", "gsf_settle_deg", "gsf_min_yaw_sigma_deg"):
            v = getattr(self, k)
            if not (np.isfinite(v) and 0.0 < v < 180.0):
                raise ValueError(f"{k} must lie in (0, 180) deg, got {v!r}")


def roll_pitch_from_accel(accel_mean: np.ndarray) -> tuple[float, float]:
    """Roll and pitch [rad] (ZYX Euler, body FLU) from a mean specific force.

    At rest the accelerometer reads R^T (0, 0, g): roll = atan2(f_y, f_z),
    pitch = atan2(-f_x, sqrt(f_y^2 + f_z^2)).
    """
    fx, fy, fz = np.asarray(accel_mean, float)
    return float(np.arctan2(fy, fz)), float(np.arctan2(-fx, np.hypot(fy, fz)))


def horizontal_accel_bound(accel: np.ndarray, block: int = 20, g: float = 9.80665) -> float:
    """Largest horizontal acceleration [m/s^2] the window's specific force allows.

    Frame-free (needs no attitude): with little vertical acceleration the specific force's
    magnitude is ``sqrt(g^2 + a_h^2)``; blocks of ``block`` samples are averaged first so
    the sensor noise does not bias the square root. 0 for an empty window.
    """
    a = np.asarray(accel, float).reshape(-1, 3)
    if a.shape[0] == 0:
        return 0.0
    mag = np.linalg.norm(a, axis=1)
    n = max(mag.size // block, 1)
    means = np.array([m.mean() for m in np.array_split(mag, n)])
    return float(np.sqrt(np.max(np.maximum(means ** 2 - g ** 2, 0.0))))


def pose_from_euler(roll: float, pitch: float, yaw: float, p: np.ndarray) -> np.ndarray:
    """world_T_body (4x4) from ZYX Euler angles [rad] and position [m]."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    T[:3, 3] = p
    return T


def _fit_line(fixes: list[PositionFix], t_last: float):
    """Constant-velocity least-squares fit: (t, p(t_last), v, sigma_p, sigma_v, sigma_fix, chi2/dof)."""
    t = np.array([f.t for f in fixes])
    P = np.array([f.p_world for f in fixes])
    sig = float(np.sqrt(np.mean([np.trace(f.cov) / 3 for f in fixes])))
    A = np.column_stack([np.ones_like(t), t - t_last])
    coef, *_ = np.linalg.lstsq(A, P, rcond=None)
    n, span = len(fixes), float(t[-1] - t[0])
    dof = max(3 * (n - 2), 1)
    chi2 = float(np.sum((P - A @ coef) ** 2) / sig ** 2) / dof
    sigma_v_fit = np.sqrt(12.0 / n) * sig / span  # slope sigma of a uniform-sampled line fit
    return t, coef[0], coef[1], sig * 2.0 / np.sqrt(n) + 1.0, 2.0 * sigma_v_fit + 1.0, sig, chi2, sigma_v_fit


def _choose_window(fixes: list[PositionFix], cfg: InitConfig):
    """The shortest window (from ``cfg.window`` to ``cfg.max_window``) whose course is known
    to ``cfg.max_heading_sigma``; None while no window qualifies (too slow, too few fixes, or
    not moving on a straight line)."""
    t_last = fixes[-1].t
    w = cfg.window
    while w <= cfg.max_window + 1e-9:
        win = [f for f in fixes if f.t >= t_last - w]
        if len(win) >= cfg.min_fixes and win[-1].t - win[0].t > 0:
            t, p0, v0, sigma_p, sigma_v, sig, chi2, sigma_v_fit = _fit_line(win, t_last)
            if chi2 > 4.0:  # not a straight, constant-velocity segment: a longer window won't help
                return None
            speed = float(np.hypot(v0[0], v0[1]))
            if speed > 0 and sigma_v_fit / speed <= cfg.max_heading_sigma:
                return t, p0, v0, sigma_p, sigma_v, sig
        if win and win[0] is fixes[0]:
            return None  # no older fixes to widen the window with
        w *= 1.5
    return None


def determines_pose(m: LandmarkPoseFix, cfg: InitConfig) -> bool:
    """True when the pose measurement's covariance pins every axis (see ``pose_init_max_*``)."""
    rot = np.linalg.eigvalsh(m.cov[:3, :3])      # LandmarkPoseFix keeps cov symmetric and finite
    pos = np.linalg.eigvalsh(m.cov[3:, 3:])
    return bool(rot.max() <= cfg.pose_init_max_sigma_rot ** 2 and pos.max() <= cfg.pose_init_max_sigma_pos ** 2)


def try_initialize(fixes: list[PositionFix], poses: list[LandmarkPoseFix], accel: np.ndarray,
                   cfg: InitConfig, heading_hint: float | None = None,
                   force_unknown: bool = False) -> tuple[float, StatePrior] | None:
    """Initial time and prior from what has arrived so far, or None to keep waiting.

    Args:
        fixes: fixes arrived so far (capture order).
        poses: landmark pose fixes arrived so far.
        accel: (N, 3) accelerometer samples of the window before the start [m/s^2].
        cfg: options.
        heading_hint: a yaw [rad] (world ENU, from east counter-clockwise) that a sensor
            suggests (a magnetometer sample, its hard iron unknown): used as the start's
            yaw, with the sigma of an unknown heading, when no course or initial heading is
            known; the sensor's own factors then pull the heading in.
        force_unknown: start now even when no heading is known (the stream has ended).
    """
    roll, pitch = roll_pitch_from_accel(accel.mean(axis=0)) if len(accel) else (0.0, 0.0)
    a_h = horizontal_accel_bound(accel)
    # an accelerating window: the mean specific force is tilted by atan(a/g) from gravity
    # (roll / pitch off by as much) and a line fit's velocity is off by up to a * span / 2
    sigma_tilt = 0.05 + float(np.arctan2(a_h, 9.81))
    sig_b = dict(sigma_accel_bias=cfg.sigma_accel_bias, sigma_gyro_bias=cfg.sigma_gyro_bias)
    usable = [m for m in poses if determines_pose(m, cfg)]
    if usable:
        m = usable[-1]
        sd = np.sqrt(np.diag(m.cov))
        return m.t, StatePrior(world_T_body=m.world_T_body, v_world=np.zeros(3),
                               sigma_rot=tuple(np.maximum(sd[:3], 0.02)),
                               sigma_pos=tuple(np.maximum(sd[3:], 0.5)), sigma_vel=3.0, **sig_b)
    if not fixes:
        return None
    t_last = fixes[-1].t
    fit = _choose_window(fixes, cfg)
    unknown = cfg.initial_heading is None and (
        force_unknown or heading_hint is not None
        or (cfg.unknown_heading_after_s is not None and t_last - fixes[0].t >= cfg.unknown_heading_after_s))
    if fit is None and cfg.initial_heading is None and not unknown:
        return None
    if fit is None:  # known heading: the last fixes' mean, at rest
        win = [f for f in fixes if f.t >= t_last - cfg.window]
        P = np.array([f.p_world for f in win])
        sig = float(np.sqrt(np.mean([np.trace(f.cov) / 3 for f in win])))
        t, p0, v0, sigma_p, sigma_v = np.array([f.t for f in win]), P.mean(axis=0), np.zeros(3), sig, 5.0
    else:
        t, p0, v0, sigma_p, sigma_v, sig = fit
    if fit is not None and len(t) >= 2:
        sigma_v = float(np.hypot(sigma_v, 0.5 * a_h * float(t[-1] - t[0])))
    speed = float(np.hypot(v0[0], v0[1]))
    if fit is not None and speed >= cfg.min_speed:
        yaw = float(np.arctan2(v0[1], v0[0]))
        sigma_yaw = min(float(sigma_v / speed) + 0.05, 0.5)
    elif cfg.initial_heading is not None:
        yaw, sigma_yaw = float(cfg.initial_heading), 0.1
    elif unknown:  # no course yet (slow, hovering, turning): the heading is left to the estimator
        yaw, sigma_yaw = (0.0 if heading_hint is None else float(heading_hint)), UNKNOWN_YAW_SIGMA
    else:
        return None
    t_start = t_last
    if cfg.anchor_first and len(t) >= 2:
        # The window's fixes are added again as factors: keep the prior loose so
        # that their information is not counted twice.
        t_start = float(t[0])
        p0 = p0 + v0 * (t_start - t_last)
        sigma_p, sigma_v, sigma_yaw = max(sig, sigma_p), max(3.0, sigma_v), max(0.5, sigma_yaw)
    T = pose_from_euler(roll, pitch, yaw, p0)
    return t_start, StatePrior(world_T_body=T, v_world=v0, sigma_rot=(sigma_tilt, sigma_tilt, sigma_yaw),
                              sigma_pos=(sigma_p,) * 3, sigma_vel=float(sigma_v), **sig_b)
