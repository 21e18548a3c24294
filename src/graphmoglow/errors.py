"""The one exception type the command line turns into a one-line message and exit code 2.

Raise `GraphMoGlowError` (or a subclass) for anything the user can fix: a malformed file,
a wrong skeleton, a bad option.  Programming errors stay ordinary exceptions.
"""

from __future__ import annotations

from pathlib import Path


class GraphMoGlowError(Exception):
    """A user-facing error: printed as one line by the CLI, which then exits with 2."""


class InputFileError(GraphMoGlowError):
    """A malformed or unusable input file, located by path and (where known) line."""

    def __init__(self, path: str | Path, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")
