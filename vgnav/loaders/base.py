"""What a log loader is, and the dispatch from a path to the right one.

``vgnav run``, ``info``, ``eval`` and ``convert`` accept three kinds of input:

* a flight directory (docs/flight-format.md): :mod:`vgnav.loaders.directory`
  (``read_flight`` as before);
* a PX4 ULog file (``.ulg``): :mod:`vgnav.loaders.ulog` (needs ``pyulog``);
* an ArduPilot DataFlash log (``.bin``): :mod:`vgnav.loaders.dataflash` (needs ``pymavlink``).

:func:`load_log` picks the loader by content (a ULog's magic bytes, a DataFlash
``FMT`` header, a directory) and falls back on the suffix, so a renamed file still
loads and a ``.ulg`` that is not a ULog is refused as such. The loader modules
import their parser packages inside their functions and are imported only when
chosen: reading a flight directory never imports pyulog, pymavlink, scipy or pyproj.

Every loader returns a :class:`LoadedLog`: the :class:`~vgnav.flight.Flight` (world
ENU about the first valid GNSS fix, body FLU, int64 ns stamps since the autopilot
booted), the autopilot's own estimate and the GNSS track as trajectories, the
instances found in the log and the warnings raised while loading
(docs/logs.md).
"""

from __future__ import annotations

import importlib
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from vgnav.errors import FormatError, VgnavError

if TYPE_CHECKING:  # trajectory.py imports scipy: only for annotations here
    from vgnav.flight import Flight
    from vgnav.trajectory import Trajectory

#: The optional extra that brings the log parsers (pyproject ``[project.optional-dependencies]``).
LOGS_EXTRA = "logs"

#: First bytes of a ULog file (``ULog`` + 0x01 0x12 0x35), followed by the version byte.
ULOG_MAGIC = b"ULog\x01\x12\x35"
#: First bytes of a DataFlash log: the message head 0xA3 0x95, then the FMT message's id 128.
DATAFLASH_MAGIC = b"\xa3\x95\x80"

#: Defaults of the CLI options (docs/cli.md).
FIX_SIGMA_SCALE_RANGE = (0.0, 1e3)     # (lo open, hi closed]
GNSS_DELAY_RANGE_S = (0.0, 10.0)       # [lo, hi]
INSTANCE_MAX = 15


