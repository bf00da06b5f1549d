"""``vgnav convert LOG --out FLIGHT``: a flight log as a flight directory, atomically.

The directory holds what :func:`~vgnav.io.flight_writer.write_flight` writes for the
loaded :class:`~vgnav.flight.Flight` (``flight.yaml`` with the ``log:`` record, ``imu0``,
``fix0``, ``baro0``, ``mag0``, ``gnssvel0``) plus two TUM files next to ``mav0/``:

* ``FLIGHT/autopilot.tum``: the autopilot's own estimate (EKF2 / ArduPilot EKF), world ENU
  about the flight's origin, ``world_R_body`` FLU, quaternion xyzw, absolute seconds
  (ns since boot / 1e9, the stamps of vgnav's own TUM outputs); absent when the log has none;
* ``FLIGHT/gnss_track.tum``: the GNSS fixes at their capture times (identity orientation:
  a receiver measures none), usable as reference truth for position metrics.

Everything is built in a hidden sibling and renamed into place last: a failure (or
Ctrl-C) leaves ``FLIGHT`` as it was.
"""

from __future__ import annotations

import shutil
import uuid
from pathlib import Path

from vgnav.errors import VgnavError
from vgnav.loaders.base import LoadedLog, LoadOptions, is_log_file, load_log

AUTOPILOT_TUM = "autopilot.tum"
GNSS_TRACK_TUM = "gnss_track.tum"


def _check_out(out: Path, overwrite: bool) -> None:
    """write_flight's refusals, checked on the real target before any work."""
    if out.exists() and not out.is_dir():
        raise VgnavError(f"{out}: exists and is not a directory; cannot write a flight there")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise VgnavError(f"{out}: directory exists and is not empty; choose another output or pass --overwrite")
        if not ((out / "mav0").is_dir() or (out / "flight.yaml").is_file()):
            raise VgnavError(f"{out}: refusing to overwrite a non-empty directory that is not a flight "
                             "(no mav0/ or flight.yaml in it)")


def write_loaded(loaded: LoadedLog, out_dir: str | Path, *, overwrite: bool = False) -> list[Path]:
    """Write ``loaded`` as the flight directory ``out_dir`` with its TUM tracks (atomic).

    Returns:
        The files written besides the flight's own (the TUM files), under ``out_dir``.
    """
    from vgnav.io.atomic import replace_dir
    from vgnav.io.flight_writer import write_flight
    from vgnav.io.tum import write_tum

    out = Path(out_dir)
    _check_out(out, overwrite)
    parent = out.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    stage = parent / f".{out.name}.convert-{uuid.uuid4().hex[:8]}"
    extra: list[Path] = []
    try:
        write_flight(loaded.flight, stage)
        if loaded.autopilot is not None and len(loaded.autopilot):
            write_tum(stage / AUTOPILOT_TUM, loaded.autopilot)
            extra.append(out / AUTOPILOT_TUM)
        if loaded.gnss_track is not None and len(loaded.gnss_track):
            write_tum(stage / GNSS_TRACK_TUM, loaded.gnss_track)
            extra.append(out / GNSS_TRACK_TUM)
        replace_dir(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return extra


def convert_log(path: str | Path, out_dir: str | Path, opts: LoadOptions | None = None, *,
                overwrite: bool = False, name: str | None = None, emit_warnings: bool = True) -> LoadedLog:
    """Load the log ``path`` and write it as the flight directory ``out_dir``.

    Args:
        name: the flight's name (default: the log's file stem).
        emit_warnings: issue the loader's warnings with :func:`warnings.warn` (the CLI prints them).

    Raises:
        VgnavError: ``path`` is not a log (a flight directory needs no conversion), or any
            loading / writing refusal (one line naming the file).
    """
    from dataclasses import replace

    p = Path(path)
    if not is_log_file(p):
        if p.is_dir():
            raise VgnavError(f"{p}: is a flight directory already; convert reads a PX4 .ulg or an ArduPilot .bin")
        if not p.exists():
            raise VgnavError(f"{p}: no such file")
        raise VgnavError(f"{p}: not a PX4 log (.ulg) or an ArduPilot DataFlash log (.bin)")
    _check_out(Path(out_dir), overwrite)  # before the (long) parse
    loaded = load_log(p, opts, emit_warnings=emit_warnings)
    if name is not None:
        if not name.strip():
            raise VgnavError("--name: expected a non-empty flight name")
        loaded = replace(loaded, flight=replace(loaded.flight, name=name))
    write_loaded(loaded, out_dir, overwrite=overwrite)
    return loaded
