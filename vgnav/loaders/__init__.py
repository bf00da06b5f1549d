"""Inputs of ``vgnav run``/``info``/``eval``/``convert``: flight directories and flight logs.

:func:`load_log` (a :class:`LoadedLog`: flight, autopilot track, GNSS track, instances,
warnings) and :func:`load_any` (the flight alone) dispatch on the path: a flight
directory (:mod:`.directory`), a PX4 ``.ulg`` (:mod:`.ulog`, pyulog) or an ArduPilot
``.bin`` (:mod:`.dataflash`, pymavlink); :func:`~vgnav.loaders.convert.convert_log`
writes a log as a flight directory. The parsers are the optional extra
``pip install 'vgnav[logs]'``, imported only when a log is read. docs/logs.md.
"""

from __future__ import annotations

from vgnav.loaders.base import (LoadedLog, LoadOptions, LogLoader, digest_extra, format_log_report,
                                is_log_file, load_any, load_log, load_trajectory_any, loader_for,
                                options_from_args)

__all__ = ["LoadOptions", "LoadedLog", "LogLoader", "digest_extra", "format_log_report", "is_log_file",
           "load_any", "load_log", "load_trajectory_any", "loader_for", "options_from_args"]
