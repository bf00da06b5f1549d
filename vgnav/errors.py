"""User-facing error types.

Every error caused by user input (a malformed file, a bad flag) is a
:class:`VgnavError`. The CLI prints its message on one line and exits with
status 2; library users can catch it. Programming errors stay ordinary
exceptions.
"""

from __future__ import annotations

from pathlib import Path


class VgnavError(Exception):
    """An error caused by user input, reported without a traceback."""


class FormatError(VgnavError):
    """A malformed input file.

    Args:
        path: the offending file.
        message: what was wrong and what was expected.
        line: 1-based line number in the file, if the problem is on one line.
        field: column or key name, if the problem is in one field.
    """

    def __init__(self, path: str | Path, message: str, *, line: int | None = None,
                 field: str | None = None) -> None:
        self.path = Path(path)
        self.line = line
        self.field = field
        self.detail = message
        where = str(self.path)
        if line is not None:
            where += f":{line}"
        if field is not None:
            where += f": field '{field}'"
        super().__init__(f"{where}: {message}")
