"""Atomic file replacement: write a temporary file next to the target, then rename it."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path"]


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path in ``path``'s folder that replaces ``path`` when the block succeeds.

    The block writes (and may check) the temporary file; on a clean exit it gets mode
    0644 and is renamed onto ``path`` (atomic on POSIX). On any exception it is
    removed and ``path`` is left as it was.

    Args:
        path: the file to create or replace; its folder must exist.

    Yields:
        The temporary file's path (the file exists, empty).
    """
    path = Path(path)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
