"""What every log loader shares: the raw streams a log yields (autopilot frames NED/FRD,
boot-relative stamps) and their assembly into a :class:`~vgnav.loaders.base.LoadedLog`.

A format module (:mod:`~vgnav.loaders.ulog`, :mod:`~vgnav.loaders.dataflash`) only
*reads*: it fills a :class:`RawLog` with int64 ns stamps since boot, SI units, body
FRD and world NED exactly as the autopilot logged them. :func:`assemble` then does
every conversion once, the same way for both autopilots:

* frames: body FRD -> FLU (y and z negated), world NED -> ENU ((n, e, d) -> (e, n, -d)),
  attitudes ``world_R_body`` NED/FRD -> ENU/FLU;
* the world origin: the first valid GNSS fix (3-D fix, finite) of the chosen receiver;
  its height is the ellipsoidal one when the log has it (``alt_ellipsoid``), else AMSL
  (``flight.yaml`` ``log: origin_height`` says which); geodesy through
  :class:`vgnav.geo.LocalFrame` only;
* fixes: a fix logged at ``t`` was captured at ``t - delay`` and arrives at ``t``
  (``arrival = capture + delay``); sigma E = N = the horizontal accuracy, U = the
  vertical one, times ``fix_sigma_scale``;
* barometer: the flight's convention is the height above the origin's (ellipsoidal)
  height, so an AMSL barometer has the origin's AMSL altitude subtracted (an ArduPilot
  barometer, relative to home, has home's AMSL altitude added first). Subtracting the
  origin's *AMSL* altitude (not its ellipsoidal height) cancels the geoid undulation
  between the two height systems, which is constant over a flight. What remains is the
  barometer's own offset: its standard-atmosphere altitude against the day's pressure
  (-154 m in esc_status_log.ulg, +19 m in sample_log_small.ulg). The bias state's prior
  (±3 m) cannot absorb that, so the barometer is then *levelled*: the median difference
  to the fixes of the first :data:`BARO_LEVEL_WINDOW_S` is removed (recorded as
  ``log: baro_offset_removed_m``); the bias state estimates what is left;
* IMU: impossible samples, exact duplicate stamps and stamps that go back are dropped
  and counted, gaps reported; a rate too slow for preintegration is a warning;
* the autopilot's estimate: converted from its own local frame (about its reference
  point) into the flight's ENU through geodetic coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vgnav.errors import FormatError
from vgnav.flight import NS_PER_S, FixData, Flight, GeodeticOrigin, ImuData, ImuNoise
from vgnav.loaders.base import LoadedLog, LoadOptions

#: Below this IMU rate [Hz] preintegration's zero-order hold between samples misses the
#: vehicle's motion (a multirotor's attitude changes within tens of ms): loaded, with a warning.
IMU_RATE_MIN_HZ = 50.0
#: An IMU interval longer than this many median intervals is a gap (as ``vgnav info``'s).
GAP_FACTOR = 2.0
#: IMU noise written for a log's IMU: PX4 EKF2's defaults (EKF2_GYR_NOISE 0.015 rad/s,
#: EKF2_ACC_NOISE 0.35 m/s^2 per sample at its 100 Hz update; EKF2_GYR_B_NOISE 1e-3,
#: EKF2_ACC_B_NOISE 3e-3) as densities: a vibrating multirotor, not a datasheet.
LOG_IMU_NOISE = ImuNoise(gyro_noise_density=0.0015, gyro_random_walk=1.0e-3,
                         accel_noise_density=0.035, accel_random_walk=3.0e-3)
#: Fix sigmas [m] used when the log gives none (or zero) for a fix, horizontal / vertical.
FALLBACK_SIGMA_H_M, FALLBACK_SIGMA_V_M = 5.0, 10.0
#: Smallest fix / velocity sigma written [m], [m/s] (fix0 / gnssvel0 refuse less).
SIGMA_FLOOR_M, VEL_SIGMA_FLOOR = 1e-3, 1e-3
#: Largest |geoid undulation| [m] (EGM96: -107 .. +86 m): an ellipsoidal height further
#: from the AMSL one is not believed (some receivers log 0).
GEOID_UNDULATION_MAX_M = 150.0
#: Largest believable magnetometer field [uT] (the mag plug-in refuses more).
MAG_MAX_UT = 1000.0

_FRD_TO_FLU = np.array([1.0, -1.0, -1.0])
#: NED -> ENU axes (a proper rotation's matrix, det = -1 would be a reflection: this one
#: swaps x/y and negates z, det = +1).
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


# ------------------------------------------------------------------ frames

def frd_to_flu(v: np.ndarray) -> np.ndarray:
    """Body FRD vectors (N, 3) -> FLU: y and z negated."""
    return np.asarray(v, float).reshape(-1, 3) * _FRD_TO_FLU


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    """World NED vectors (N, 3) -> ENU: (n, e, d) -> (e, n, -d)."""
    v = np.asarray(v, float).reshape(-1, 3)
    return np.column_stack([v[:, 1], v[:, 0], -v[:, 2]])


def attitude_ned_frd_to_enu_flu(q_wxyz: np.ndarray) -> np.ndarray:
    """``world_R_body`` quaternions (N, 4) wxyz, world NED / body FRD -> world ENU / body FLU
    (wxyz, w >= 0): ``R_enu_flu = C_enu_ned R_ned_frd C_frd_flu``."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q_wxyz, float).reshape(-1, 4)
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    out = np.einsum("ij,njk,kl->nil", _NED_TO_ENU, R, np.diag(_FRD_TO_FLU))
    qx = Rotation.from_matrix(out).as_quat()  # xyzw
    qw = qx[:, [3, 0, 1, 2]]
    return np.where(qw[:, :1] < 0, -qw, qw)


