"""The shipped controllers over a batch of draws, compiled: each one's whole step, the
tracking error (the eq. (6)-(7) filters, heli_hil.filters.derivative_step, and each
axis's e, e' and int e, controllers.base.axis_errors) and then its law, in one call a
period over every draw (docs/campaigns.md, *Batches*). The laws are the functions that
fly one draw on Python floats (controllers.ipd.ipd_law, ipd_mfsmc.smc_axis,
ipd_mfdc.compensated, lqr.pid_ff, oflc.oflc_law with heli_hil.model's drift_at and
gains_at), registered here for numba to compile where the kernels call them: the same
operations in the same order, so a draw of a batch has the bits it has alone. Imported
only for a batch; the machine code is cached (`cache=True`) in a folder named by the
sources' hash (heli_hil.jit), so an edit to a law in another module compiles afresh."""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable

from heli_hil.controllers.base import axis_errors, gain_times
from heli_hil.controllers.ipd import ipd_law
from heli_hil.controllers.ipd_mfdc import compensated
from heli_hil.controllers.ipd_mfsmc import smc_axis, switching_term
from heli_hil.controllers.lqr import pid_ff
from heli_hil.controllers.oflc import oflc_law
from heli_hil.filters import derivative_step
from heli_hil.jit import numba
from heli_hil.model import drift_at, gains_at, yaw_inertia

for _law in (derivative_step, axis_errors, gain_times, ipd_law, switching_term, smc_axis,
             compensated, pid_ff, oflc_law, drift_at, gains_at, yaw_inertia):  # fmt: skip
    register_jitable(_law)  # callable from the kernels, compiled: the Python function stays

A = np.ndarray  # over the draws (the state: rows over the draws)
# No fastmath: IEEE operations in the source's order. numpy's error model: a division by
# zero is IEEE's inf or NaN, not a ZeroDivisionError checked at every division (a third
# of a draw's time), so that draw's volts are not finite and it alone is faulted at that
# step, as a flight alone is when its division raises (heli_hil.contract).
_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def _track(j: int, y1: A, y2: A, pos: tuple, vel: tuple, s: A, filt: tuple, h: float,
           first: bool) -> None:  # fmt: skip
    """Draw j's step of controllers.base.TrackingError, in place in the rows `s`: 0-3 the
    two filters' states (at the first sample they start at rest on it), then (e, int e,
    y', y'', e') of pitch and yaw."""
    a, b, c, d, x_per_u = filt
    for i in range(2):
        y = y1[j] if i == 0 else y2[j]
        x0, x1 = s[2 * i, j], s[2 * i + 1, j]
        if first:
            x0, x1 = x_per_u[0] * y, x_per_u[1] * y
        x0, x1, dy, ddy, _ = derivative_step(x0, x1, y, a, b, c, d)
        e, de, ie = axis_errors(y, pos[i], vel[i], dy, s[4 + i, j], s[6 + i, j], h, first)
        s[2 * i, j], s[2 * i + 1, j] = x0, x1
        s[4 + i, j], s[6 + i, j], s[8 + i, j], s[10 + i, j], s[12 + i, j] = e, ie, dy, ddy, de


@_jit
def track(y1: A, y2: A, pos: tuple, vel: tuple, last: A, filt: tuple, h: float,
          first: bool) -> A:  # fmt: skip
    """TrackingError.update for every draw (a user's controller on a batch): new rows
    from the last step's."""
    s = last.copy()
    for j in range(y1.shape[0]):
        _track(j, y1, y2, pos, vel, s, filt, h, first)
    return s


@_jit
def _z(s: A, j: int) -> tuple:
    """Draw j's z = (e_theta, e_psi, e_theta', e_psi', int e_theta, int e_psi)."""
    return (s[4, j], s[5, j], s[12, j], s[13, j], s[6, j], s[7, j])


