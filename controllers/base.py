"""The tracking-error bookkeeping the shipped controllers share, beside the interface
they implement (heli_hil.controller, the core's: re-exported here, so that a user's
controller may import either, docs/controllers.md)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from heli_hil.config import FilterConfig
from heli_hil.controller import Controller, ControllerContext, Pair
from heli_hil.filters import DerivativeFilter
from heli_hil.references import RefSample

__all__ = ["Controller", "ControllerContext", "Gain", "Pair", "TrackingError", "gain_times"]

TRACK_ROWS = 14  # a batch's tracking state: controllers/kernel.py's rows


class TrackingError:
    """Per-axis e = y - y_d, its derivative from the eq. (6) filter and y_d', its
    trapezoidal integral, and the eq. (7) estimate of y''."""

    def __init__(self, filt: FilterConfig, dt: float):
        self._h = 0.5 * dt  # the trapezoid's h / 2
        self._filters = (
            DerivativeFilter(filt.omega_cf, filt.zeta, dt),
            DerivativeFilter(filt.omega_cf, filt.zeta, dt),
        )
        f = self._filters[0]  # a batch's: the filters' constants, for the compiled step
        self.filt = (*f.coefficients(), f.at_rest(1.0))
        self.reset()

    def reset(self) -> None:
        for f in self._filters:
            f.reset()
        self.e: Pair = (0.0, 0.0)
        self.de: Pair = (0.0, 0.0)
        self.ie: Pair = (0.0, 0.0)
        self.dy: Pair = (0.0, 0.0)
        self.ddy: Pair = (0.0, 0.0)
        self._first = True

    def update(self, y: Pair, ref: RefSample) -> None:
        """Take sample y(k) against reference sample ref(k)."""
        if type(y[0]) is np.ndarray:  # a batch of draws: compiled (controllers/kernel.py)
            self._update_batch(y, ref)
            return
        d1, dd1 = self._filters[0].update(y[0])
        d2, dd2 = self._filters[1].update(y[1])
        h, first, (e1, e2), (i1, i2) = self._h, self._first, self.e, self.ie
        e1, de1, i1 = axis_errors(y[0], ref.pos[0], ref.vel[0], d1, e1, i1, h, first)
        e2, de2, i2 = axis_errors(y[1], ref.pos[1], ref.vel[1], d2, e2, i2, h, first)
        self._first = False
        self.e, self.de, self.ie = (e1, e2), (de1, de2), (i1, i2)
        self.dy, self.ddy = (d1, d2), (dd1, dd2)

    def _update_batch(self, y: Pair, ref: RefSample) -> None:
        """A user's controller on a batch: each step's errors are new arrays."""
        if self._first:
            self._state = np.zeros((TRACK_ROWS, np.shape(y[0])[0]))
            self._kernel = compiled("track")
        s = self._state = self._kernel(y[0], y[1], ref.pos, ref.vel, self._state, self.filt,
                                       self._h, self._first)  # fmt: skip
        self._first = False
        self._views(s)

    def _views(self, s: np.ndarray) -> None:
        self.e, self.ie, self.dy, self.ddy, self.de = (s[4], s[5]), (s[6], s[7]), \
            (s[8], s[9]), (s[10], s[11]), (s[12], s[13])  # fmt: skip

    def batched(self, kernel: str, y: Pair, ref: RefSample, rows: int,
                *law: Any) -> tuple[Pair, np.ndarray]:  # fmt: skip
        """A shipped controller's whole step over a batch of draws, compiled: the kernel
        of that name (controllers/kernel.py) takes this step of the tracking error and
        then the controller's law (`law`: its constants) over every draw, in one call.
        Returns the volts and the controller's `rows` of internals (updated in place
        each step, as the tracking error's arrays here are)."""
        first = self._first
        if first:
            self._state = np.zeros((TRACK_ROWS + rows, y[0].shape[0]))
            self._kernel = compiled(kernel)
            self._views(self._state)
            self._first = False
        s = self._state
        u = self._kernel(y[0], y[1], ref.pos, ref.vel, ref.acc, s, self.filt, self._h, first,
                         *law)  # fmt: skip
        return (u[0], u[1]), s[TRACK_ROWS:]

    def vector(self) -> tuple[float, float, float, float, float, float]:
        """z = (e_theta, e_psi, e_theta', e_psi', int e_theta, int e_psi)."""
        return (self.e[0], self.e[1], self.de[0], self.de[1], self.ie[0], self.ie[1])


def compiled(name: str) -> Callable[..., np.ndarray]:
    """The compiled kernel `name` of controllers/kernel.py, looked up once a batch (numba
    is imported for batches only; an import statement costs 2.5 us a period)."""
    from heli_hil.controllers import kernel

    return getattr(kernel, name)  # type: ignore[no-any-return]


def over(x: Any, n: int) -> np.ndarray:
    """Volts over a batch's n draws as the compiled steps take them: an array as it is,
    a number (the first period's u_prev) as a new array of it."""
    return x if type(x) is np.ndarray else np.full(n, float(x))


def axis_errors(
    y: float, pos: float, vel: float, dy: float, e: float, ie: float, h: float, first: bool
) -> tuple[float, float, float]:
    """One axis's (e, e', int e) at a sample y of filtered derivative dy, against the
    reference's pos and vel, from the last sample's e and int e (the trapezoid of step
    h / 2 = dt / 2; none at the first sample). On floats for one flight;
    controllers/kernel.py compiles it for a batch of draws."""
    e_now = y - pos
    return e_now, dy - vel, ie if first else ie + h * (e + e_now)


Gain = tuple[tuple[float, ...], tuple[float, ...]]


def gain_times(gain: Gain, z: tuple[float, ...]) -> Pair:
    """The 2-vector gain @ z for a 2 x n gain, each row's sum from the left (plain floats:
    this runs every period; controllers/kernel.py compiles it for a batch)."""
    r0, r1 = gain
    a = b = 0.0
    for i in range(len(z)):
        v = z[i]
        a += r0[i] * v
        b += r1[i] * v
    return a, b
