"""Results folders that are never half-written: stale files removed first, ``complete.json`` last.

A command that writes results into ``DIR`` (``vgnav run``, ``demo``, the experiments):

1. :func:`prepare_results_dir` — before any work: creates ``DIR``, marks it as being
   written (the hidden file ``.vgnav-incomplete``), removes the ``complete.json`` of an
   older run and then that run's result files (:data:`RESULT_PATTERNS`, and every file its
   ``complete.json`` listed); caches (``.map-cache/``) and anything vgnav did not write are
   kept;
2. writes its files (each one atomically, see :mod:`vgnav.io.atomic`);
3. :func:`write_complete` — last: flushes those files to disk, writes ``DIR/complete.json``
   and drops the marker.

So ``complete.json`` exists only after a run that wrote everything; an exception or
Ctrl-C anywhere before leaves none. Readers call :func:`check_result_file`
(``vgnav eval`` does): a file in a folder holding a marker or ``metrics.json`` but no
``complete.json`` is refused. ``complete.json``::

    {"vgnav_version": "0.1.0", "command": ["vgnav", "run", ...],
     "config_digest": "<sha256 of the canonical JSON of the run options>",
     "status": "ok", "files": ["isam2.tum", ...], "finished_utc": "2026-12-20T10:00:00Z"}

``files`` are relative to ``DIR`` (POSIX separators) for files inside it, absolute otherwise.
"""

from __future__ import annotations

import dataclasses
import enum
import fnmatch
import hashlib
import json
import math
import os
import re
from collections.abc import Iterable, Sequence
from datetime import datetime, timezone
from pathlib import Path

from vgnav import __version__
from vgnav.errors import VgnavError
from vgnav.io.atomic import write_json_atomic

__all__ = ["COMPLETE_JSON", "INCOMPLETE_MARKER", "RESULT_PATTERNS", "canonical_json", "config_digest",
           "prepare_results_dir", "write_complete", "read_complete", "is_complete", "check_result_file",
           "stale_result_files"]

COMPLETE_JSON = "complete.json"
INCOMPLETE_MARKER = ".vgnav-incomplete"

# Top-level names vgnav writes into a results folder (fnmatch patterns).
RESULT_PATTERNS: tuple[str, ...] = ("*.tum", "*_cov.csv", "*_health.csv", "*_innovations.csv", "metrics.json",
                                    COMPLETE_JSON, "report.png", "config.toml", INCOMPLETE_MARKER)


# --------------------------------------------------------------------------- config digest


def _plain(obj):
    """A JSON-able, deterministic rendering of ``obj`` (dataclasses, enums, paths, numpy values)."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, enum.Enum):
        return _plain(obj.value)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else repr(obj)  # 'nan', 'inf', '-inf'
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {"__type__": type(obj).__qualname__,
                **{f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    if isinstance(obj, dict):
        return {str(_plain(k)): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(x) for x in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted((_plain(x) for x in obj), key=lambda x: json.dumps(x, sort_keys=True))
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return _plain(obj.tolist())
    if hasattr(obj, "matrix") and callable(obj.matrix):  # gtsam poses
        return _plain(obj.matrix().tolist())
    return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(obj))  # no memory addresses in a digest


def canonical_json(obj) -> str:
    """``obj`` as compact JSON with sorted keys (the same options always give the same text)."""
    return json.dumps(_plain(obj), sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def config_digest(config) -> str:
    """sha256 (hex) of :func:`canonical_json` of ``config``."""
    return hashlib.sha256(canonical_json(config).encode("ascii")).hexdigest()


# --------------------------------------------------------------------------- writing


def _is_flight_dir(d: Path) -> bool:
    return (d / "mav0").is_dir() or (d / "flight.yaml").is_file()


def _listed_files(d: Path) -> list[Path]:
    """Files an older run's complete.json lists inside ``d`` (nothing when it is absent or unreadable)."""
    try:
        doc = json.loads((d / COMPLETE_JSON).read_text(encoding="utf-8"))
        names = doc.get("files", []) if isinstance(doc, dict) else []
    except (OSError, ValueError):
        return []
    out = []
    root = d.resolve()
    for name in names:
        if not isinstance(name, str) or os.path.isabs(name):
            continue
        p = (d / name)
        try:
            p.resolve().relative_to(root)  # never outside d
        except ValueError:
            continue
        out.append(p)
    return out


def stale_result_files(path: str | Path, extra_patterns: Sequence[str] = ()) -> list[Path]:
    """What :func:`prepare_results_dir` would remove in ``path`` (top level only, sorted)."""
    d = Path(path)
    if not d.is_dir():
        return []
    patterns = tuple(RESULT_PATTERNS) + tuple(extra_patterns)
    found = {d / e.name for e in os.scandir(d) if any(fnmatch.fnmatchcase(e.name, p) for p in patterns)}
    found.update(p for p in _listed_files(d) if os.path.lexists(p))
    return sorted(found)