@_jit
def _inner(j: int, s: A, acc: tuple, up1: A, up2: A, axes: tuple) -> tuple:  # fmt: skip
    """Draw j's iPD inner loop after its tracking step: u_mfc, h_hat in rows 14-15."""
    h, u = ipd_law((s[10, j], s[11, j]), (up1[j], up2[j]), acc, (s[4, j], s[5, j]),
                   (s[12, j], s[13, j]), axes)  # fmt: skip
    s[14, j], s[15, j] = h
    return u


@_jit
def ipd(y1: A, y2: A, pos: tuple, vel: tuple, acc: tuple, s: A, filt: tuple, h: float,
        first: bool, up1: A, up2: A, axes: tuple) -> A:  # fmt: skip
    """controllers.ipd.IPD's step for every draw: the volts, rows (pitch, yaw)."""
    out = np.empty((2, y1.shape[0]))
    for j in range(y1.shape[0]):
        _track(j, y1, y2, pos, vel, s, filt, h, first)
        out[0, j], out[1, j] = _inner(j, s, acc, up1, up2, axes)
    return out


@_jit
def ipd_mfsmc(y1: A, y2: A, pos: tuple, vel: tuple, acc: tuple, s: A, filt: tuple, h: float,
              first: bool, up1: A, up2: A, axes: tuple, surfaces: tuple) -> A:  # fmt: skip
    """controllers.ipd_mfsmc.IPDMFSMC's step for every draw: s in rows 16-17, u_smc in
    18-19."""
    out = np.empty((2, y1.shape[0]))
    for j in range(y1.shape[0]):
        _track(j, y1, y2, pos, vel, s, filt, h, first)
        u_mfc = _inner(j, s, acc, up1, up2, axes)
        for i in range(2):
            s[16 + i, j], s[18 + i, j], out[i, j] = smc_axis(
                u_mfc[i], s[4 + i, j], s[12 + i, j], surfaces[i]
            )
    return out


@_jit
def ipd_mfdc(y1: A, y2: A, pos: tuple, vel: tuple, acc: tuple, s: A, filt: tuple, h: float,
             first: bool, up1: A, up2: A, axes: tuple, w_u: tuple, probed: bool,
             p: tuple) -> A:  # fmt: skip
    """controllers.ipd_mfdc.IPDMFDC's step for every draw: u_mfc in rows 16-17, u_ddc in
    18-19."""
    out = np.empty((2, y1.shape[0]))
    for j in range(y1.shape[0]):
        _track(j, y1, y2, pos, vel, s, filt, h, first)
        u_mfc = _inner(j, s, acc, up1, up2, axes)
        s[16, j], s[17, j] = u_mfc
        s[18, j], s[19, j], out[0, j], out[1, j] = compensated(u_mfc, w_u, _z(s, j), probed, p)
    return out


@_jit
def lqr(y1: A, y2: A, pos: tuple, vel: tuple, acc: tuple, s: A, filt: tuple, h: float,
        first: bool, u_ff: float, gain: tuple) -> A:  # fmt: skip
    """controllers.lqr.LQR's step for every draw."""
    out = np.empty((2, y1.shape[0]))
    for j in range(y1.shape[0]):
        _track(j, y1, y2, pos, vel, s, filt, h, first)
        out[0, j], out[1, j] = pid_ff(u_ff, gain, _z(s, j))
    return out


@_jit
def oflc(y1: A, y2: A, pos: tuple, vel: tuple, acc: tuple, s: A, filt: tuple, h: float,
         first: bool, terms: tuple, gain: tuple) -> A:  # fmt: skip
    """controllers.oflc.OFLC's step for every draw (eq. 48 at each draw's pitch)."""
    out = np.empty((2, y1.shape[0]))
    for j in range(y1.shape[0]):
        _track(j, y1, y2, pos, vel, s, filt, h, first)
        out[0, j], out[1, j] = oflc_law(terms, gain, y1[j], s[8, j], s[9, j], _z(s, j))
    return out
