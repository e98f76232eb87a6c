"""Model-free iPD control on the ultra-local model, eqs. (4)-(10), parameters (50)-(51).

This is also the inner loop of the two dual-loop controllers (ipd_mfsmc, ipd_mfdc).
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import model_validator

from heli_hil.config import ControllerParams, FilterConfig
from heli_hil.controllers.base import Controller, ControllerContext, Pair, TrackingError
from heli_hil.references import RefSample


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
        self._alpha, self._kp, self._kd = cfg.alpha, cfg.kp, cfg.kd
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
        a, kp, kd = self._alpha, self._kp, self._kd
        h = (tr.ddy[0] - a[0] * u_prev[0], tr.ddy[1] - a[1] * u_prev[1])
        self.h_hat = h
        return (
            -(h[0] - ref.acc[0] + kp[0] * tr.e[0] + kd[0] * tr.de[0]) / a[0],
            -(h[1] - ref.acc[1] + kp[1] * tr.e[1] + kd[1] * tr.de[1]) / a[1],
        )

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        return self.mfc(y, ref, u_prev)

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
