"""A minimal progress bar on stderr (no dependency needed for this)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Progress over ``total`` units, redrawn at most 10 times a second.

    Shown only when the stream is a terminal (or ``force`` is set), so logs and
    tests stay clean. Use as a context manager and call :meth:`update`.
    """

    def __init__(self, total: float, label: str, *, stream: TextIO | None = None,
                 force: bool = False) -> None:
        self.total = max(float(total), 1e-12)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = force or bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = 0.0
        self._t_start = time.monotonic()
        self._t_draw = 0.0

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, exc_type: object, *_exc: object) -> None:
        if self.enabled:
            self._draw(final=exc_type is None)  # an interrupted or failed job shows where it stopped
            self.stream.write("\n")
            self.stream.flush()

    def update(self, n: float = 1.0) -> None:
        """Advance by ``n`` units."""
        self.done = min(self.done + n, self.total)
        now = time.monotonic()
        if self.enabled and now - self._t_draw > 0.1:
            self._t_draw = now
            self._draw()

    def _draw(self, final: bool = False) -> None:
        frac = 1.0 if final else self.done / self.total
        width = 30
        bar = "#" * int(round(frac * width))
        elapsed = time.monotonic() - self._t_start
        self.stream.write(f"\r{self.label} [{bar:<{width}}] {100 * frac:5.1f}% {elapsed:6.1f}s")
        self.stream.flush()
