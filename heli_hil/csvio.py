"""Time series as CSV: one header row of column names, then one row per sample."""

from pathlib import Path

import numpy as np


def write_columns(path: Path, columns: dict[str, np.ndarray], fmt: str = "%.9g") -> None:
    """Write equal-length named columns to `path`."""
    names = list(columns)
    table = np.column_stack([np.asarray(columns[n]) for n in names])
    np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt=fmt)
