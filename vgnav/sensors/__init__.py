"""Sensor plug-ins: one module per sensor, and the registry the core loops over.

Each sensor module (``vgnav/sensors/<name>.py``) holds its data type, file
reader/writer, conversion to measurements, factor(s), nuisance-state blocks and
simulator model, and exposes one :class:`~vgnav.sensors.base.SensorPlugin` as
``PLUGIN``. Registering a sensor is the two lines marked below; nothing else in
vgnav names it (docs/architecture.md, "Adding a sensor"). No module here imports
gtsam at import time.
"""

from __future__ import annotations

from vgnav.sensors import baro  # registration line 1 of 2: import the module
from vgnav.sensors import mag
from vgnav.sensors import gnss_vel
from vgnav.sensors.base import SensorPlugin, StateBlock

#: Every registered sensor, in the order readers, writers and ``vgnav info`` visit them.
PLUGINS: tuple[SensorPlugin, ...] = (
    baro.PLUGIN,  # registration line 2 of 2: list its plug-in
    mag.PLUGIN,
    gnss_vel.PLUGIN,
)


def plugin(name: str) -> SensorPlugin:
    """The registered plug-in called ``name``."""
    for p in PLUGINS:
        if p.name == name:
            return p
    raise KeyError(f"no sensor plug-in named {name!r}; registered: {', '.join(p.name for p in PLUGINS)}")


def known_blocks() -> tuple[StateBlock, ...]:
    """Every nuisance-state block a registered sensor declares (distinct letters)."""
    out: dict[str, StateBlock] = {}
    for p in PLUGINS:
        for b in p.blocks:
            if b.letter in out and out[b.letter] != b:
                raise ValueError(f"sensors {p.name!r} and another declare different blocks {b.letter!r}")
            out[b.letter] = b
    return tuple(out.values())