def euler_ned_to_quat(roll_deg: np.ndarray, pitch_deg: np.ndarray, yaw_deg: np.ndarray) -> np.ndarray:
    """Aerospace Euler angles (ZYX: yaw, pitch, roll) [deg] of body FRD in NED -> wxyz quaternions."""
    from scipy.spatial.transform import Rotation

    e = np.column_stack([np.asarray(yaw_deg, float), np.asarray(pitch_deg, float), np.asarray(roll_deg, float)])
    qx = Rotation.from_euler("ZYX", e, degrees=True).as_quat()
    return qx[:, [3, 0, 1, 2]]


# ------------------------------------------------------------------ raw streams

@dataclass
class RawImu:
    """IMU samples as logged. ``stamps_ns``: the time each sample holds from (for an
    averaged sample the start of its interval); ``averaged_over_ns``: each sample's
    averaging interval when the log says (PX4 ``*_integral_dt``), else None."""

    source: str
    stamps_ns: np.ndarray
    gyro_frd: np.ndarray
    accel_frd: np.ndarray
    averaged_over_ns: np.ndarray | None = None


@dataclass
class RawGnss:
    """GNSS fixes as logged. ``stamps_ns``: when the autopilot logged the fix (its arrival);
    ``alt_ellipsoid`` None when the log has no ellipsoidal height; sigmas NaN where unknown."""

    source: str
    stamps_ns: np.ndarray
    valid: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt_amsl: np.ndarray
    alt_ellipsoid: np.ndarray | None
    sigma_h: np.ndarray
    sigma_v: np.ndarray
    sigma_source: str
    vel_ned: np.ndarray | None = None
    vel_valid: np.ndarray | None = None
    vel_sigma: np.ndarray | None = None
    vel_source: str = ""


@dataclass
class RawBaro:
    """Barometric altitude as logged: ``reference`` ``"amsl"`` (PX4) or ``"home"``
    (ArduPilot: relative to the ground calibration at home, ``home_amsl`` its AMSL height)."""

    source: str
    stamps_ns: np.ndarray
    altitude: np.ndarray
    reference: str
    home_amsl: float | None = None


@dataclass
class RawMag:
    """Magnetometer samples, body FRD [uT] (converted from the log's gauss / milligauss)."""

    source: str
    stamps_ns: np.ndarray
    field_frd_ut: np.ndarray


@dataclass
class RawAutopilot:
    """The autopilot's estimate in its local NED frame about ``ref_lla`` (per row: lat, lon
    [deg], AMSL height [m]) with ``q_ned_frd`` (wxyz) attitudes."""

    source: str
    stamps_ns: np.ndarray
    ned: np.ndarray
    ref_lla: np.ndarray
    q_ned_frd: np.ndarray
    vel_ned: np.ndarray | None = None


