"""ArduPilot DataFlash logs (``.bin``) through pymavlink's DFReader (imported when a log is read).

Messages read, both generations:

* stamps: ``TimeUS`` [us since boot] (4.x); 3.x logs stamp with ``TimeMS`` [ms since boot],
  and their GPS messages carry the boot time in ``T`` [ms] (``TimeMS`` there is GPS week time).
* instances: 4.0-style message names (``IMU``, ``IMU2``, ``IMU3``; ``GPS``/``GPS2``; ``GPA``/``GPA2``;
  ``BARO``/``BAR2``/``BAR3``; ``MAG``/``MAG2``/``MAG3``) or the instance field ``I`` of 4.1+ logs.
* ``IMU``: ``GyrX/Y/Z`` [rad/s], ``AccX/Y/Z`` [m/s^2], body FRD (filtered samples, not averages:
  stamped at ``TimeUS``).
* ``GPS``: ``Status`` >= 3 (3-D fix), ``Lat``/``Lng`` [deg], ``Alt`` [m AMSL; ArduPilot logs no
  ellipsoidal height, so the origin's height is AMSL], velocity from ``Spd`` [m/s], ``GCrs`` [deg]
  and ``VZ`` [m/s down]; ``GPA`` (same instance and stamp): ``HAcc``/``VAcc`` [m] as the fix sigma,
  ``SAcc`` [m/s] as the velocity sigma, ``VV`` (vertical velocity valid).
* ``BARO``: ``Alt`` [m] relative to the ground calibration at home: home's AMSL altitude
  (``ORGN`` type 1) is added before the flight's conversion.
* ``MAG``: ``MagX/Y/Z`` [milligauss, body FRD] -> uT (1 mG = 0.1 uT).
* the EKF's estimate: ``XKF1`` (EKF3) or ``NKF1`` (EKF2; ``EKF1`` in old logs) of core 0 as
  chosen by ``AHRS_EKF_TYPE``: ``PN PE PD`` [m] about the EKF origin (``ORGN`` type 0, AMSL),
  ``VN VE VD``, ``Roll Pitch Yaw`` [deg] (the attitude of the same core at the same stamp;
  ``ATT`` carries the same numbers for the primary core).

The GNSS delay defaults to the log's ``GPS_DELAY_MS`` (``GPS1_DELAY_MS``; ``..2`` for the
second receiver) when set, else 0.2 s (ArduPilot's generic GPS backend lag; its u-blox driver
uses 0.12-0.22 s).
"""

from __future__ import annotations

import contextlib
import io
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.loaders.base import DATAFLASH_MAGIC, LoadedLog, LoadOptions, import_optional
from vgnav.loaders.common import (RawAutopilot, RawBaro, RawGnss, RawImu, RawLog, RawMag, assemble,
                                  euler_ned_to_quat, instance_entry, mark_loaded)

#: ArduPilot's lag of a GPS backend without its own figure [s] (AP_GPS_Backend::get_lag).
ARDUPILOT_GNSS_DELAY_S = 0.2
#: GPS time (1980-01-06) as UNIX seconds, and GPS - UTC since 2017-01-01 [s].
GPS_EPOCH_UNIX_S = 315_964_800
GPS_UTC_LEAP_S = 18

FAMILIES = {"imu": ("IMU", "IMU2", "IMU3"), "gnss": ("GPS", "GPS2"), "gpa": ("GPA", "GPA2"),
            "baro": ("BARO", "BAR2", "BAR3"), "mag": ("MAG", "MAG2", "MAG3")}
EKF_TYPES = ("XKF1", "NKF1", "EKF1")
OTHER = ("ORGN", "PARM", "MSG")


class DataFlashLoader:
    """ArduPilot ``.bin`` logs."""

    name = "ardupilot-dataflash"
    suffixes = (".bin",)

    def sniff(self, path: Path, head: bytes) -> bool:
        return head.startswith(DATAFLASH_MAGIC)

    def load(self, path: Path, opts: LoadOptions) -> LoadedLog:
        return assemble(read_raw(path, opts), opts)


