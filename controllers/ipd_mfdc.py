"""iPD-MFDDC: the iPD inner loop plus the data-driven compensator, eq. (43)."""

from __future__ import annotations

from controllers.base import Controller, Pair, gain_times
from controllers.ipd import IPD
from controllers.weights import Weights
from heli_hil.config import FilterConfig, IpdConfig
from heli_hil.references import RefSample


class IPDMFDC(Controller):
    """u = u_mfc + (w_u*)^T phi_u (eq. 43), with phi_u of eq. (56) evaluated on the
    tracking error: phi_u = (e_theta, e_psi, e_theta', e_psi', int e_theta, int e_psi)."""

    name = "ipd_mfdc"

    def __init__(self, ipd: IpdConfig, w_u: Weights, filt: FilterConfig, dt: float):
        self.inner = IPD(ipd, filt, dt)
        self._w = w_u
        self.u_ddc: Pair = (0.0, 0.0)

    def reset(self) -> None:
        self.inner.reset()
        self.u_ddc = (0.0, 0.0)

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        u_mfc = self.inner.mfc(y, ref, u_prev)
        self.u_ddc = gain_times(self._w, self.inner.track.vector())
        return (u_mfc[0] + self.u_ddc[0], u_mfc[1] + self.u_ddc[1])

    def internals(self) -> dict[str, float]:
        return {**self.inner.internals(), "u_ddc_theta": self.u_ddc[0], "u_ddc_psi": self.u_ddc[1]}
