"""Read a flight directory (EuRoC/ASL layout, extended) into a :class:`~vgnav.flight.Flight`.

Layout (see docs/flight-format.md)::

    FLIGHT/flight.yaml                          optional: name, origin, extra keys
    FLIGHT/mav0/imu0/{data.csv, sensor.yaml}    required
    FLIGHT/mav0/cam0/{data.csv, sensor.yaml, data/*.png}
    FLIGHT/mav0/<sensor>/data.csv [+ sensor.yaml]  each registered plug-in (vgnav.sensors), e.g. baro0
    FLIGHT/mav0/fix0/data.csv
    FLIGHT/mav0/state_groundtruth_estimate0/data.csv
    FLIGHT/landmarks.csv

Plain EuRoC MAV sequences load unchanged; sensors vgnav does not use (cam1,
leica0, body.yaml, ...) are ignored. Every problem raises
:class:`~vgnav.errors.FormatError` (file, line, field) or, for a missing
required file, :class:`~vgnav.errors.VgnavError`.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath

import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.flight import (CameraData, CameraInfo, FixData, Flight, GroundTruth, ImuData,
                          Landmarks)
from vgnav.io.csvio import (Column, Kind, StampOrder, Table, check_not_before, check_positive,
                            check_range, check_unique, read_table)
from vgnav.io.sensor_yaml import read_camera_yaml, read_flight_yaml, read_imu_yaml
from vgnav.sensors import PLUGINS

# Relative paths inside a flight directory.
FLIGHT_YAML = "flight.yaml"
LANDMARKS_CSV = "landmarks.csv"
IMU_DIR = "mav0/imu0"
CAM_DIR = "mav0/cam0"
FIX_DIR = "mav0/fix0"
GT_DIR = "mav0/state_groundtruth_estimate0"

_S = Kind.STAMP
_F = Kind.FLOAT
_T = Kind.TEXT

#: Columns of each CSV (canonical names with units; headers are matched loosely).
IMU_COLUMNS = (Column("timestamp [ns]", _S),
               Column("w_RS_S_x [rad s^-1]"), Column("w_RS_S_y [rad s^-1]"),
               Column("w_RS_S_z [rad s^-1]"),
               Column("a_RS_S_x [m s^-2]"), Column("a_RS_S_y [m s^-2]"),
               Column("a_RS_S_z [m s^-2]"))
CAM_COLUMNS = (Column("timestamp [ns]", _S), Column("filename", _T))
FIX_COLUMNS = (Column("timestamp [ns]", _S), Column("arrival_timestamp [ns]", _S),
               Column("p_x [m]"), Column("p_y [m]"), Column("p_z [m]"),
               Column("sigma_x [m]"), Column("sigma_y [m]"), Column("sigma_z [m]"))
GT_COLUMNS = (Column("timestamp", _S),
              Column("p_RS_R_x [m]"), Column("p_RS_R_y [m]"), Column("p_RS_R_z [m]"),
              Column("q_RS_w []"), Column("q_RS_x []"), Column("q_RS_y []"), Column("q_RS_z []"),
              Column("v_RS_R_x [m s^-1]"), Column("v_RS_R_y [m s^-1]"),
              Column("v_RS_R_z [m s^-1]"),
              Column("b_w_RS_S_x [rad s^-1]"), Column("b_w_RS_S_y [rad s^-1]"),
              Column("b_w_RS_S_z [rad s^-1]"),
              Column("b_a_RS_S_x [m s^-2]"), Column("b_a_RS_S_y [m s^-2]"),
              Column("b_a_RS_S_z [m s^-2]"))
LANDMARK_COLUMNS = (Column("name", _T), Column("lat"), Column("lon"), Column("alt"))

#: Largest accepted | |q| - 1 | of a ground-truth quaternion (EuRoC prints 6 decimals).
QUAT_NORM_TOL = 1e-3


def _table(path: str | Path, columns: tuple[Column, ...], order: StampOrder = StampOrder.STRICT,
           allow_empty: bool = False, any_order: bool = False) -> Table:
    return read_table(path, columns, order=order, allow_empty=allow_empty, any_order=any_order)


# ------------------------------------------------------------ per-file readers


#: Largest possible angular rate [rad/s] (about 160 rev/s): a sample beyond it is impossible.
IMU_GYRO_MAX = 1.0e3
#: Largest possible specific force [m/s^2] (about 1000 g): a sample beyond it is impossible.
IMU_ACCEL_MAX = 1.0e4
#: Largest fraction of impossible IMU samples a file may hold; beyond it the file is an error.
IMU_IMPOSSIBLE_MAX_FRACTION = 0.10
#: Factor by which the median IMU sample rate may differ from sensor.yaml's rate_hz
#: before the file is refused (a factor 1000 means microsecond stamps, 1e9 seconds).
IMU_RATE_MISMATCH_FACTOR = 20.0


def impossible_imu_rows(gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Which IMU samples are physically impossible.

    A sample is impossible when any of its six values is non-finite (nan, inf, or a
    number such as 1e400 that overflows a double), when ``|gyro| > IMU_GYRO_MAX``
    (1e3 rad/s) or when ``|accel| > IMU_ACCEL_MAX`` (1e4 m/s^2); the norms are computed
    without overflow, so 1e300 is flagged, not a crash.

    :func:`read_imu_csv` returns such samples (it refuses the file only when more than
    :data:`IMU_IMPOSSIBLE_MAX_FRACTION` of them are impossible); a later stage drops
    the rows flagged here, counts them and reports them.

    Args:
        gyro: (N, 3) angular rate [rad/s].
        accel: (N, 3) specific force [m/s^2].

    Returns:
        (N,) bool, True for an impossible sample.
    """
    g = np.asarray(gyro, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(accel, dtype=np.float64).reshape(-1, 3)
    if g.shape != a.shape:
        raise ValueError(f"gyro {g.shape} and accel {a.shape} must have the same shape")
    finite = np.isfinite(g).all(axis=1) & np.isfinite(a).all(axis=1)
    with np.errstate(invalid="ignore", over="ignore"):
        g_norm = np.hypot(np.hypot(g[:, 0], g[:, 1]), g[:, 2])
        a_norm = np.hypot(np.hypot(a[:, 0], a[:, 1]), a[:, 2])
        return ~finite | (g_norm > IMU_GYRO_MAX) | (a_norm > IMU_ACCEL_MAX)


def read_imu_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``imu0/data.csv``.

    Non-finite or impossible samples (:func:`impossible_imu_rows`) are returned as
    written, for a later stage to drop and count, unless more than
    :data:`IMU_IMPOSSIBLE_MAX_FRACTION` of the rows are impossible: then the file is refused.

    Returns:
        ``(stamps_ns (N,) int64, gyro (N, 3) [rad/s], accel (N, 3) [m/s^2])`` in the IMU frame;
        stamps strictly increasing.

    Raises:
        FormatError: as :func:`~vgnav.io.csvio.read_table`, or more than 10 % impossible
            samples (naming the first one's line and column).
    """
    t = read_table(path, IMU_COLUMNS, allow_nonfinite=True)
    gyro, accel = t.values[:, 0:3].copy(), t.values[:, 3:6].copy()
    bad = impossible_imu_rows(gyro, accel)
    n_bad, n = int(bad.sum()), len(t)
    if n_bad > IMU_IMPOSSIBLE_MAX_FRACTION * n:
        i = int(np.flatnonzero(bad)[0])
        row = t.values[i]
        nonfinite = np.flatnonzero(~np.isfinite(row))
        if nonfinite.size:
            c = int(nonfinite[0])
            what = f"value {float(row[c])!r} is not finite"
        else:
            g_norm = float(np.hypot.reduce(row[0:3]))
            if g_norm > IMU_GYRO_MAX:
                c = int(np.argmax(np.abs(row[0:3])))
                what = f"|gyro| = {g_norm:.6g} rad/s is above {IMU_GYRO_MAX:g} rad/s"
            else:
                c = 3 + int(np.argmax(np.abs(row[3:6])))
                what = (f"|accel| = {float(np.hypot.reduce(row[3:6])):.6g} m/s^2 is above "
                        f"{IMU_ACCEL_MAX:g} m/s^2")
        raise FormatError(t.path, f"{what}; {n_bad} of {n} samples "
                                  f"({100.0 * n_bad / n:.3g} %) are impossible (non-finite, "
                                  f"|gyro| > {IMU_GYRO_MAX:g} rad/s or |accel| > "
                                  f"{IMU_ACCEL_MAX:g} m/s^2), more than the "
                                  f"{100 * IMU_IMPOSSIBLE_MAX_FRACTION:g} % a file may hold",
                          line=int(t.lines[i]), field=IMU_COLUMNS[1 + c].name)
    return t.stamps[:, 0].copy(), gyro, accel


def read_camera_csv(path: str | Path) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """``cam0/data.csv``.

    Returns:
        ``(stamps_ns (N,) int64 strictly increasing, filenames, lines)``: file names are
        relative to ``cam0/data``; ``lines`` holds the 1-based csv line of each frame.
    """
    t = _table(path, CAM_COLUMNS)
    names = t.text[0]
    for name, line in zip(names, t.lines.tolist()):
        p = PurePosixPath(name.replace("\\", "/"))
        if p.is_absolute() or ".." in p.parts:
            raise FormatError(t.path, f"file name '{name}' must be relative to cam0/data "
                                      "(no absolute path, no '..')", line=line, field="filename")
    return t.stamps[:, 0].copy(), names, t.lines


#: Accepted fix standard deviations [m]: below a millimetre no receiver or map match is,
#: above 100 km a "fix" says nothing (and either end breaks the factor's whitening).
FIX_SIGMA_MIN, FIX_SIGMA_MAX = 1e-3, 1e5
#: Largest |ENU coordinate| of a fix [m] (10 000 km: beyond the local tangent frame's use).
FIX_POSITION_MAX = 1e7


def read_fix_csv(path: str | Path) -> FixData:
    """``fix0/data.csv``: position fixes in world ENU.

    Capture stamps must be non-decreasing, arrival >= capture, sigmas in
    [:data:`FIX_SIGMA_MIN`, :data:`FIX_SIGMA_MAX`], |position| <= :data:`FIX_POSITION_MAX`.
    """
    t = _table(path, FIX_COLUMNS, order=StampOrder.NON_DECREASING)
    check_not_before(t, "arrival_timestamp [ns]", "timestamp [ns]")
    check_positive(t, ("sigma_x [m]", "sigma_y [m]", "sigma_z [m]"))
    for c in ("sigma_x [m]", "sigma_y [m]", "sigma_z [m]"):
        check_range(t, c, FIX_SIGMA_MIN, FIX_SIGMA_MAX)
    for c in ("p_x [m]", "p_y [m]", "p_z [m]"):
        check_range(t, c, -FIX_POSITION_MAX, FIX_POSITION_MAX)
    return FixData(stamps_ns=t.stamps[:, 0].copy(), arrival_ns=t.stamps[:, 1].copy(),
                   position=t.values[:, 0:3].copy(), sigma=t.values[:, 3:6].copy())


def read_groundtruth_csv(path: str | Path) -> GroundTruth:
    """EuRoC ``state_groundtruth_estimate0/data.csv`` (exact EuRoC header accepted).

    Quaternions are world_R_body, scalar first (``q_RS_w, q_RS_x, q_RS_y, q_RS_z``), kept
    as written (not re-normalised); their norm must be within :data:`QUAT_NORM_TOL` of 1.
    """
    t = _table(path, GT_COLUMNS)
    q = t.values[:, 3:7]
    err = np.abs(np.linalg.norm(q, axis=1) - 1.0)
    bad = np.flatnonzero(err > QUAT_NORM_TOL)
    if bad.size:
        i = int(bad[0])
        raise FormatError(t.path, f"quaternion (w, x, y, z) has norm {np.linalg.norm(q[i]):.6g}, "
                                  "expected a unit quaternion", line=int(t.lines[i]),
                          field="q_RS_w []")
    v = t.values
    return GroundTruth(stamps_ns=t.stamps[:, 0].copy(), p=v[:, 0:3].copy(),
                       q_wxyz=v[:, 3:7].copy(), v=v[:, 7:10].copy(), b_w=v[:, 10:13].copy(),
                       b_a=v[:, 13:16].copy())


def read_landmarks_csv(path: str | Path) -> Landmarks:
    """Read ``landmarks.csv``: one known ground landmark a row.

    Header ``name,lat,lon,alt`` (columns in any order, names matched loosely like
    every flight CSV); a unique non-empty name (double-quoted if it holds a comma
    or a quote), WGS84 latitude and longitude [deg] and ellipsoidal height [m].
    A header with no rows gives zero landmarks.

    Args:
        path: the file.

    Returns:
        Landmarks with ``lla`` (N, 3): lat, lon [deg], ellipsoidal alt [m], in file order.

    Raises:
        FormatError: naming the file, line and field, for a missing, unexpected or
            repeated column, a wrong field count, an empty or duplicate name, a
            non-numeric or non-finite value, or latitude/longitude out of range.
    """
    t = _table(path, LANDMARK_COLUMNS, order=StampOrder.ANY, allow_empty=True, any_order=True)
    check_range(t, "lat", -90.0, 90.0)
    check_range(t, "lon", -180.0, 180.0)
    check_unique(t, "name", "landmark name")
    return Landmarks(names=t.strings("name"), lla=t.values.reshape(len(t), 3).copy())


# ------------------------------------------------------------ per-sensor readers


def read_imu(sensor_dir: str | Path) -> ImuData:
    """``mav0/imu0``: data.csv and sensor.yaml (both required)."""
    d = Path(sensor_dir)
    csv, yml = d / "data.csv", d / "sensor.yaml"
    for f, what in ((csv, "IMU samples"), (yml, "IMU rate_hz, T_BS and noise model")):
        # Present but unreadable (a directory, a link loop, no permission): the readers
        # below raise a FormatError naming it; only a truly absent file is "missing".
        if not f.exists() and not f.is_symlink():
            raise VgnavError(f"{f}: missing required file ({what}); a flight needs "
                             f"{IMU_DIR}/data.csv and {IMU_DIR}/sensor.yaml")
    stamps, gyro, accel = read_imu_csv(csv)
    rate, noise, body_T_sensor = read_imu_yaml(yml)
    if stamps.size >= 2:
        dt = np.diff(stamps)
        median_dt = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
        if median_dt > 0:
            measured = 1e9 / median_dt
            factor = max(measured / rate, rate / measured)
            if factor >= IMU_RATE_MISMATCH_FACTOR:
                raise FormatError(csv, f"the stamps' median rate {measured:.6g} Hz (median "
                                       f"interval {median_dt:.6g} ns) contradicts "
                                       f"{yml.name}'s rate_hz {rate:g} Hz by a factor "
                                       f"{factor:.3g} (>= {IMU_RATE_MISMATCH_FACTOR:g} is "
                                       "refused): stamps must be integer nanoseconds "
                                       "(microseconds would give a factor 1000)",
                                  field=IMU_COLUMNS[0].name)
    return ImuData(stamps_ns=stamps, gyro=gyro, accel=accel, rate_hz=rate, noise=noise,
                   body_T_sensor=body_T_sensor)


def read_camera(sensor_dir: str | Path, *, check_images: bool = True) -> CameraData:
    """``mav0/cam0``: data.csv + sensor.yaml, images under ``data/`` (checked if asked)."""
    d = Path(sensor_dir)
    csv, yml = d / "data.csv", d / "sensor.yaml"
    for f, what in ((csv, "frame stamps and file names"), (yml, "camera calibration")):
        if not f.exists() and not f.is_symlink():  # unreadable ones: the readers name them
            raise VgnavError(f"{f}: missing file ({what}); a cam0 folder needs data.csv "
                             "and sensor.yaml")
    stamps, names, lines = read_camera_csv(csv)
    info: CameraInfo = read_camera_yaml(yml)
    image_dir = d / "data"
    if check_images:
        check_camera_images(csv, image_dir, names, lines)
    return CameraData(stamps_ns=stamps, filenames=names, image_dir=image_dir, info=info)


def check_camera_images(csv_path: str | Path, image_dir: str | Path, names: tuple[str, ...],
                        lines: np.ndarray) -> None:
    """Raise FormatError at the first csv line whose image is not a file under ``image_dir``.

    An ``image_dir`` that exists but cannot be listed (not a directory, a link loop, no
    permission) is an error naming it, when any image is listed.
    """
    image_dir = Path(image_dir)
    try:
        present = set(os.listdir(image_dir))
    except FileNotFoundError:
        present = set()
    except OSError as exc:
        if len(names) == 0:
            present = set()
        else:
            raise FormatError(image_dir, f"cannot list the image folder ({exc.strerror or exc}); "
                                         f"{len(names)} images are listed in {Path(csv_path).name}"
                              ) from None
    for name, line in zip(names, np.asarray(lines).tolist()):
        if name in present and ("/" not in name and "\\" not in name):
            continue
        if not (image_dir / name).is_file():
            raise FormatError(csv_path, f"image '{image_dir / name}' is listed but does not "
                                        "exist", line=int(line), field="filename")


# ------------------------------------------------------------------ the flight


def read_flight(path: str | Path, *, check_images: bool = True) -> Flight:
    """Read a whole flight directory.

    Args:
        path: the flight directory (the folder holding ``mav0/``).
        check_images: check that every image listed in ``cam0/data.csv`` exists.

    Returns:
        The :class:`Flight`; ``name`` from flight.yaml or the directory name, ``origin``
        None when flight.yaml gives none (plain EuRoC), ``path`` = ``Path(path)``.

    Raises:
        VgnavError: not a directory, or the required IMU files are missing.
        FormatError: any malformed file (names the file, line and field).
    """
    root = Path(path)
    if not root.exists():
        raise VgnavError(f"{root}: no such flight directory")
    if not root.is_dir():
        raise VgnavError(f"{root}: not a directory (expected a flight folder holding mav0/)")
    if not (root / IMU_DIR / "data.csv").is_file():
        hint = ""
        if root.name == "mav0" or (root / "imu0").is_dir():
            hint = "; pass the folder that contains mav0/, not mav0 itself"
        raise VgnavError(f"{root / IMU_DIR / 'data.csv'}: missing; a flight directory needs the "
                         f"IMU samples at FLIGHT/{IMU_DIR}/data.csv{hint}")
    name, origin, extra = None, None, {}
    if _present(root / FLIGHT_YAML):
        name, origin, extra = read_flight_yaml(root / FLIGHT_YAML)
    if name is None:
        name = root.resolve().name
    imu = read_imu(root / IMU_DIR)
    cam0 = None
    if _present(root / CAM_DIR):
        cam0 = read_camera(root / CAM_DIR, check_images=check_images)
    sensors = read_plugin_sensors(root)
    fix = read_fix_csv(root / FIX_DIR / "data.csv") if _present(root / FIX_DIR / "data.csv") else None
    gt = (read_groundtruth_csv(root / GT_DIR / "data.csv")
          if _present(root / GT_DIR / "data.csv") else None)
    landmarks = (read_landmarks_csv(root / LANDMARKS_CSV)
                 if _present(root / LANDMARKS_CSV) else None)
    return Flight(name=name, imu=imu, origin=origin, cam0=cam0, fix=fix,
                  groundtruth=gt, landmarks=landmarks, path=root, extra=extra, sensors=sensors)


def read_plugin_sensors(root: str | Path) -> dict:
    """Data of every registered plug-in sensor whose ``mav0/<folder>/data.csv`` exists.

    Returns:
        ``{plugin name: data}`` (:mod:`vgnav.sensors`); absent sensors have no entry.
    """
    out = {}
    for p in PLUGINS:
        folder = Path(root) / "mav0" / p.folder
        if _present(folder / "data.csv"):
            out[p.name] = p.read(folder)
    return out


def _present(path: Path) -> bool:
    """Whether an optional file or folder is there at all: an existing path that cannot be
    read (a directory instead of a file, a broken link, a link loop) counts as present, so
    its reader reports it instead of the sensor silently disappearing."""
    return path.exists() or path.is_symlink()
