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

from vgnav.estimation.factors import GRAVITY, PriorAxes, StatePrior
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
        gyro_bias_at_rest: the start's gyroscope-bias prior is centred on the horizontal
            reading of the longest span at rest before it (:func:`gyro_bias_at_rest`), its
            sigma at least three times what that test could miss; False: zero mean.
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
    gyro_bias_at_rest: bool = True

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


REST_BLOCK_S = 1.0
"""Length of the blocks :func:`gyro_bias_at_rest` compares [s]."""
REST_MIN_SPAN_S = 2.0
"""Shortest span at rest :func:`gyro_bias_at_rest` uses [s]."""


@dataclass(frozen=True)
class RestGyroBias:
    """The horizontal gyroscope bias read at rest (:func:`gyro_bias_at_rest`).

    Attributes:
        bias: (3,) mean gyroscope reading with its component along gravity removed [rad/s]
            (IMU frame).
        sigma: largest horizontal rotation rate the rest test could have missed [rad/s].
        span: length of the span at rest [s].
    """

    bias: np.ndarray
    sigma: float
    span: float


REST_MAX_SPEED = 0.5
"""Largest speed of the fixes' line fit over a span at rest [m/s]."""
REST_MAX_SPAN_S = 3.0
"""Longest span at rest :func:`gyro_bias_at_rest` uses [s] (an autopilot's boot calibration)."""


def gyro_bias_at_rest(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, t_end: float,
                      fix_t: np.ndarray, fix_p: np.ndarray, fix_sigma: float = 0.0, block_s: float = REST_BLOCK_S,
                      min_span_s: float = REST_MIN_SPAN_S, max_span_s: float = REST_MAX_SPAN_S,
                      max_speed: float = REST_MAX_SPEED) -> RestGyroBias | None:
    """The gyroscope bias about the horizontal axes, read over the span at rest that starts
    the stream, at most ``max_span_s`` and before ``t_end`` (None without one of ``min_span_s``).

    At rest the gyroscope reads its bias (plus the Earth rate, 7e-5 rad/s), which is what an
    autopilot's gyro calibration at boot measures. The span is a run of ``block_s`` blocks
    whose mean specific force stays, in direction and size, within three times what the
    samples' own scatter (noise, vibration: they average out) allows plus 0.1 deg / 0.05
    m/s^2 of the run's first block, and within 0.5 m/s^2 of gravity: over it the IMU did
    not turn about a horizontal axis by more than that tolerance, so a steady horizontal
    reading above ``tolerance / span`` is bias. About the vertical, rest cannot be told
    from a slow turn: that component is removed. The accelerometer alone cannot tell rest
    from a multirotor's coordinated turn (its thrust, and so the specific force, stays along
    body z while the body turns): only the rest that starts the stream counts (before take-off,
    as an autopilot's boot calibration), at most ``max_span_s``, and the line fit of the fixes
    inside it (if three or more) must move slower than ``max_speed`` plus twice its own sigma (spans later in simulated flights passed the
    accelerometer test in slow turns and gave 0.01-0.02 rad/s "biases"). Real IMUs need it: EuRoC's ADIS16448
    reads 0.02 and 0.08 rad/s about its two horizontal axes (7 and 25 sigma of the default
    prior), and the smoothers traded them for a 1 deg/s heading drift.

    Args:
        t: (N,) IMU sample times [s]. gyro, accel: (N, 3) [rad/s], [m/s^2] (IMU frame).
        t_end: only samples before this time are used [s] (causal).
        fix_t, fix_p: capture times [s] and world positions (N, 3) [m] of the fixes so far.
        fix_sigma: their typical per-axis sigma [m].
        block_s: block length [s]. min_span_s: shortest usable span [s].
        max_span_s: longest span used [s]. max_speed: largest speed of the fixes over it [m/s].
    """
    t = np.asarray(t, float)
    n_end = int(np.searchsorted(t, t_end, side="left"))
    if n_end < 16:
        return None
    gyro = np.asarray(gyro, float)[:n_end]
    accel = np.asarray(accel, float)[:n_end]
    blk = np.floor((t[:n_end] - t[0]) / block_s).astype(np.int64)
    edges = np.flatnonzero(np.diff(blk)) + 1
    rows = []  # (block index, start, stop, mean accel, standard error of the mean)
    for a, b in zip(np.r_[0, edges], np.r_[edges, n_end]):
        n = b - a
        if n >= 8 and (t[b - 1] - t[a]) >= 0.8 * block_s:
            se = float(np.sqrt(np.mean(np.var(accel[a:b], axis=0)) / n))
            rows.append((int(blk[a]), a, b, accel[a:b].mean(axis=0), se))
    runs, k = [], 0
    while k < len(rows):
        _, a0, _, m0, se0 = rows[k]
        j = k
        while j + 1 < len(rows) and rows[j + 1][0] == rows[j][0] + 1:
            _, _, _, m, se = rows[j + 1]
            tol = 3.0 * np.hypot(se, se0)
            g0, g = float(np.linalg.norm(m0)), float(np.linalg.norm(m))
            ang = float(np.arccos(np.clip(m0 @ m / (g0 * g), -1.0, 1.0)))
            if abs(g - GRAVITY) > 0.5 or abs(g - g0) > tol + 0.05 or ang > tol / GRAVITY + np.radians(0.1):
                break
            j += 1
        if abs(float(np.linalg.norm(m0)) - GRAVITY) <= 0.5:
            runs.append((k, j))
        k = j + 1
    # only the rest at the stream's start (an autopilot's boot calibration), at most max_span_s
    if not runs or runs[0][0] != 0 or rows[0][0] != 0:
        return None
    k, j = runs[0]
    j = min(j, k + int(round(max_span_s / block_s)) - 1)
    a, b = rows[k][1], rows[j][2]
    span = float(t[b - 1] - t[a])
    if span < min_span_s:
        return None
    fix_t, fix_p = np.asarray(fix_t, float).reshape(-1), np.asarray(fix_p, float).reshape(-1, 3)
    inside = (fix_t >= t[a]) & (fix_t <= t[b - 1])
    if inside.sum() >= 3 and np.ptp(fix_t[inside]) > 0:
        tf = fix_t[inside] - fix_t[inside].mean()
        coef, res, *_ = np.linalg.lstsq(np.column_stack([np.ones_like(tf), tf]), fix_p[inside], rcond=None)
        scatter = np.sqrt(np.sum(res) / max(3 * (tf.size - 2), 1)) if np.size(res) else 0.0
        # slope sigma of the line fit per axis, from the fixes' own sigma or their scatter
        sigma_v = max(scatter, float(fix_sigma)) / np.sqrt(np.sum(tf ** 2))
        if float(np.linalg.norm(coef[1])) > max_speed + 2.0 * np.sqrt(3.0) * sigma_v:
            return None
    w = gyro[a:b].mean(axis=0)
    up = accel[a:b].mean(axis=0)
    up = up / np.linalg.norm(up)
    se = max(r[4] for r in rows[k:j + 1])
    tol = 3.0 * np.sqrt(2.0) * se / GRAVITY + np.radians(0.1)
    return RestGyroBias(bias=w - (w @ up) * up, sigma=float(tol / span), span=span)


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
                              sigma_pos=(sigma_p,) * 3, sigma_vel=float(sigma_v), axes=PriorAxes.WORLD, **sig_b)