def _boot_ns(kind: str, rec: dict) -> int | None:
    """A message's boot-relative stamp [ns] (see the module docstring for the generations)."""
    if "TimeUS" in rec:
        return int(rec["TimeUS"]) * 1000
    if kind == "gnss" and "T" in rec:
        return int(rec["T"]) * 1_000_000
    if "TimeMS" in rec:
        return int(rec["TimeMS"]) * 1_000_000
    return None


def _instance(name: str, rec: dict) -> int:
    if "I" in rec:
        return int(rec["I"])
    m = re.search(r"(\d)$", name)
    return int(m.group(1)) - 1 if m else 0


def _read_messages(path: Path) -> tuple[dict, dict, list]:
    """``({family: {instance: [records]}}, params, [(type, record) of ORGN/MSG/EKF])``."""
    with open(path, "rb") as fh:
        head = fh.read(16)
    if not head.startswith(DATAFLASH_MAGIC):
        raise FormatError(path, f"not an ArduPilot DataFlash log (first bytes {head[:8]!r}, expected the "
                                f"FMT message {DATAFLASH_MAGIC!r})")
    mavutil = import_optional("pymavlink.mavutil", path, "ArduPilot DataFlash logs (.bin)")
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            mlog = mavutil.mavlink_connection(str(path))
    except Exception as exc:
        raise FormatError(path, f"cannot parse the DataFlash log ({type(exc).__name__}: {exc})") from None
    fam_of = {n: f for f, names in FAMILIES.items() for n in names}
    wanted = [n for n in (*fam_of, *EKF_TYPES, *OTHER) if n in getattr(mlog, "name_to_id", {n: 0})]
    fam: dict = defaultdict(lambda: defaultdict(list))
    params: dict = {}
    misc: list = []
    try:
        with contextlib.redirect_stdout(out):
            while True:
                msg = mlog.recv_match(type=wanted)
                if msg is None:
                    break
                t = msg.get_type()
                rec = {k: getattr(msg, k) for k in msg._fieldnames}
                if t in fam_of:
                    fam[fam_of[t]][_instance(t, rec)].append(rec)
                elif t == "PARM":
                    params[str(rec.get("Name"))] = rec.get("Value")
                else:
                    misc.append((t, rec))
    except Exception as exc:
        raise FormatError(path, f"cannot parse the DataFlash log ({type(exc).__name__}: {exc})") from None
    return fam, params, misc


