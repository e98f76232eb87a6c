"""The tracking-error bookkeeping the shipped controllers share, beside the interface
they implement (heli_hil.controller, the core's: re-exported here, so that a user's
controller may import either, docs/controllers.md)."""

from __future__ import annotations

from heli_hil.config import FilterConfig
from heli_hil.controller import Controller, ControllerContext, Pair
from heli_hil.filters import DerivativeFilter
from heli_hil.references import RefSample

__all__ = ["Controller", "ControllerContext", "Gain", "Pair", "TrackingError", "gain_times"]


class TrackingError:
    """Per-axis e = y - y_d, its derivative from the eq. (6) filter and y_d', its
    trapezoidal integral, and the eq. (7) estimate of y''."""

    def __init__(self, filt: FilterConfig, dt: float):
        self._dt = dt
        self._filters = (
            DerivativeFilter(filt.omega_cf, filt.zeta, dt),
            DerivativeFilter(filt.omega_cf, filt.zeta, dt),
        )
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
        d1, dd1 = self._filters[0].update(y[0])
        d2, dd2 = self._filters[1].update(y[1])
        e = (y[0] - ref.pos[0], y[1] - ref.pos[1])
        if self._first:
            self._first = False
        else:
            h = 0.5 * self._dt
            self.ie = (self.ie[0] + h * (self.e[0] + e[0]), self.ie[1] + h * (self.e[1] + e[1]))
        self.e = e
        self.dy, self.ddy = (d1, d2), (dd1, dd2)
        self.de = (d1 - ref.vel[0], d2 - ref.vel[1])

    def vector(self) -> tuple[float, float, float, float, float, float]:
        """z = (e_theta, e_psi, e_theta', e_psi', int e_theta, int e_psi)."""
        return (self.e[0], self.e[1], self.de[0], self.de[1], self.ie[0], self.ie[1])


Gain = tuple[tuple[float, ...], tuple[float, ...]]


def gain_times(gain: Gain, z: tuple[float, ...]) -> Pair:
    """The 2-vector gain @ z for a 2 x n gain (plain floats: this runs every period)."""
    r0, r1 = gain
    return (
        sum(g * v for g, v in zip(r0, z, strict=True)),
        sum(g * v for g, v in zip(r1, z, strict=True)),
    )
