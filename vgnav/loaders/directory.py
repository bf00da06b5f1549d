"""A flight directory as a :class:`~vgnav.loaders.base.LoadedLog`: ``read_flight``, unchanged.

Nothing here imports a log parser, scipy or pyproj: ``vgnav info FLIGHT`` stays light.
A flight written by ``vgnav convert`` keeps the log's instance listing and warnings in
``flight.yaml``'s ``log:`` entry; they are returned here as well, so ``vgnav info`` shows
them for the converted flight too. Its ``autopilot.tum`` and ``gnss_track.tum`` are files
next to ``mav0/`` (read them with :func:`vgnav.io.tum.read_tum`); ``autopilot`` and
``gnss_track`` are None here.
"""

from __future__ import annotations

from pathlib import Path

from vgnav.errors import VgnavError
from vgnav.loaders.base import LoadedLog, LoadOptions


class DirectoryLoader:
    """The EuRoC/ASL flight directory (docs/flight-format.md)."""

    name = "flight-directory"
    suffixes: tuple[str, ...] = ()

    def sniff(self, path: Path, head: bytes) -> bool:
        return Path(path).is_dir()

    def load(self, path: Path, opts: LoadOptions) -> LoadedLog:
        from vgnav.io.flight_reader import read_flight

        bad = opts.log_specific
        if bad:
            flags = ", ".join(bad)
            raise VgnavError(f"{path}: {flags} appl{'ies' if len(bad) == 1 else 'y'} to flight logs "
                             "(.ulg, .bin) only; a flight directory has one IMU (imu0) and its fixes "
                             "(fix0) already carry their delays and sigmas")
        flight = read_flight(path, check_images=opts.check_images)
        log = flight.extra.get("log") if isinstance(flight.extra.get("log"), dict) else {}
        instances = log.get("instances") if isinstance(log.get("instances"), dict) else {}
        return LoadedLog(flight=flight, instances=instances)