@dataclass
class RawLog:
    """Everything a format module read. Missing streams are None; ``instances`` lists what
    the log holds (see :class:`~vgnav.loaders.base.LoadedLog`)."""

    path: Path
    format: str
    software: str
    imu: RawImu | None
    gnss: RawGnss | None
    baro: RawBaro | None = None
    mag: RawMag | None = None
    autopilot: RawAutopilot | None = None
    instances: dict = field(default_factory=dict)
    gnss_delay_s: float = 0.0
    gnss_delay_from: str = ""
    imu_stamp_note: str = ""
    utc_at_boot_ns: int | None = None
    warnings: list[str] = field(default_factory=list)


# ------------------------------------------------------------------ helpers

def us_to_ns(us: np.ndarray) -> np.ndarray:
    """Microseconds (any integer or float dtype) -> int64 ns."""
    a = np.asarray(us)
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(np.int64) * np.int64(1000)
    return np.round(a.astype(np.float64) * 1000.0).astype(np.int64)


def rate_of(stamps_ns: np.ndarray) -> float | None:
    """Mean rate ``(n - 1) / span`` [Hz] (None with < 2 samples or no span)."""
    s = np.asarray(stamps_ns, np.int64)
    if s.size < 2 or s[-1] <= s[0]:
        return None
    return float((s.size - 1) / ((s[-1] - s[0]) / NS_PER_S))


def instance_entry(instance: int | None, topic: str, stamps_ns: np.ndarray, *, loaded: bool = False,
                   note: str = "") -> dict:
    """One row of ``LoadedLog.instances`` (plain types: it is written to flight.yaml)."""
    s = np.asarray(stamps_ns, np.int64)
    rate = rate_of(s)
    e = {"instance": None if instance is None else int(instance), "topic": str(topic), "count": int(s.size),
         "rate_hz": None if rate is None else round(rate, 3),
         "start_s": round(float(s[0]) / NS_PER_S, 3) if s.size else 0.0,
         "end_s": round(float(s[-1]) / NS_PER_S, 3) if s.size else 0.0, "loaded": bool(loaded)}
    if note:
        e["note"] = note
    return e


def mark_loaded(instances: dict, kind: str, instance: int | None, topic_prefix: str) -> None:
    """Flag the row of ``kind`` with this instance whose topic starts with ``topic_prefix`` as loaded."""
    for e in instances.get(kind, []):
        if e.get("instance") == instance and str(e.get("topic", "")).startswith(topic_prefix):
            e["loaded"] = True


