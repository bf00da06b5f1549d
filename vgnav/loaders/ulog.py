"""PX4 ULog (``.ulg``) files through pyulog (imported when a log is read).

Topics read (both field generations: PX4 <= 1.13 and >= 1.14):

=========================  ==================================================================
``sensor_combined``        IMU, body FRD: ``gyro_rad[3]`` [rad/s] and ``accelerometer_m_s2[3]``
                           are *averages* over ``gyro_integral_dt`` / ``accelerometer_integral_dt``
                           [us] ending at ``timestamp`` (PX4's integrator: ``timestamp`` is the
                           last raw sample's). Each sample is stamped at the *start* of its
                           interval, ``timestamp - gyro_integral_dt``, so vgnav's zero-order hold
                           (a sample holds until the next one) reproduces the integral.
``vehicle_gps_position``   GNSS (``sensor_gps`` when the log has no ``vehicle_gps_position``):
                           ``lat``/``lon`` [1e-7 deg], ``alt``/``alt_ellipsoid`` [mm] or
                           ``latitude_deg``/``longitude_deg``, ``altitude_msl_m``/
                           ``altitude_ellipsoid_m``; ``eph``/``epv`` [m] as sigma; ``fix_type``
                           >= 3; velocity ``vel_n_m_s``/``vel_e_m_s``/``vel_d_m_s`` with
                           ``s_variance_m_s`` (a speed accuracy [m/s], despite its name) when
                           ``vel_ned_valid``; ``time_utc_usec`` gives the UTC time of boot.
``vehicle_air_data``       barometer ``baro_alt_meter`` [m AMSL].
``vehicle_magnetometer``   ``magnetometer_ga[3]`` [gauss, body FRD] -> uT (1 G = 100 uT).
``vehicle_local_position`` EKF2's estimate: ``x y z`` NED [m] about ``ref_lat``/``ref_lon``/
                           ``ref_alt`` (AMSL), only where ``xy_global`` and ``z_global``;
``vehicle_attitude``       with ``q[4]`` (wxyz, NED <- FRD) interpolated at its stamps.
=========================  ==================================================================

Stamps: ``timestamp`` (``timestamp_sample`` where the topic has it: air data, magnetometer,
local position, attitude) in us since boot -> ns. The GNSS delay defaults to the log's
``EKF2_GPS_DELAY`` parameter (0.11 s when absent).

A file that ends inside a message (cut short) is refused, naming the byte where the last
message should end.
"""

from __future__ import annotations

import contextlib
import io
import mmap
from pathlib import Path

import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.loaders.base import ULOG_MAGIC, LoadedLog, LoadOptions, import_optional
from vgnav.loaders.common import (RawAutopilot, RawBaro, RawGnss, RawImu, RawLog, RawMag, assemble,
                                  instance_entry, mark_loaded, us_to_ns)

#: PX4's EKF2_GPS_DELAY default [s], used when the log has no such parameter.
PX4_GNSS_DELAY_S = 0.11
#: ``accelerometer_timestamp_relative`` of an invalid accelerometer sample.
RELATIVE_TIMESTAMP_INVALID = 2147483647

TOPICS = ("sensor_combined", "vehicle_gps_position", "sensor_gps", "vehicle_air_data", "vehicle_magnetometer",
          "vehicle_local_position", "vehicle_attitude", "vehicle_imu", "sensor_accel", "sensor_gyro",
          "sensor_baro", "sensor_mag")


class ULogLoader:
    """PX4 ``.ulg`` logs."""

    name = "px4-ulog"
    suffixes = (".ulg",)

    def sniff(self, path: Path, head: bytes) -> bool:
        return head.startswith(ULOG_MAGIC)

    def load(self, path: Path, opts: LoadOptions) -> LoadedLog:
        return assemble(read_raw(path, opts), opts)


def truncation(path: Path) -> tuple[int, int, int] | None:
    """Where the file is cut inside a message: ``(offset, bytes needed, bytes present)``, or None.

    Walks the ULog message framing (``uint16 size, uint8 type, payload``) from the 16-byte
    header to the end of the file; a log that ends exactly between two messages passes.
    """
    with open(path, "rb") as fh:
        size = fh.seek(0, 2)
        if size <= 16:
            return (16, 3, max(size - 16, 0)) if size < 16 else None
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            pos, n = 16, size
            while pos + 3 <= n:
                end = pos + 3 + (buf[pos] | (buf[pos + 1] << 8))
                if end > n:
                    return pos, end - pos, n - pos
                pos = end
            return None if pos == n else (pos, 3, n - pos)


