"""Elementwise math that takes a float or a numpy array of draws alike.

A Monte Carlo campaign flies N plants at once through the same equations as one flight
(docs/campaigns.md, *Batches*): the plant's and the controllers' state is then an
array with one entry per draw. These functions give math's for a float and numpy's
for an array; on this machine both give the same bits (tests/test_batched.py), so a
batched flight equals the flights of its draws one by one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields
from typing import Any, TypeVar

import numpy as np

X = TypeVar("X", float, np.ndarray)
D = TypeVar("D")


def sin(x: X) -> X:
    return np.sin(x) if isinstance(x, np.ndarray) else math.sin(x)


def cos(x: X) -> X:
    return np.cos(x) if isinstance(x, np.ndarray) else math.cos(x)


def rounded(x: X) -> X:
    """x to the nearest whole number, halves to even (an int for a number)."""
    return np.rint(x) if isinstance(x, np.ndarray) else round(x)


def sign(x: X) -> X:
    """-1, 0 or 1 by the sign of x."""
    if isinstance(x, np.ndarray):
        return np.sign(x)
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0


def clip(x: X, lo: float, hi: float) -> X:
    """x limited to [lo, hi]."""
    if isinstance(x, np.ndarray):
        return np.clip(x, lo, hi)
    return lo if x < lo else hi if x > hi else x


def stacked(items: Sequence[D]) -> D:
    """One dataclass of arrays over `items`, dataclasses of the same type: each number
    field becomes an array over the items, each tuple field a tuple of such arrays."""

    def column(values: Sequence[Any]) -> Any:
        if isinstance(values[0], tuple):
            return tuple(column(v) for v in zip(*values, strict=True))
        return np.array(values, dtype=float)

    kind = type(items[0])
    return kind(**{f.name: column([getattr(i, f.name) for i in items]) for f in fields(kind)})
