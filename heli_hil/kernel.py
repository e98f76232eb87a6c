"""The core's side of a batch of draws, compiled (docs/campaigns.md, *Batches*): the
contract's check that a controller's volts are finite (heli_hil.contract.CheckedBatch)
and the clamps below every controller (heli_hil.safety.clamped: the function a flight
alone calls, compiled by numba), each one call a period over every draw, in place of
numpy's four and eight. Imported only for a batch; the machine code is cached beside
the source (`cache=True`)."""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

from heli_hil.jit import numba
from heli_hil.safety import clamped

register_jitable(clamped)  # callable from the kernels, compiled: the Python function stays


@numba.njit(cache=True)
def finite(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether every draw's volts (a, b) are finite."""
    for j in range(a.shape[0]):  # noqa: SIM110 (numba compiles the loop, not a generator)
        if not (math.isfinite(a[j]) and math.isfinite(b[j])):
            return False
    return True


@numba.njit(cache=True)
def clamp(up: np.ndarray, uy: np.ndarray, pm: float, ym: float) -> tuple[bool, np.ndarray]:
    """safety.VoltageClamp.apply for every draw: (whether every command is finite, the
    clamped volts, rows pitch and yaw; the rows are incomplete when one is not)."""
    out = np.empty((2, up.shape[0]))
    for j in range(up.shape[0]):
        if not (math.isfinite(up[j]) and math.isfinite(uy[j])):
            return False, out
        out[0, j], out[1, j] = clamped(up[j], uy[j], pm, ym)
    return True, out