def _float(a: np.ndarray) -> np.ndarray:
    """A logged column as float64; float32 values become the shortest decimal that reads back as
    the same float32 (0.165, not 0.16500000655651093), so written files stay readable."""
    a = np.asarray(a)
    if a.dtype == np.float32:
        return a.astype(str).astype(np.float64)
    return a.astype(np.float64)


def _field(d: dict, *names: str) -> np.ndarray | None:
    for nm in names:
        if nm in d:
            return np.asarray(d[nm])
    return None


def _vec(d: dict, base: str) -> np.ndarray:
    return np.column_stack([_float(d[f"{base}[{i}]"]) for i in range(3)])


def _stamp(d: dict) -> np.ndarray:
    s = _field(d, "timestamp_sample")
    if s is None or not np.any(np.asarray(s) > 0):
        s = d["timestamp"]
    return us_to_ns(s)


def _software(u) -> str:
    info = u.msg_info_dict
    rel = info.get("ver_sw_release")
    ver = ""
    if isinstance(rel, int) and rel > 0:
        ver = f"v{(rel >> 24) & 0xFF}.{(rel >> 16) & 0xFF}.{(rel >> 8) & 0xFF}"
    sha = str(info.get("ver_sw", ""))[:8]
    hw = str(info.get("ver_hw", "")) or "unknown hardware"
    return f"PX4 {ver or sha or '?'}{' (' + sha + ')' if ver and sha else ''} on {hw}"


def read_raw(path: Path, opts: LoadOptions) -> RawLog:
    """Parse ``path`` into a :class:`RawLog` (frames as logged; conversions in :func:`assemble`)."""
    with open(path, "rb") as fh:
        head = fh.read(16)
    if not head.startswith(ULOG_MAGIC):
        raise FormatError(path, f"not a ULog file (first bytes {head[:8]!r}, expected {ULOG_MAGIC!r})")
    pyulog = import_optional("pyulog", path, "PX4 logs (.ulg)")
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):  # pyulog prints its corruption notices
            u = pyulog.ULog(str(path), list(TOPICS))
    except Exception as exc:  # pyulog raises bare struct/Index/Value errors on broken files
        raise FormatError(path, f"cannot parse the ULog file ({type(exc).__name__}: {exc})") from None
    warn: list[str] = []
    if getattr(u, "file_corruption", False):
        warn.append("pyulog found corrupt bytes in the log and skipped them")
    else:
        cut = truncation(path)
        if cut is not None:
            off, need, have = cut
            raise FormatError(path, f"truncated: the log ends inside a message (the message at byte {off} needs "
                                    f"{need} bytes, the file has {have} more); the file was cut short, copy it whole")

    by_topic: dict[str, dict[int, dict]] = {}
    for d in u.data_list:
        by_topic.setdefault(d.name, {})[int(d.multi_id)] = d.data
    instances: dict[str, list[dict]] = {"imu": [], "gnss": [], "baro": [], "mag": [], "autopilot": []}

    def listing(kind: str, topic: str, selectable: bool, note: str = "") -> None:
        for mid, d in sorted(by_topic.get(topic, {}).items()):
            instances[kind].append(instance_entry(mid if selectable else None, f"{topic}[{mid}]", _stamp(d),
                                                  note=note))

    listing("imu", "sensor_combined", True)
    for t in ("vehicle_imu", "sensor_gyro", "sensor_accel"):
        listing("imu", t, False, "per-sensor topic, not loaded (vgnav reads sensor_combined)")
    gnss_topic = "vehicle_gps_position" if "vehicle_gps_position" in by_topic else "sensor_gps"
    listing("gnss", gnss_topic, True)
    if gnss_topic == "vehicle_gps_position":
        listing("gnss", "sensor_gps", False, "per-receiver topic, not loaded (vgnav reads vehicle_gps_position)")
    listing("baro", "vehicle_air_data", True)
    listing("baro", "sensor_baro", False, "raw topic, not loaded (vgnav reads vehicle_air_data)")
    listing("mag", "vehicle_magnetometer", True)
    listing("mag", "sensor_mag", False, "raw topic, not loaded (vgnav reads vehicle_magnetometer)")
    listing("autopilot", "vehicle_local_position", True)
    listing("autopilot", "vehicle_attitude", True)

    imu = _imu(path, by_topic, opts.imu_instance, warn)
    if imu is not None:
        mark_loaded(instances, "imu", opts.imu_instance, "sensor_combined")
    gnss, utc = _gnss(path, by_topic, gnss_topic, opts.gnss_instance)
    if gnss is not None:
        mark_loaded(instances, "gnss", opts.gnss_instance, gnss_topic)
    baro = mag = None
    if 0 in by_topic.get("vehicle_air_data", {}):
        d = by_topic["vehicle_air_data"][0]
        if "baro_alt_meter" in d:
            baro = RawBaro("vehicle_air_data[0].baro_alt_meter", _stamp(d), _float(d["baro_alt_meter"]),
                           reference="amsl")
            mark_loaded(instances, "baro", 0, "vehicle_air_data")
    if 0 in by_topic.get("vehicle_magnetometer", {}):
        d = by_topic["vehicle_magnetometer"][0]
        if "magnetometer_ga[0]" in d:
            mag = RawMag("vehicle_magnetometer[0]", _stamp(d), _vec(d, "magnetometer_ga") * 100.0)
            mark_loaded(instances, "mag", 0, "vehicle_magnetometer")
    autopilot = _autopilot(by_topic, warn)
    if autopilot is not None:
        mark_loaded(instances, "autopilot", 0, "vehicle_local_position")
        mark_loaded(instances, "autopilot", 0, "vehicle_attitude")

    if opts.gnss_delay_s is not None:
        delay, delay_from = float(opts.gnss_delay_s), "--gnss-delay"
    elif "EKF2_GPS_DELAY" in u.initial_parameters:
        delay, delay_from = float(u.initial_parameters["EKF2_GPS_DELAY"]) / 1000.0, "parameter EKF2_GPS_DELAY"
    else:
        delay, delay_from = PX4_GNSS_DELAY_S, "PX4's EKF2_GPS_DELAY default"
    return RawLog(path=path, format="px4-ulog", software=_software(u), imu=imu, gnss=gnss, baro=baro, mag=mag,
                  autopilot=autopilot, instances=instances, gnss_delay_s=delay, gnss_delay_from=delay_from,
                  imu_stamp_note="sensor_combined timestamp - gyro_integral_dt (start of each averaged interval)",
                  utc_at_boot_ns=utc, warnings=warn)


