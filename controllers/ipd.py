"""Model-free iPD control on the ultra-local model, eqs. (4)-(10), parameters (50)-(51).

This is also the inner loop of the two dual-loop controllers (ipd_mfsmc, ipd_mfdc).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import model_validator

from heli_hil.config import ControllerParams, FilterConfig
from heli_hil.controllers.base import Controller, ControllerContext, Pair, TrackingError, over
from heli_hil.references import RefSample

Axis = tuple[float, float, float]  # an axis's (alpha_i, k_p,i, k_d,i)


def ipd_law(ddy: Pair, u_prev: Pair, acc: Pair, e: Pair, de: Pair,
            axes: tuple[Axis, Axis]) -> tuple[Pair, Pair]:  # fmt: skip
    """(h_hat, u_mfc) of both axes: h_hat_i = [y_i'']_est - alpha_i u_i(k-1) (eq. 5) and
    u_mfc,i = -(h_hat_i - y_d,i'' + k_p,i e_i + k_d,i e_i') / alpha_i (eq. 10). On floats
    for one flight (one call for both axes: this runs every period);
    controllers/kernel.py compiles it for a batch of draws."""
    (a1, p1, d1), (a2, p2, d2) = axes
    h1, h2 = ddy[0] - a1 * u_prev[0], ddy[1] - a2 * u_prev[1]
    return (h1, h2), (-(h1 - acc[0] + p1 * e[0] + d1 * de[0]) / a1,
                      -(h2 - acc[1] + p2 * e[1] + d2 * de[1]) / a2)  # fmt: skip


class IpdParams(ControllerParams):
    """controllers.ipd: alpha_i of eq. (3) and the gains k_p,i, k_d,i of eq. (10), per
    axis (pitch, yaw): eqs. (50)-(51). Also the inner loop of ipd_mfsmc and ipd_mfdc."""

    alpha: tuple[float, float]
    kp: Pair
    kd: Pair

    # heli-experiment tune (docs/identify-and-tune.md): the error dynamics' gains
    tunables: ClassVar[dict[str, tuple[float, float]]] = {
        "kp.0": (0.5, 40.0), "kp.1": (0.5, 40.0), "kd.0": (0.5, 15.0), "kd.1": (0.5, 15.0),
    }  # fmt: skip

    @model_validator(mode="after")
    def _alpha_nonzero(self) -> IpdParams:
        if 0.0 in self.alpha:
            raise ValueError("alpha must be non-zero (eq. 3)")
        return self


class IPD(Controller):
    """u_mfc,i = -(h_hat_i - y_d,i'' + k_p,i e_i + k_d,i e_i') / alpha_i (eq. 10) with
    h_hat_i(k) = [y_i''(k)]_est - alpha_i u_i(k-1) (eq. 5), where u(k-1) is the voltage
    actually applied in the previous period (after the clamps)."""

    name = "ipd"
    Params = IpdParams
    batchable = True

    def __init__(self, cfg: IpdParams, filt: FilterConfig, dt: float):
        self.axes: tuple[Axis, Axis] = tuple(zip(cfg.alpha, cfg.kp, cfg.kd, strict=True))
        self.track = TrackingError(filt, dt)
        self.h_hat: Pair = (0.0, 0.0)

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> IPD:
        return cls(ctx.params(IpdParams), ctx.derivative_filter, ctx.period_s)

    def reset(self) -> None:
        self.track.reset()
        self.h_hat = (0.0, 0.0)

    def mfc(self, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        """Update the ultra-local model and return u_mfc of eq. (10)."""
        tr = self.track
        tr.update(y, ref)
        self.h_hat, u = ipd_law(tr.ddy, u_prev, ref.acc, tr.e, tr.de, self.axes)
        return u

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        if type(y[0]) is np.ndarray and self.compiles():  # a batch: controllers/kernel.py
            return self.batched("ipd", y, ref, u_prev, 0)[0]
        return self.mfc(y, ref, u_prev)

    def compiles(self) -> bool:
        """Whether a batch may take the compiled step, which holds the iPD's own eq. (5)
        and (10): not for a subclass with a law of its own (its `mfc`), whose batch goes
        through that `mfc` on the arrays (docs/controllers.md)."""
        return type(self).mfc is IPD.mfc

    def batched(self, kernel: str, y: Pair, ref: RefSample,
                u_prev: Pair, rows: int, *law: Any) -> tuple[Pair, np.ndarray]:  # fmt: skip
        """This step over a batch of draws, compiled in one call with the law after it
        (the kernel of that name in controllers/kernel.py: an outer loop's, with its
        constants `law` and its `rows` of internals): the volts, and those rows."""
        n = y[0].shape[0]
        u, r = self.track.batched(kernel, y, ref, 2 + rows, over(u_prev[0], n),
                                  over(u_prev[1], n), self.axes, *law)  # fmt: skip
        self.h_hat = (r[0], r[1])
        return u, r[2:]

    def internals(self) -> dict[str, float]:
        tr = self.track
        return {
            "h_hat_theta": self.h_hat[0],
            "h_hat_psi": self.h_hat[1],
            "e_theta": tr.e[0],
            "e_psi": tr.e[1],
            "de_theta": tr.de[0],
            "de_psi": tr.de[1],
            "int_e_theta": tr.ie[0],
            "int_e_psi": tr.ie[1],
        }