def read_raw(path: Path, opts: LoadOptions) -> RawLog:
    """Parse ``path`` into a :class:`RawLog` (frames as logged; conversions in :func:`assemble`)."""
    fam, params, misc = _read_messages(path)
    warn: list[str] = []
    instances: dict[str, list[dict]] = {"imu": [], "gnss": [], "baro": [], "mag": [], "autopilot": []}
    names = {"imu": "IMU", "gnss": "GPS", "baro": "BARO", "mag": "MAG"}
    for kind in ("imu", "gnss", "baro", "mag"):
        for inst, recs in sorted(fam.get(kind, {}).items()):
            s = [_boot_ns(kind, r) for r in recs]
            s = np.array([x for x in s if x is not None], np.int64)
            instances[kind].append(instance_entry(inst, f"{names[kind]}[{inst}]", s))

    imu = _imu(path, fam.get("imu", {}), opts.imu_instance)
    if imu is not None:
        mark_loaded(instances, "imu", opts.imu_instance, "IMU")
    gnss, utc = _gnss(path, fam.get("gnss", {}), fam.get("gpa", {}), opts.gnss_instance)
    if gnss is not None:
        mark_loaded(instances, "gnss", opts.gnss_instance, "GPS")
    home = next((r for t, r in misc if t == "ORGN" and int(r.get("Type", -1)) == 1), None)
    baro = _baro(fam.get("baro", {}), home)
    if baro is not None:
        mark_loaded(instances, "baro", 0, "BARO")
    mag = _mag(fam.get("mag", {}))
    if mag is not None:
        mark_loaded(instances, "mag", 0, "MAG")
    autopilot = _autopilot(misc, params, warn, instances)

    suffix = "" if opts.gnss_instance == 0 else str(opts.gnss_instance + 1)
    delay_param = next((p for p in (f"GPS_DELAY_MS{suffix}", f"GPS{opts.gnss_instance + 1}_DELAY_MS")
                        if p in params), None)
    if opts.gnss_delay_s is not None:
        delay, delay_from = float(opts.gnss_delay_s), "--gnss-delay"
    elif delay_param is not None and float(params[delay_param]) > 0:
        delay, delay_from = float(params[delay_param]) / 1000.0, f"parameter {delay_param}"
    else:
        delay = ARDUPILOT_GNSS_DELAY_S
        delay_from = (f"ArduPilot's generic GPS lag ({delay_param} = 0: the driver's own)" if delay_param
                      else "ArduPilot's generic GPS lag")
    software = next((str(r.get("Message")) for t, r in misc
                     if t == "MSG" and re.match(r"^(Ardu|APM|Blimp|Rover|AntennaTracker)", str(r.get("Message")))),
                    "ArduPilot (version not logged)")
    return RawLog(path=path, format="ardupilot-dataflash", software=software, imu=imu, gnss=gnss, baro=baro,
                  mag=mag, autopilot=autopilot, instances=instances, gnss_delay_s=delay, gnss_delay_from=delay_from,
                  imu_stamp_note="IMU TimeUS (filtered samples)", utc_at_boot_ns=utc, warnings=warn)


def _no_instance(path: Path, flag: str, what: str, n: int, have: dict) -> VgnavError:
    listed = ", ".join(str(k) for k in sorted(have)) or "none"
    return VgnavError(f"{path}: {flag} {n}: the log has no {what} instance {n} (instances: {listed})")