def _no_instance(path: Path, flag: str, topic: str, n: int, have: dict) -> VgnavError:
    listed = ", ".join(str(k) for k in sorted(have)) or "none"
    return VgnavError(f"{path}: {flag} {n}: the log has no {topic} instance {n} (instances: {listed})")


def _imu(path: Path, by_topic: dict, n: int, warn: list[str]) -> RawImu | None:
    have = by_topic.get("sensor_combined", {})
    if not have:
        return None
    if n not in have:
        raise _no_instance(path, "--imu-instance", "sensor_combined", n, have)
    d = have[n]
    if "gyro_rad[0]" not in d or "accelerometer_m_s2[0]" not in d:
        raise FormatError(path, f"sensor_combined[{n}] has no gyro_rad / accelerometer_m_s2 fields")
    t = us_to_ns(d["timestamp"])
    dt = _field(d, "gyro_integral_dt")
    dt_ns = None
    if dt is not None:
        dt = np.asarray(dt)
        if np.issubdtype(dt.dtype, np.floating) and np.nanmedian(dt) < 1.0:  # PX4 <= 1.6: seconds
            dt_ns = np.round(dt.astype(float) * 1e9).astype(np.int64)
        else:
            dt_ns = us_to_ns(dt)
        dt_ns = np.where(dt_ns > 0, dt_ns, 0)
        t = t - dt_ns
    g, a = _vec(d, "gyro_rad"), _vec(d, "accelerometer_m_s2")
    rel = _field(d, "accelerometer_timestamp_relative")
    if rel is not None:
        bad = np.asarray(rel, np.int64) == RELATIVE_TIMESTAMP_INVALID
        if bad.any():
            warn.append(f"IMU sensor_combined[{n}]: {int(bad.sum())} sample(s) without a valid accelerometer dropped")
            keep = ~bad
            t, g, a = t[keep], g[keep], a[keep]
            dt_ns = dt_ns[keep] if dt_ns is not None else None
    return RawImu(f"sensor_combined[{n}]", t, g, a, averaged_over_ns=dt_ns)