@dataclass(frozen=True)
class LoadOptions:
    """How a log becomes a flight (the CLI's ``--imu-instance``, ``--gnss-instance``,
    ``--gnss-delay``, ``--fix-sigma-scale``, ``--no-check-images``).

    Attributes:
        imu_instance: which IMU of the log (0: the first).
        gnss_instance: which GNSS receiver of the log (0: the first).
        gnss_delay_s: the receiver's latency [s]: a fix logged at ``t`` was captured at
            ``t - delay`` and arrives at ``t``; None: the log's own parameter
            (PX4 ``EKF2_GPS_DELAY``, ArduPilot ``GPS_DELAY_MS``) or the autopilot's default.
        fix_sigma_scale: the fix sigmas (``eph``/``epv``, ``HAcc``/``VAcc``) are multiplied by this.
        check_images: flight directories only: check that every cam0 image exists.
    """

    imu_instance: int = 0
    gnss_instance: int = 0
    gnss_delay_s: float | None = None
    fix_sigma_scale: float = 1.0
    check_images: bool = True

    def __post_init__(self) -> None:
        for name in ("imu_instance", "gnss_instance"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= INSTANCE_MAX:
                raise VgnavError(f"--{name.replace('_', '-')}: expected an integer in [0, {INSTANCE_MAX}], got {v!r}")
        d = self.gnss_delay_s
        if d is not None and not (isinstance(d, (int, float)) and math.isfinite(d)
                                  and GNSS_DELAY_RANGE_S[0] <= d <= GNSS_DELAY_RANGE_S[1]):
            raise VgnavError(f"--gnss-delay: expected a number of seconds in [{GNSS_DELAY_RANGE_S[0]:g}, "
                             f"{GNSS_DELAY_RANGE_S[1]:g}] s, got {d!r}")
        k = self.fix_sigma_scale
        if not (isinstance(k, (int, float)) and math.isfinite(k)
                and FIX_SIGMA_SCALE_RANGE[0] < k <= FIX_SIGMA_SCALE_RANGE[1]):
            raise VgnavError(f"--fix-sigma-scale: expected a number in ({FIX_SIGMA_SCALE_RANGE[0]:g}, "
                             f"{FIX_SIGMA_SCALE_RANGE[1]:g}], got {k!r}")

    @property
    def log_specific(self) -> dict[str, Any]:
        """The options that only logs use, where they differ from the defaults (flag name -> value)."""
        out: dict[str, Any] = {}
        if self.imu_instance != 0:
            out["--imu-instance"] = self.imu_instance
        if self.gnss_instance != 0:
            out["--gnss-instance"] = self.gnss_instance
        if self.gnss_delay_s is not None:
            out["--gnss-delay"] = self.gnss_delay_s
        if self.fix_sigma_scale != 1.0:
            out["--fix-sigma-scale"] = self.fix_sigma_scale
        return out


@dataclass(frozen=True)
class LoadedLog:
    """A flight and what else a log holds.

    Attributes:
        flight: the flight (what a flight directory would hold; ``Flight.extra["log"]``
            records the source, the choices made and the warnings, written to flight.yaml
            by ``vgnav convert``).
        autopilot: the autopilot's own estimate (PX4 EKF2 ``vehicle_local_position`` +
            ``vehicle_attitude``; ArduPilot ``XKF1``/``NKF1``) in the flight's world ENU,
            body FLU; ``t`` = the log's stamps in seconds since boot (ns / 1e9, the flight's
            clock, as in vgnav's TUM outputs); None when the log has none usable.
        gnss_track: the GNSS fixes as a trajectory (capture times as ``t``, ENU positions,
            identity orientation: a receiver measures none; ``v`` = GNSS velocity ENU where
            the log has it, else NaN), usable as reference truth; None for directories.
        instances: what the log holds per kind (``imu``, ``gnss``, ``baro``, ``mag``,
            ``autopilot``, ``other``): a list of ``{instance, topic, count, rate_hz,
            start_s, end_s, loaded, note}`` (times in seconds since boot).
        warnings: one line each: slow IMU, gaps, dropped samples, missing parts.
    """

    flight: Flight
    autopilot: Trajectory | None = None
    gnss_track: Trajectory | None = None
    instances: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


@runtime_checkable
class LogLoader(Protocol):
    """One input format.

    Attributes:
        name: short name (``px4-ulog``, ``ardupilot-dataflash``, ``flight-directory``).
        suffixes: file suffixes it claims when the content does not decide (lower case).
    """

    name: str
    suffixes: tuple[str, ...]

    def sniff(self, path: Path, head: bytes) -> bool:
        """True when ``path`` (first bytes ``head``; empty for a directory) is this format."""

    def load(self, path: Path, opts: LoadOptions) -> LoadedLog:
        """Read ``path``; raise VgnavError/FormatError naming the file and what is missing."""


#: The loaders: (module, class name), tried in this order. Imported only when needed.
_LOADERS: tuple[tuple[str, str], ...] = (
    ("vgnav.loaders.directory", "DirectoryLoader"),
    ("vgnav.loaders.ulog", "ULogLoader"),
    ("vgnav.loaders.dataflash", "DataFlashLoader"),
)

#: Suffixes and magic bytes per loader module, so the dispatch imports only the one chosen.
_SUFFIXES = {"vgnav.loaders.ulog": (".ulg",), "vgnav.loaders.dataflash": (".bin",)}
_MAGIC = {"vgnav.loaders.ulog": ULOG_MAGIC, "vgnav.loaders.dataflash": DATAFLASH_MAGIC}


def _instantiate(module: str, cls: str) -> LogLoader:
    return getattr(importlib.import_module(module), cls)()


def loader_for(path: str | Path) -> LogLoader:
    """The loader of ``path``: a directory, else by magic bytes, else by suffix.

    Raises:
        VgnavError: the path does not exist, or is a file of no known format.
    """
    p = Path(path)
    if p.is_dir():
        return _instantiate(*_LOADERS[0])
    if not p.exists():
        if any(p.suffix.lower() in sfx for sfx in _SUFFIXES.values()):
            raise VgnavError(f"{p}: no such file")
        return _instantiate(*_LOADERS[0])  # read_flight names it: "no such flight directory"
    try:
        with open(p, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise FormatError(p, f"cannot read the file ({exc.strerror or exc})") from None
    for module, cls in _LOADERS[1:]:
        if head.startswith(_MAGIC[module]):
            return _instantiate(module, cls)
    suffix = p.suffix.lower()
    for module, cls in _LOADERS[1:]:
        if suffix in _SUFFIXES[module]:
            return _instantiate(module, cls)  # its own check names what is wrong with the content
    raise VgnavError(f"{p}: not a flight directory, a PX4 log (.ulg) or an ArduPilot DataFlash log (.bin) "
                     f"(first bytes {head[:8]!r})")


def is_log_file(path: str | Path) -> bool:
    """Whether ``path`` is an existing file a log loader claims (no parsing)."""
    p = Path(path)
    if not p.is_file():
        return False
    try:
        return loader_for(p).name != "flight-directory"
    except VgnavError:
        return False


def load_log(path: str | Path, opts: LoadOptions | None = None, *, emit_warnings: bool = True) -> LoadedLog:
    """Load a flight directory, a PX4 ``.ulg`` or an ArduPilot ``.bin``.

    Args:
        path: the input.
        opts: log options (default :class:`LoadOptions`).
        emit_warnings: also issue each of ``LoadedLog.warnings`` with :func:`warnings.warn`
            (``vgnav info`` prints them itself and passes False).

    Raises:
        VgnavError / FormatError: one line naming the file and what is missing or wrong.
    """
    opts = opts if opts is not None else LoadOptions()
    loaded = loader_for(path).load(Path(path), opts)
    if emit_warnings:
        for line in loaded.warnings:
            warnings.warn(f"{Path(path).name}: {line}", stacklevel=2)
    return loaded


def load_any(path: str | Path, opts: LoadOptions | None = None) -> Flight:
    """The :class:`~vgnav.flight.Flight` of a flight directory, a ``.ulg`` or a ``.bin``
    (:func:`load_log`'s flight; its warnings are issued with :func:`warnings.warn`)."""
    return load_log(path, opts).flight


def options_from_args(args: Any) -> LoadOptions:
    """:class:`LoadOptions` from parsed CLI arguments (absent attributes take the defaults)."""
    return LoadOptions(imu_instance=int(getattr(args, "imu_instance", 0) or 0),
                       gnss_instance=int(getattr(args, "gnss_instance", 0) or 0),
                       gnss_delay_s=getattr(args, "gnss_delay", None),
                       fix_sigma_scale=float(getattr(args, "fix_sigma_scale", 1.0) or 1.0),
                       check_images=not bool(getattr(args, "no_check_images", False)))


def digest_extra(path: str | Path, opts: LoadOptions) -> dict[str, Any]:
    """What a run's ``config_digest`` should add for ``path``: the load options for a log
    (a different ``--gnss-delay`` is a different run), nothing for a flight directory."""
    return {"load_options": opts} if is_log_file(path) else {}


def import_optional(module: str, path: str | Path, what: str) -> Any:
    """``importlib.import_module(module)``, or one line naming the missing extra.

    Raises:
        VgnavError: ``"<path>: reading <what> needs the Python package '<module>' (not installed):
            pip install 'vgnav[logs]'"``.
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        raise VgnavError(f"{path}: reading {what} needs the Python package '{module}', which is not "
                         f"installed: pip install 'vgnav[{LOGS_EXTRA}]'") from None


def load_trajectory_any(path: str | Path, role: str = "gt") -> Trajectory:
    """A trajectory for ``vgnav eval`` from a TUM file, a EuRoC CSV, a flight directory or a log.

    A log gives its autopilot estimate as an estimate (``role="est"``) and its GNSS track as
    ground truth (``role="gt"``); a converted log's flight directory, which has no ground
    truth, gives its ``autopilot.tum`` / ``gnss_track.tum`` the same way. Everything else is
    :func:`vgnav.metrics.load_trajectory`.

    Raises:
        VgnavError: a log (or converted flight) without the track asked for.
    """
    from vgnav.metrics import load_trajectory

    if role not in ("est", "gt"):
        raise ValueError(f"role must be 'est' or 'gt', got {role!r}")
    p = Path(path)
    name = "autopilot" if role == "est" else "gnss_track"
    if is_log_file(p):
        loaded = load_log(p, emit_warnings=False)
        traj = loaded.autopilot if role == "est" else loaded.gnss_track
        if traj is None or len(traj) == 0:
            what = "the autopilot's own estimate" if role == "est" else "GNSS fixes"
            raise VgnavError(f"{p}: the log holds no usable {what} to evaluate against")
        return traj
    if p.is_dir() and not (p / "mav0" / "state_groundtruth_estimate0" / "data.csv").exists() \
            and (p / f"{name}.tum").is_file():
        return load_trajectory(p / f"{name}.tum")
    return load_trajectory(p)


def format_log_report(loaded: LoadedLog) -> list[str]:
    """The lines ``vgnav info`` adds for a log: the instances (``*`` = loaded) and the warnings."""
    out: list[str] = []
    inst = loaded.instances or {}
    if any(inst.get(k) for k in inst):
        out.append("")
        out.append("log instances (* = loaded; times are seconds since boot)")
        rows = [("", "kind", "inst", "topic", "count", "rate [Hz]", "start [s]", "end [s]", "note")]
        for kind, entries in inst.items():
            for e in entries or ():
                rate = e.get("rate_hz")
                rows.append(("*" if e.get("loaded") else "", kind,
                             "-" if e.get("instance") is None else str(e.get("instance")),
                             str(e.get("topic", "")), str(e.get("count", "")),
                             "-" if rate is None else f"{rate:.3f}",
                             f"{e.get('start_s', 0.0):.3f}", f"{e.get('end_s', 0.0):.3f}", str(e.get("note", ""))))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        for r in rows:
            cells = [r[0].ljust(widths[0]), r[1].ljust(widths[1]), r[2].rjust(widths[2]), r[3].ljust(widths[3])]
            cells += [c.rjust(w) for c, w in zip(r[4:8], widths[4:8])]
            out.append("  " + "  ".join(cells + [r[8]]).rstrip())
    for w in loaded.warnings:
        out.append(f"warning   {w}")
    return out
