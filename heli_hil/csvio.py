"""Time series as CSV: one header row of column names, then one row per sample."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TextIO

import numpy as np


def write_columns(target: Path | TextIO, columns: dict[str, np.ndarray], fmt: str = "%.9g") -> None:
    """Write equal-length named columns to a path or an open text file."""
    names = list(columns)
    table = np.column_stack([np.asarray(columns[n]) for n in names])
    np.savetxt(target, table, delimiter=",", header=",".join(names), comments="", fmt=fmt)


class OutputFile:
    """An output file claimed before a run: opened (so a path that cannot be written
    is refused before anything moves) without touching what it holds until `write`.
    A file this created and never wrote is removed again."""

    def __init__(self, path: Path):
        self.path = path
        self._existed = path.exists()
        self._fh: TextIO = path.open("a")
        self._written = False

    def write(self, columns: dict[str, np.ndarray]) -> None:
        self._fh.seek(0)
        self._fh.truncate()
        write_columns(self._fh, columns)
        self._written = True

    def close(self) -> None:
        self._fh.close()
        if not (self._written or self._existed):
            with contextlib.suppress(OSError):
                self.path.unlink()

    def __enter__(self) -> OutputFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
