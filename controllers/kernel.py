"""The shipped controllers' tracking error over a batch of draws, compiled: the eq. (6)-(7)
filters (heli_hil.filters.derivative_step) and each axis's e, e' and int e
(controllers.base.axis_errors), compiled by numba and run over every draw in one call a
period (docs/campaigns.md, *Batches*). The same functions fly one draw on Python floats,
so a draw of a batch has the bits it has alone. Imported only for a batch; the machine
code is cached beside the sources (`cache=True`)."""

from __future__ import annotations

import numba
import numpy as np

from heli_hil.controllers.base import axis_errors
from heli_hil.filters import derivative_step

_filter = numba.njit(cache=True)(derivative_step)
_errors = numba.njit(cache=True)(axis_errors)


@numba.njit(cache=True)
def track(
    y1: np.ndarray, y2: np.ndarray, pos1: float, pos2: float, vel1: float, vel2: float,
    last: np.ndarray, a: tuple, b: tuple, c: tuple, d: tuple, x_per_u: tuple, h: float,
    first: bool,
) -> np.ndarray:  # fmt: skip
    """Both axes' step of controllers.base.TrackingError for every draw, from the last
    step's rows `last` (at the first sample: the filters start at rest on it): rows
    0-3 the two filters' states, then (e, int e, y', y'', e') of pitch and yaw."""
    n = y1.shape[0]
    out = np.empty((14, n))
    for j in range(n):
        for i in range(2):
            y = y1[j] if i == 0 else y2[j]
            x0, x1 = last[2 * i, j], last[2 * i + 1, j]
            if first:
                x0, x1 = x_per_u[0] * y, x_per_u[1] * y
            x0, x1, dy, ddy, _ = _filter(x0, x1, y, a, b, c, d)
            pos, vel = (pos1, vel1) if i == 0 else (pos2, vel2)
            e, de, ie = _errors(y, pos, vel, dy, last[4 + i, j], last[6 + i, j], h, first)
            out[2 * i, j], out[2 * i + 1, j] = x0, x1
            out[4 + i, j], out[6 + i, j], out[8 + i, j] = e, ie, dy
            out[10 + i, j], out[12 + i, j] = ddy, de
    return out