def _strictly_increasing(stamps: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Indices keeping a strictly increasing subsequence (each sample kept when later than the
    last kept one), with the counts of exact duplicates and of stamps going back."""
    s = np.asarray(stamps, np.int64)
    if s.size == 0:
        return np.zeros(0, int), 0, 0
    running = np.maximum.accumulate(s)
    prev = np.concatenate([[np.iinfo(np.int64).min], running[:-1]])
    keep = s > prev
    dup = int(np.sum(s == prev))
    back = int(np.sum(s < prev))
    return np.flatnonzero(keep), dup, back


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    mask = None
    for a in arrays:
        a = np.asarray(a, float)
        m = np.isfinite(a).all(axis=1) if a.ndim == 2 else np.isfinite(a)
        mask = m if mask is None else mask & m
    return mask


# ------------------------------------------------------------------ assembly

def _imu(raw: RawLog, warn: list[str]) -> tuple[ImuData, dict]:
    from vgnav.io.flight_reader import impossible_imu_rows

    imu = raw.imu
    if imu is None or len(imu.stamps_ns) == 0:
        raise FormatError(raw.path, "no IMU samples in the log (a flight needs its IMU: "
                                    f"{_imu_wanted(raw.format)})")
    s = np.asarray(imu.stamps_ns, np.int64)
    g = np.asarray(imu.gyro_frd, float).reshape(-1, 3)
    a = np.asarray(imu.accel_frd, float).reshape(-1, 3)
    bad = impossible_imu_rows(g, a)
    if bad.any():
        warn.append(f"IMU {imu.source}: {int(bad.sum())} impossible sample(s) dropped (not finite, "
                    "|gyro| > 1e3 rad/s or |accel| > 1e4 m/s^2)")
        s, g, a = s[~bad], g[~bad], a[~bad]
    keep, dup, back = _strictly_increasing(s)
    if dup:
        warn.append(f"IMU {imu.source}: {dup} sample(s) with an exact duplicate stamp dropped")
    if back:
        warn.append(f"IMU {imu.source}: {back} sample(s) whose stamp goes back in time dropped")
    s, g, a = s[keep], g[keep], a[keep]
    if s.size < 2:
        raise FormatError(raw.path, f"IMU {imu.source}: {s.size} usable sample(s); a flight needs at least 2")
    d = np.diff(s)
    med = float(np.median(d))
    rate = 1e9 / med
    gaps = d > GAP_FACTOR * med
    if gaps.any():
        i = int(np.argmax(np.where(gaps, d, -1)))
        warn.append(f"IMU {imu.source}: {int(gaps.sum())} gap(s) longer than {GAP_FACTOR:g}x the median interval "
                    f"{med / 1e6:.3g} ms; the largest {d[i] / 1e9:.3f} s at {s[i] / 1e9:.3f} s since boot")
    info = {"median_rate_hz": round(rate, 3)}
    if rate < IMU_RATE_MIN_HZ:
        msg = (f"IMU {imu.source} is logged at {rate:.1f} Hz, too slow for IMU preintegration (vgnav needs "
               f"at least {IMU_RATE_MIN_HZ:g} Hz): the estimates will be poor")
        if imu.averaged_over_ns is not None and len(imu.averaged_over_ns):
            avg = float(np.median(np.asarray(imu.averaged_over_ns, float)))
            if avg > 0 and avg < 0.5 * med:
                msg += (f"; each sample averages only {avg / 1e6:.1f} ms of the {med / 1e6:.0f} ms between "
                        f"samples (sensor rate {1e9 / avg:.0f} Hz, the logger decimated it)")
        warn.append(msg)
    data = ImuData(stamps_ns=s, gyro=frd_to_flu(g), accel=frd_to_flu(a), rate_hz=round(rate, 6),
                   noise=LOG_IMU_NOISE)
    return data, info


def _imu_wanted(fmt: str) -> str:
    return "sensor_combined" if fmt == "px4-ulog" else "IMU messages (IMU, IMU2, ...)"


def _origin(raw: RawLog, warn: list[str]) -> tuple[GeodeticOrigin, str, float, float | None, int]:
    """(origin, height kind, origin AMSL height, geoid separation or None, index of the fix)."""
    gn = raw.gnss
    wanted = "vehicle_gps_position / sensor_gps" if raw.format == "px4-ulog" else "GPS messages"
    if gn is None or len(gn.stamps_ns) == 0:
        raise FormatError(raw.path, f"no GNSS fixes in the log ({wanted}): vgnav needs them for the "
                                    "flight's geodetic origin and as absolute fixes")
    ok = np.asarray(gn.valid, bool) & _finite_rows(gn.lat, gn.lon, gn.alt_amsl)
    if not ok.any():
        raise FormatError(raw.path, f"no valid GNSS fix in the log ({gn.source}: {len(gn.stamps_ns)} "
                                    "message(s), none with a 3-D fix): vgnav needs one for the geodetic origin")
    i = int(np.flatnonzero(ok)[np.argmin(np.asarray(gn.stamps_ns)[ok])])
    amsl = float(gn.alt_amsl[i])
    kind, sep = "amsl", None
    if gn.alt_ellipsoid is not None:
        h = float(gn.alt_ellipsoid[i])
        if np.isfinite(h) and h != 0.0 and abs(h - amsl) <= GEOID_UNDULATION_MAX_M:
            kind, sep = "ellipsoidal", h - amsl
        else:
            warn.append(f"GNSS {gn.source}: the ellipsoidal height of the first fix ({h!r} m) is not "
                        f"believable next to its AMSL {amsl:.3f} m; heights are AMSL")
    alt = amsl if kind == "amsl" else amsl + sep
    return GeodeticOrigin(float(gn.lat[i]), float(gn.lon[i]), float(alt)), kind, amsl, sep, i


def _heights(gn: RawGnss, kind: str, sep: float | None) -> np.ndarray:
    """Each fix's height of the origin's kind: ellipsoidal where the log has it (else AMSL +
    the origin's separation), or AMSL."""
    amsl = np.asarray(gn.alt_amsl, float)
    if kind == "amsl":
        return amsl
    h = np.asarray(gn.alt_ellipsoid, float)
    bad = ~np.isfinite(h) | (h == 0.0) | (np.abs(h - amsl) > GEOID_UNDULATION_MAX_M)
    return np.where(bad, amsl + float(sep), h)


#: The barometer is levelled against the fixes captured within this long of the first one [s].
BARO_LEVEL_WINDOW_S = 10.0


def _baro_level(stamps_ns: np.ndarray, height: np.ndarray, fix_ns: np.ndarray, fix_up: np.ndarray) -> float | None:
    """Median of (barometric height - fix height) over the fixes of the first
    :data:`BARO_LEVEL_WINDOW_S` inside the barometer's span (None without any)."""
    if stamps_ns.size < 1 or fix_ns.size < 1:
        return None
    t0 = fix_ns[0]
    sel = (fix_ns <= t0 + np.int64(BARO_LEVEL_WINDOW_S * NS_PER_S)) & (fix_ns >= stamps_ns[0]) & (fix_ns <= stamps_ns[-1])
    if not sel.any():
        sel = (fix_ns >= stamps_ns[0]) & (fix_ns <= stamps_ns[-1])
        if not sel.any():
            return None
        sel = np.flatnonzero(sel)[:50]
    ref = stamps_ns[0]
    hb = np.interp((fix_ns[sel] - ref).astype(float), (stamps_ns - ref).astype(float), height)
    return float(np.median(hb - np.asarray(fix_up, float)[sel]))


def assemble(raw: RawLog, opts: LoadOptions) -> LoadedLog:
    """The :class:`LoadedLog` of ``raw`` (conversions listed in the module docstring).

    Raises:
        FormatError: no IMU, no GNSS fix (naming the file and what is missing).
    """
    from vgnav.geo import LocalFrame
    from vgnav.sensors.baro import BaroData
    from vgnav.sensors.gnss_vel import GnssVelData
    from vgnav.sensors.mag import MagData
    from vgnav.trajectory import Trajectory

    warn: list[str] = list(raw.warnings)
    imu, imu_info = _imu(raw, warn)
    origin, kind, origin_amsl, sep, _ = _origin(raw, warn)
    frame = LocalFrame.from_origin(origin)
    gn = raw.gnss
    assert gn is not None
    delay_ns = int(round(raw.gnss_delay_s * NS_PER_S))
    k = float(opts.fix_sigma_scale)

    # ---- fixes
    ok = np.asarray(gn.valid, bool) & _finite_rows(gn.lat, gn.lon, gn.alt_amsl)
    if (~ok).any():
        warn.append(f"GNSS {gn.source}: {int((~ok).sum())} of {ok.size} message(s) without a valid 3-D fix skipped")
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(np.asarray(gn.stamps_ns)[idx], kind="stable")]
    arrival = np.asarray(gn.stamps_ns, np.int64)[idx]
    capture = arrival - np.int64(delay_ns)
    h = _heights(gn, kind, sep)[idx]
    e, n, u = frame.to_enu(np.asarray(gn.lat, float)[idx], np.asarray(gn.lon, float)[idx], h)
    pos = np.column_stack([e, n, u]).reshape(-1, 3)
    sh = np.asarray(gn.sigma_h, float)[idx]
    sv = np.asarray(gn.sigma_v, float)[idx]
    fb = ~(np.isfinite(sh) & (sh > 0) & np.isfinite(sv) & (sv > 0))
    if fb.any():
        warn.append(f"GNSS {gn.source}: {int(fb.sum())} fix(es) without a usable accuracy: sigma "
                    f"{FALLBACK_SIGMA_H_M:g} m horizontal, {FALLBACK_SIGMA_V_M:g} m vertical assumed")
    sh = np.where(fb, FALLBACK_SIGMA_H_M, sh)
    sv = np.where(fb, FALLBACK_SIGMA_V_M, sv)
    sigma = np.clip(np.column_stack([sh, sh, sv]) * k, SIGMA_FLOOR_M, 1e5)
    fix = FixData(stamps_ns=capture, arrival_ns=arrival, position=pos, sigma=sigma)

    # ---- GNSS velocity and the GNSS track
    sensors: dict = {}
    v_track = np.full((idx.size, 3), np.nan)
    if gn.vel_ned is not None:
        vel = np.asarray(gn.vel_ned, float).reshape(-1, 3)[idx]
        vv = np.ones(idx.size, bool) if gn.vel_valid is None else np.asarray(gn.vel_valid, bool)[idx]
        vs = (np.full(idx.size, np.nan) if gn.vel_sigma is None else np.asarray(gn.vel_sigma, float)[idx])
        vok = vv & np.isfinite(vel).all(axis=1) & np.isfinite(vs) & (vs > 0)
        if vok.any():
            v_enu = ned_to_enu(vel[vok])
            sig = np.clip(np.repeat(vs[vok][:, None], 3, axis=1), VEL_SIGMA_FLOOR, 1e3)
            sensors["gnss_vel"] = GnssVelData(stamps_ns=capture[vok], arrival_ns=arrival[vok], v_enu=v_enu,
                                              sigma=sig)
            v_track[vok] = v_enu
        if (~vok).any():
            warn.append(f"GNSS velocity {gn.source}: {int((~vok).sum())} fix(es) without a valid velocity "
                        "and accuracy skipped")
    tkeep, _, _ = _strictly_increasing(capture)
    gnss_track = Trajectory(t=capture[tkeep] / NS_PER_S, p=pos[tkeep],
                            q_wxyz=np.tile([1.0, 0.0, 0.0, 0.0], (tkeep.size, 1)), v=v_track[tkeep])

    # ---- barometer
    baro_note = ""
    log_baro_level = None
    if raw.baro is not None and len(raw.baro.stamps_ns):
        b = raw.baro
        alt = np.asarray(b.altitude, float)
        if b.reference == "amsl":
            offset = -origin_amsl
            baro_note = (f"{b.source} AMSL minus the origin's AMSL altitude {origin_amsl:.3f} m")
        else:
            if b.home_amsl is None:
                offset = 0.0
                warn.append(f"baro {b.source}: relative to home, but the log gives no home altitude: taken "
                            "as relative to the origin (the barometer bias absorbs the difference)")
                baro_note = f"{b.source} (relative to home), home assumed at the origin"
            else:
                offset = float(b.home_amsl) - origin_amsl
                baro_note = (f"{b.source} (relative to home) plus home's AMSL altitude {b.home_amsl:.3f} m "
                             f"minus the origin's {origin_amsl:.3f} m")
        s = np.asarray(b.stamps_ns, np.int64)
        fin = np.isfinite(alt)
        keep, dup, back = _strictly_increasing(np.where(fin, s, np.iinfo(np.int64).min))
        keep = keep[fin[keep]]
        dropped = int(alt.size - keep.size)
        if dropped:
            warn.append(f"baro {b.source}: {dropped} sample(s) dropped (not finite, duplicate or backward stamps)")
        if keep.size:
            sb, hb = s[keep], alt[keep] + offset
            level = _baro_level(sb, hb, capture, pos[:, 2])
            if level is None:
                warn.append(f"baro {b.source}: no GNSS fix within its span to level it against: kept as converted")
            else:
                hb = hb - level
                baro_note += f", then {level:+.3f} m removed (its offset against the first fixes)"
            sensors["baro"] = BaroData(stamps_ns=sb, altitude=hb)
            log_baro_level = level

    # ---- magnetometer
    if raw.mag is not None and len(raw.mag.stamps_ns):
        m = raw.mag
        f = frd_to_flu(m.field_frd_ut)
        s = np.asarray(m.stamps_ns, np.int64)
        good = np.isfinite(f).all(axis=1) & (np.linalg.norm(np.nan_to_num(f, nan=np.inf), axis=1) <= MAG_MAX_UT)
        keep, _, _ = _strictly_increasing(np.where(good, s, np.iinfo(np.int64).min))
        keep = keep[good[keep]]
        if keep.size < s.size:
            warn.append(f"mag {m.source}: {int(s.size - keep.size)} sample(s) dropped (not finite, above "
                        f"{MAG_MAX_UT:g} uT, duplicate or backward stamps)")
        if keep.size:
            sensors["mag"] = MagData(stamps_ns=s[keep], field_body=f[keep], origin=origin)

    # ---- the autopilot's own estimate
    autopilot = None
    if raw.autopilot is not None and len(raw.autopilot.stamps_ns):
        autopilot = _autopilot_track(raw.autopilot, frame, sep if kind == "ellipsoidal" else None, warn)

    log = {"format": raw.format, "file": raw.path.name, "software": raw.software,
           "time": "ns since the autopilot booted (the log's clock)",
           "imu": raw.imu.source, "imu_rate_hz": imu_info["median_rate_hz"]}
    if raw.imu_stamp_note:
        log["imu_stamps"] = raw.imu_stamp_note
    log.update({"gnss": gn.source, "gnss_delay_s": float(raw.gnss_delay_s), "gnss_delay_from": raw.gnss_delay_from,
                "fix_sigma": f"{gn.sigma_source}, times {k:g}",
                "origin_height": kind, "origin_amsl_m": round(origin_amsl, 4)})
    if sep is not None:
        log["geoid_separation_m"] = round(float(sep), 4)
    if baro_note:
        log["baro"] = baro_note
    if log_baro_level is not None:
        log["baro_offset_removed_m"] = round(float(log_baro_level), 4)
    if "mag" in sensors:
        log["mag"] = f"{raw.mag.source}, body FRD -> FLU, uT"
    if "gnss_vel" in sensors:
        log["gnss_velocity"] = f"{gn.vel_source}, NED -> ENU (gnssvel0; used when asked)"
    if autopilot is not None:
        log["autopilot_track"] = f"{raw.autopilot.source} (autopilot.tum)"
    if raw.utc_at_boot_ns is not None:
        log["utc_at_boot_ns"] = int(raw.utc_at_boot_ns)
    log["instances"] = raw.instances
    log["warnings"] = list(warn)

    flight = Flight(name=raw.path.stem or raw.path.name, imu=imu, origin=origin, fix=fix, path=None,
                    extra={"log": log}, sensors=sensors)
    return LoadedLog(flight=flight, autopilot=autopilot, gnss_track=gnss_track, instances=raw.instances,
                     warnings=warn)


def _autopilot_track(ap: RawAutopilot, frame, sep: float | None, warn: list[str]):
    """The autopilot's NED estimate about its reference(s) as a Trajectory in ``frame``'s ENU.

    ``sep``: the geoid separation (ellipsoidal - AMSL) when the flight's heights are ellipsoidal
    (the autopilots' reference altitudes are AMSL)."""
    from vgnav.geo import LocalFrame
    from vgnav.trajectory import Trajectory

    s = np.asarray(ap.stamps_ns, np.int64)
    ned = np.asarray(ap.ned, float).reshape(-1, 3)
    ref = np.asarray(ap.ref_lla, float).reshape(-1, 3)
    q = np.asarray(ap.q_ned_frd, float).reshape(-1, 4)
    good = _finite_rows(ned, ref, q) & (np.linalg.norm(q, axis=1) > 0.5)
    keep, _, _ = _strictly_increasing(np.where(good, s, np.iinfo(np.int64).min))
    keep = keep[good[keep]]
    if keep.size == 0:
        warn.append(f"autopilot estimate {ap.source}: no usable sample")
        return None
    s, ned, ref, q = s[keep], ned[keep], ref[keep], q[keep]
    enu_local = ned_to_enu(ned)
    p = np.empty_like(enu_local)
    for r in np.unique(ref, axis=0):
        rows = np.all(ref == r, axis=1)
        h0 = float(r[2]) + (float(sep) if sep is not None else 0.0)
        lat, lon, hh = LocalFrame(float(r[0]), float(r[1]), h0).to_geodetic(
            enu_local[rows, 0], enu_local[rows, 1], enu_local[rows, 2])
        e, n, u = frame.to_enu(lat, lon, hh)
        p[rows] = np.column_stack([e, n, u])
    v = None
    if ap.vel_ned is not None:
        v = ned_to_enu(np.asarray(ap.vel_ned, float).reshape(-1, 3)[keep])
    qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    return Trajectory(t=s / NS_PER_S, p=p, q_wxyz=attitude_ned_frd_to_enu_flu(qn), v=v)
