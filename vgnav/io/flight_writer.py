"""Write a :class:`~vgnav.flight.Flight` as a flight directory (EuRoC/ASL layout, extended).

The directory is built in a hidden temporary sibling of ``out_dir``, read back
with :func:`~vgnav.io.flight_reader.read_flight` to prove it is valid, and only
then renamed into place: a failure leaves ``out_dir`` as it was. Floats are
written with Python ``repr`` (shortest text that reads back exactly), stamps as
integers. See docs/flight-format.md.

:func:`write_landmarks_csv` writes a lone ``landmarks.csv`` the same way (atomic,
read back before the rename); ``vgnav.landmarks`` re-exports it.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vgnav.errors import FormatError, VgnavError
from vgnav.flight import CameraData, FixData, Flight, GroundTruth, ImuData, Landmarks
from vgnav.io import flight_reader as fr
from vgnav.io.atomic import atomic_path, replace_dir
from vgnav.io.csvio import Kind, write_table
from vgnav.io.sensor_yaml import camera_yaml_text, flight_yaml_text, imu_yaml_text
from vgnav.sensors import PLUGINS
from vgnav.validate import check_shape as _shape
from vgnav.validate import same_length as _same_n

_S, _F, _T = Kind.STAMP, Kind.FLOAT, Kind.TEXT

#: Header lines as written (EuRoC's exact headers where EuRoC has the file).
IMU_HEADER = "#" + ",".join(c.name for c in fr.IMU_COLUMNS)
CAM_HEADER = "#" + ",".join(c.name for c in fr.CAM_COLUMNS)
FIX_HEADER = "#" + ",".join(c.name for c in fr.FIX_COLUMNS)
GT_HEADER = "#" + ", ".join(c.name for c in fr.GT_COLUMNS)
LANDMARK_HEADER = ",".join(c.name for c in fr.LANDMARK_COLUMNS)


def _write_imu(d: Path, imu: ImuData) -> None:
    s = _shape("imu.stamps_ns", imu.stamps_ns, (None,))
    g = _shape("imu.gyro", imu.gyro, (None, 3))
    a = _shape("imu.accel", imu.accel, (None, 3))
    _same_n("imu", s, g, a)
    d.mkdir(parents=True)
    write_table(d / "data.csv", IMU_HEADER,
                [(_S, s)] + [(_F, g[:, i]) for i in range(3)] + [(_F, a[:, i]) for i in range(3)])
    (d / "sensor.yaml").write_text(imu_yaml_text(imu.rate_hz, imu.noise, imu.body_T_sensor),
                                   encoding="utf-8")


def _write_camera(d: Path, cam: CameraData, image_writer: Callable[[Path], None] | None) -> None:
    s = _shape("cam0.stamps_ns", cam.stamps_ns, (None,))
    names = tuple(str(n) for n in cam.filenames)
    _same_n("cam0", s, names)
    for n in names:
        if not n or any(c in n for c in ",\r\n"):
            raise ValueError(f"cam0 file name {n!r} must be non-empty without commas/newlines")
    d.mkdir(parents=True)
    write_table(d / "data.csv", CAM_HEADER, [(_S, s), (_T, names)])
    (d / "sensor.yaml").write_text(camera_yaml_text(cam.info), encoding="utf-8")
    data_dir = d / "data"
    data_dir.mkdir()
    if image_writer is not None:
        image_writer(data_dir)
    elif cam.image_dir is not None and Path(cam.image_dir).is_dir():
        for n in names:
            src = Path(cam.image_dir) / n
            if not src.is_file():
                raise VgnavError(f"{src}: image listed in cam0 is missing; cannot copy it")
            dst = data_dir / n
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)


def _write_fix(d: Path, fix: FixData) -> None:
    s = _shape("fix.stamps_ns", fix.stamps_ns, (None,))
    arr = _shape("fix.arrival_ns", fix.arrival_ns, (None,))
    p = _shape("fix.position", fix.position, (None, 3))
    sig = _shape("fix.sigma", fix.sigma, (None, 3))
    _same_n("fix", s, arr, p, sig)
    d.mkdir(parents=True)
    write_table(d / "data.csv", FIX_HEADER, [(_S, s), (_S, arr)]
                + [(_F, p[:, i]) for i in range(3)] + [(_F, sig[:, i]) for i in range(3)])


def _write_gt(d: Path, gt: GroundTruth) -> None:
    s = _shape("groundtruth.stamps_ns", gt.stamps_ns, (None,))
    parts = [_shape("groundtruth.p", gt.p, (None, 3)),
             _shape("groundtruth.q_wxyz", gt.q_wxyz, (None, 4)),
             _shape("groundtruth.v", gt.v, (None, 3)),
             _shape("groundtruth.b_w", gt.b_w, (None, 3)),
             _shape("groundtruth.b_a", gt.b_a, (None, 3))]
    _same_n("groundtruth", s, *parts)
    vals = np.concatenate([np.asarray(x, dtype=np.float64) for x in parts], axis=1)
    d.mkdir(parents=True)
    write_table(d / "data.csv", GT_HEADER, [(_S, s)] + [(_F, vals[:, i]) for i in range(16)])


def _write_landmarks(path: Path, lm: Landmarks) -> None:
    """Write ``landmarks.csv`` in place (no value checks: the caller reads it back)."""
    lla = _shape("landmarks.lla", lm.lla, (None, 3))
    _same_n("landmarks", lm.names, lla)
    for n in lm.names:
        if not isinstance(n, str) or not n.strip() or n != n.strip() or \
                any(c in n for c in "\r\n"):
            raise ValueError(f"bad landmark name {n!r} (non-empty, no surrounding "
                             "whitespace, no line breaks)")
    write_table(path, LANDMARK_HEADER, [(_T, lm.names)] + [(_F, lla[:, i]) for i in range(3)])


def write_landmarks_csv(path: str | Path, landmarks: Landmarks) -> None:
    """Write ``landmarks.csv`` atomically (a temp file in the same folder, then a rename).

    Values are written with full float precision (``repr``), so
    :func:`~vgnav.io.flight_reader.read_landmarks_csv` returns exactly the same
    numbers; names holding a comma or a quote are double-quoted. The temporary
    file is read back before the rename, so anything the reader would refuse is
    refused here and an existing file stays as it was.

    Args:
        path: destination file (its folder must exist).
        landmarks: names and (N, 3) lat, lon [deg], ellipsoidal alt [m].

    Raises:
        ValueError: if ``landmarks`` is inconsistent (shape, bad or duplicate names,
            non-finite values, latitude/longitude out of range).
    """
    p = Path(path)
    with atomic_path(p) as tmp:
        _write_landmarks(tmp, landmarks)
        try:
            fr.read_landmarks_csv(tmp)
        except FormatError as exc:
            row = None if exc.line is None else exc.line - 2  # line 1 is the header
            where = "landmarks" if row is None or row < 0 else f"landmark at index {row}"
            if exc.field is not None:
                where += f", field '{exc.field}'"
            raise ValueError(f"refusing to write {p}: {where}: {exc.detail}") from None


def _looks_like_flight(d: Path) -> bool:
    return (d / "mav0").is_dir() or (d / fr.FLIGHT_YAML).is_file()


def write_flight(flight: Flight, out_dir: str | Path, *, overwrite: bool = False,
                 image_writer: Callable[[Path], None] | None = None) -> Path:
    """Write ``flight`` as a flight directory, atomically.

    Args:
        flight: the flight (every sensor present is written; ``path`` is ignored).
        out_dir: target directory. Must not exist or be empty, unless ``overwrite``.
        overwrite: replace an existing flight directory (one holding ``mav0/`` or
            ``flight.yaml``; any other non-empty directory is refused).
        image_writer: called as ``image_writer(cam0_data_dir)`` to write the cam0 images
            into the temporary directory before the rename. Without it, images listed in
            ``flight.cam0`` are copied from ``flight.cam0.image_dir`` when that folder exists.

    Returns:
        ``out_dir`` as a Path.

    Raises:
        VgnavError: ``out_dir`` exists and is not empty (without ``overwrite``), is a file,
            or is not a flight directory.
        FormatError: the flight would not read back (e.g. stamps not increasing, NaN);
            the message names the file/line/field it would have written under ``out_dir``.
        ValueError: arrays of the wrong shape, names that cannot be written (programming errors).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise VgnavError(f"{out}: exists and is not a directory; cannot write a flight there")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise VgnavError(f"{out}: directory exists and is not empty; choose another output "
                             "or allow overwriting (overwrite=True / --overwrite)")
        if not _looks_like_flight(out):
            raise VgnavError(f"{out}: refusing to overwrite a non-empty directory that is not a "
                             "flight (no mav0/ or flight.yaml in it)")
    parent = out.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    try:
        os.chmod(tmp, 0o755)  # mkdtemp makes it private; the result is an ordinary folder
        (tmp / fr.FLIGHT_YAML).write_text(
            flight_yaml_text(flight.name, flight.origin, dict(flight.extra)), encoding="utf-8")
        _write_imu(tmp / fr.IMU_DIR, flight.imu)
        if flight.cam0 is not None:
            _write_camera(tmp / fr.CAM_DIR, flight.cam0, image_writer)
        _write_plugin_sensors(tmp, flight)
        if flight.fix is not None:
            _write_fix(tmp / fr.FIX_DIR, flight.fix)
        if flight.groundtruth is not None:
            _write_gt(tmp / fr.GT_DIR, flight.groundtruth)
        if flight.landmarks is not None:
            _write_landmarks(tmp / fr.LANDMARKS_CSV, flight.landmarks)
        _verify(tmp, out, check_images=image_writer is not None or _has_images(flight))
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _write_plugin_sensors(root: Path, flight: Flight) -> None:
    """Each plug-in sensor's data into ``mav0/<folder>`` (an unregistered name is an error)."""
    known = {p.name: p for p in PLUGINS}
    for name, data in flight.sensors.items():
        if name not in known:
            raise ValueError(f"Flight.sensors[{name!r}]: no registered sensor plug-in of that name "
                             f"(registered: {', '.join(known)})")
        known[name].write(root / "mav0" / known[name].folder, data)


def _has_images(flight: Flight) -> bool:
    cam = flight.cam0
    return cam is not None and cam.image_dir is not None and Path(cam.image_dir).is_dir()


def _verify(tmp: Path, out: Path, *, check_images: bool) -> None:
    """Read the temporary directory back; re-raise problems as paths under ``out``."""
    try:
        fr.read_flight(tmp, check_images=check_images)
    except FormatError as exc:
        try:
            where = out / exc.path.relative_to(tmp)
        except ValueError:
            where = exc.path
        raise FormatError(where, f"refusing to write an invalid flight: {exc.detail}",
                          line=exc.line, field=exc.field) from None