def _gnss(path: Path, by_topic: dict, topic: str, n: int) -> tuple[RawGnss | None, int | None]:
    have = by_topic.get(topic, {})
    if not have:
        return None, None
    if n not in have:
        raise _no_instance(path, "--gnss-instance", topic, n, have)
    d = have[n]
    stamps = us_to_ns(d["timestamp"])
    if "latitude_deg" in d:  # PX4 >= 1.14
        lat = np.asarray(d["latitude_deg"], float)
        lon = np.asarray(d["longitude_deg"], float)
        amsl = np.asarray(d["altitude_msl_m"], float)
        ell = _field(d, "altitude_ellipsoid_m")
        ell = None if ell is None else np.asarray(ell, float)
    elif "lat" in d:
        lat = np.asarray(d["lat"], float) / 1e7
        lon = np.asarray(d["lon"], float) / 1e7
        amsl = np.asarray(d["alt"], float) / 1e3
        ell = _field(d, "alt_ellipsoid")
        ell = None if ell is None else np.asarray(ell, float) / 1e3
    else:
        raise FormatError(path, f"{topic}[{n}] has neither lat/lon nor latitude_deg/longitude_deg fields")
    fix_type = _field(d, "fix_type")
    valid = (np.asarray(fix_type) >= 3) if fix_type is not None else np.ones(stamps.size, bool)
    valid &= ~((lat == 0.0) & (lon == 0.0))
    eph = _field(d, "eph")
    epv = _field(d, "epv")
    nan = np.full(stamps.size, np.nan)
    vel = vel_valid = vel_sigma = None
    if "vel_n_m_s" in d:
        vel = np.column_stack([_float(d[k]) for k in ("vel_n_m_s", "vel_e_m_s", "vel_d_m_s")])
        vv = _field(d, "vel_ned_valid")
        vel_valid = np.ones(stamps.size, bool) if vv is None else np.asarray(vv).astype(bool)
        sv = _field(d, "s_variance_m_s")
        vel_sigma = nan if sv is None else _float(sv)
    utc = None
    tu = _field(d, "time_utc_usec")
    if tu is not None:
        tu = np.asarray(tu, np.int64)
        ok = tu > 0
        if ok.any():
            utc = int(np.median(tu[ok] * 1000 - np.asarray(d["timestamp"], np.int64)[ok] * 1000))
    raw = RawGnss(source=f"{topic}[{n}]", stamps_ns=stamps, valid=valid, lat=lat, lon=lon, alt_amsl=amsl,
                  alt_ellipsoid=ell, sigma_h=nan if eph is None else _float(eph),
                  sigma_v=nan if epv is None else _float(epv), sigma_source="eph (E, N), epv (U)",
                  vel_ned=vel, vel_valid=vel_valid, vel_sigma=vel_sigma,
                  vel_source=f"{topic}[{n}] vel_n/e/d_m_s, sigma s_variance_m_s")
    return raw, utc


def _autopilot(by_topic: dict, warn: list[str]) -> RawAutopilot | None:
    lp = by_topic.get("vehicle_local_position", {}).get(0)
    att = by_topic.get("vehicle_attitude", {}).get(0)
    if lp is None:
        return None
    if att is None or "q[0]" not in att:
        warn.append("autopilot estimate: vehicle_local_position without vehicle_attitude: not loaded")
        return None
    ok = np.ones(len(lp["timestamp"]), bool)
    for k in ("xy_valid", "z_valid", "xy_global", "z_global"):
        if k in lp:
            ok &= np.asarray(lp[k]).astype(bool)
    if not ok.any():
        warn.append("autopilot estimate: EKF2's vehicle_local_position has no global reference (xy_global / "
                    "z_global never set, e.g. no GNSS fusion): not loaded")
        return None
    from scipy.spatial.transform import Rotation, Slerp

    s = _stamp(lp)[ok]
    ned = np.column_stack([np.asarray(lp[k], float)[ok] for k in ("x", "y", "z")])
    ref = np.column_stack([np.asarray(lp["ref_lat"], float)[ok], np.asarray(lp["ref_lon"], float)[ok],
                           _float(lp["ref_alt"])[ok]])
    vel = None
    if "vx" in lp:
        vel = np.column_stack([np.asarray(lp[k], float)[ok] for k in ("vx", "vy", "vz")])
    ta = _stamp(att)
    q = np.column_stack([np.asarray(att[f"q[{i}]"], float) for i in range(4)])
    order = np.argsort(ta, kind="stable")
    ta, q = ta[order], q[order]
    uniq = np.concatenate([[True], np.diff(ta) > 0])
    ta, q = ta[uniq], q[uniq]
    good = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
    ta, q = ta[good], q[good]
    if ta.size < 2:
        warn.append("autopilot estimate: vehicle_attitude has fewer than 2 usable samples: not loaded")
        return None
    inside = (s >= ta[0]) & (s <= ta[-1])
    if not inside.all():
        s, ned, ref = s[inside], ned[inside], ref[inside]
        vel = vel[inside] if vel is not None else None
    if s.size == 0:
        return None
    tq = (ta - ta[0]) / 1e9
    slerp = Slerp(tq, Rotation.from_quat(q[:, [1, 2, 3, 0]]))
    qi = slerp((s - ta[0]) / 1e9).as_quat()[:, [3, 0, 1, 2]]
    return RawAutopilot("vehicle_local_position[0] + vehicle_attitude[0]", s, ned, ref, qi, vel_ned=vel)