def _columns(kind: str, recs: list, fields: tuple[str, ...]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Stamps [ns] and float columns of the records that have a stamp (missing fields: NaN)."""
    s, cols = [], [[] for _ in fields]
    for r in recs:
        t = _boot_ns(kind, r)
        if t is None:
            continue
        s.append(t)
        for c, f in zip(cols, fields):
            v = r.get(f)
            c.append(np.nan if v is None else float(v))
    return np.array(s, np.int64), [np.array(c, float) for c in cols]


def _imu(path: Path, have: dict, n: int) -> RawImu | None:
    if not have:
        return None
    if n not in have:
        raise _no_instance(path, "--imu-instance", "IMU", n, have)
    s, c = _columns("imu", have[n], ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"))
    return RawImu(f"IMU[{n}]", s, np.column_stack(c[:3]), np.column_stack(c[3:]))


def _gnss(path: Path, have: dict, gpa: dict, n: int) -> tuple[RawGnss | None, int | None]:
    if not have:
        return None, None
    if n not in have:
        raise _no_instance(path, "--gnss-instance", "GPS", n, have)
    recs = have[n]
    s, (status, lat, lon, alt, spd, crs, vz, week, gms) = _columns(
        "gnss", recs, ("Status", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ", "GWk", "GMS"))
    if np.all(np.isnan(week)):  # 3.x: Week, and TimeMS is GPS week time
        week = _columns("gnss", recs, ("Week",))[1][0]
        gms = _columns("gnss", recs, ("TimeMS",))[1][0]
    by_time = {}
    for r in gpa.get(n, []):
        t = _boot_ns("gnss", r)
        if t is not None:
            by_time[t] = r
    hacc, vacc, sacc, vv = (np.full(s.size, np.nan) for _ in range(4))
    for i, t in enumerate(s.tolist()):
        r = by_time.get(t)
        if r is not None:
            hacc[i], vacc[i], sacc[i] = (float(r.get(k, np.nan)) for k in ("HAcc", "VAcc", "SAcc"))
            vv[i] = float(r.get("VV", 1))
    crs_r = np.radians(crs)
    vel = np.column_stack([spd * np.cos(crs_r), spd * np.sin(crs_r), vz])
    vel_valid = (vv != 0) if by_time else np.zeros(s.size, bool)
    src = f"GPA[{n}] HAcc (E, N), VAcc (U)" if by_time else "none logged (no GPA)"
    utc = None
    ok = (status >= 3) & np.isfinite(week) & (week > 0) & np.isfinite(gms)
    if ok.any():
        utc_ns = ((GPS_EPOCH_UNIX_S - GPS_UTC_LEAP_S + week[ok] * 604800.0) * 1e9 + gms[ok] * 1e6)
        utc = int(np.median(utc_ns - s[ok].astype(float)))
    raw = RawGnss(source=f"GPS[{n}]", stamps_ns=s, valid=status >= 3, lat=lat, lon=lon, alt_amsl=alt,
                  alt_ellipsoid=None, sigma_h=hacc, sigma_v=vacc, sigma_source=src, vel_ned=vel,
                  vel_valid=vel_valid, vel_sigma=sacc,
                  vel_source=f"GPS[{n}] Spd/GCrs/VZ, sigma GPA[{n}] SAcc (where VV)")
    return raw, utc


def _baro(have: dict, home: dict | None) -> RawBaro | None:
    if 0 not in have:
        return None
    s, (alt,) = _columns("baro", have[0], ("Alt",))
    return RawBaro("BARO[0].Alt", s, alt, reference="home",
                   home_amsl=None if home is None else float(home.get("Alt")))


def _mag(have: dict) -> RawMag | None:
    if 0 not in have:
        return None
    s, c = _columns("mag", have[0], ("MagX", "MagY", "MagZ"))
    return RawMag("MAG[0] (milligauss)", s, np.column_stack(c) * 0.1)


def _autopilot(misc: list, params: dict, warn: list[str], instances: dict) -> RawAutopilot | None:
    by_type: dict = defaultdict(list)
    for t, r in misc:
        if t in EKF_TYPES:
            if int(r.get("C", 0)) == 0:  # core 0 (4.1+ logs); 4.0's NKF1 is core 0 already
                by_type[t].append(r)
    for t in EKF_TYPES:
        if by_type.get(t):
            s = np.array([x for x in (_boot_ns("ekf", r) for r in by_type[t]) if x is not None], np.int64)
            instances["autopilot"].append(instance_entry(0, f"{t}[core 0]", s))
    ekf = int(float(params.get("AHRS_EKF_TYPE", 0) or 0))
    order = {3: ("XKF1", "NKF1", "EKF1"), 2: ("NKF1", "XKF1", "EKF1")}.get(ekf, EKF_TYPES)
    t = next((x for x in order if by_type.get(x)), None)
    if t is None:
        return None
    origins = [(_boot_ns("ekf", r) or 0, r) for tt, r in misc if tt == "ORGN" and int(r.get("Type", -1)) == 0]
    if not origins:
        warn.append(f"autopilot estimate: {t} without an EKF origin (ORGN type 0) in the log: not loaded")
        return None
    origins.sort(key=lambda x: x[0])
    o_t = np.array([x[0] for x in origins], np.int64)
    o_lla = np.array([[float(r["Lat"]), float(r["Lng"]), float(r["Alt"])] for _, r in origins])
    s, (pn, pe, pd, vn, ve, vd, roll, pitch, yaw) = _columns(
        "ekf", by_type[t], ("PN", "PE", "PD", "VN", "VE", "VD", "Roll", "Pitch", "Yaw"))
    k = np.clip(np.searchsorted(o_t, s, side="right") - 1, 0, len(origins) - 1)
    mark_loaded(instances, "autopilot", 0, t)
    return RawAutopilot(f"{t}[core 0] about ORGN type 0", s, np.column_stack([pn, pe, pd]), o_lla[k],
                        euler_ned_to_quat(roll, pitch, yaw), vel_ned=np.column_stack([vn, ve, vd]))