def prepare_results_dir(path: str | Path, *, extra_patterns: Sequence[str] = ()) -> Path:
    """Make ``path`` ready for a new run's results (see the module docstring); returns it.

    Args:
        path: the results folder (created with its parents when missing).
        extra_patterns: more top-level names the command writes (fnmatch patterns,
            e.g. an experiment's ``tables.txt`` and plots).

    Raises:
        VgnavError: ``path`` is a file or a flight directory, cannot be created, or holds a
            directory where vgnav writes a file (e.g. ``isam2.tum/``). Nothing is removed then.
    """
    d = Path(path)
    if os.path.lexists(d) and not d.is_dir():
        raise VgnavError(f"{d}: exists and is not a directory; cannot write results there")
    if d.is_dir() and _is_flight_dir(d):
        raise VgnavError(f"{d}: is a flight directory (holds mav0/ or flight.yaml); write results elsewhere")
    stale = stale_result_files(d, extra_patterns)
    for p in stale:
        if p.is_dir() and not p.is_symlink():
            raise VgnavError(f"{p}: is a directory where vgnav writes a result file; remove or rename it")
    try:
        d.mkdir(parents=True, exist_ok=True)
        (d / INCOMPLETE_MARKER).write_text("a vgnav run is writing this folder, failed or was interrupted\n",
                                           encoding="utf-8")
        (d / COMPLETE_JSON).unlink(missing_ok=True)  # first: from here on the folder reads as incomplete
        for p in stale:
            if p.name != INCOMPLETE_MARKER:
                p.unlink(missing_ok=True)
    except OSError as exc:
        raise VgnavError(f"{d}: cannot prepare the results folder ({exc.strerror or exc})") from None
    return d


def _fsync_file(p: Path) -> None:
    try:
        fd = os.open(p, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems cannot fsync a directory
    finally:
        os.close(fd)


def _file_entry(d: Path, p: Path) -> str:
    p = Path(p)
    full = p if p.is_absolute() else Path.cwd() / p
    try:
        return full.resolve().relative_to(d.resolve()).as_posix()
    except ValueError:
        return str(full.resolve())


def write_complete(path: str | Path, *, command: Sequence[str], config, files: Iterable[str | Path],
                   status: str = "ok") -> Path:
    """Write ``path/complete.json`` (call it after every other file is written); returns its path.

    The files are flushed to disk first, so after a crash ``complete.json`` never
    describes files that did not reach the disk.

    Args:
        path: the results folder.
        command: the command line (argv, program name first).
        config: the run options; only their :func:`config_digest` is stored.
        files: the files the run wrote (inside ``path`` or elsewhere, e.g. a ``.rrd``).
        status: ``"ok"`` (readers accept only that).
    """
    d = Path(path)
    files = list(dict.fromkeys(Path(f) for f in files))
    for f in files:
        _fsync_file(f)
    _fsync_dir(d)
    doc = {
        "vgnav_version": __version__,
        "command": [str(a) for a in command],
        "config_digest": config_digest(config),
        "status": status,
        "files": [_file_entry(d, f) for f in files],
        "finished_utc": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    out = write_json_atomic(d / COMPLETE_JSON, doc)
    _fsync_file(out)
    (d / INCOMPLETE_MARKER).unlink(missing_ok=True)
    _fsync_dir(d)
    return out


# --------------------------------------------------------------------------- reading


def read_complete(path: str | Path) -> dict | None:
    """The parsed ``path/complete.json``, or None when there is none.

    Raises:
        VgnavError: the file exists but is not a JSON object with a ``status``.
    """
    p = Path(path) / COMPLETE_JSON
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise VgnavError(f"{p}: cannot read ({exc.strerror or exc})") from None
    try:
        doc = json.loads(text)
    except ValueError:
        raise VgnavError(f"{p}: not valid JSON; the results folder is damaged") from None
    if not isinstance(doc, dict) or "status" not in doc:
        raise VgnavError(f"{p}: not a vgnav complete.json (no 'status')")
    return doc


def is_complete(path: str | Path) -> bool:
    """True when ``path`` holds a ``complete.json`` with status ``ok`` (False when it is damaged)."""
    try:
        doc = read_complete(path)
    except VgnavError:
        return False
    return doc is not None and doc.get("status") == "ok"


def check_result_file(file: str | Path) -> None:
    """Refuse to read a file from a results folder whose run did not finish.

    The folder is ``file``'s parent. It is a vgnav results folder when it holds
    ``complete.json``, ``metrics.json`` or the in-progress marker; such a folder must be
    complete. A file in any other folder (a plain TUM file) passes.

    Raises:
        VgnavError: one line naming the folder and why it is incomplete.
    """
    f = Path(file)
    if f.is_dir():
        return
    d = f.parent
    doc = read_complete(d)
    if doc is not None:
        if doc.get("status") != "ok":
            raise VgnavError(f"{d}: results folder is incomplete (complete.json status "
                             f"{doc.get('status')!r}); rerun the command that wrote it")
        return
    if (d / INCOMPLETE_MARKER).exists() or (d / "metrics.json").exists():
        raise VgnavError(f"{d}: results folder is incomplete (no {COMPLETE_JSON}: the run that wrote it failed, "
                         "was interrupted or is still running); rerun it before reading "
                         f"{f.name}")
