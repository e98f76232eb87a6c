"""iPD-MFSMC: the iPD inner loop plus the model-free sliding-mode compensator,
eqs. (11)-(24), parameters (52)-(53)."""

from __future__ import annotations

from typing import Annotated, ClassVar

import numpy as np
from pydantic import Field

from heli_hil.config import ControllerParams, FilterConfig, PosPair
from heli_hil.controllers.base import Controller, ControllerContext, Pair
from heli_hil.controllers.ipd import IPD, IpdParams
from heli_hil.references import RefSample

# an axis's (lambda_i, alpha_i, k_p,i, k_d,i, E_i, eta_i, phi_i, rho_hat_i)
Surface = tuple[float, float, float, float, float, float, float, float]


def switching_term(s: float, lam: float, e_bound: float, eta: float, phi: float) -> float:
    """K_i sat(s_i / phi_i) with K_i = max(lam E phi / |s|, lam E) + eta (eqs. 19, 24).

    Inside the boundary layer (|s| <= phi) the max is lam E phi / |s|, so the product is
    lam E sign(s) + eta s / phi; outside it is (lam E + eta) sign(s). Both are
    lam E sign(s) + eta sat(s / phi), which is defined at s = 0 too."""
    r = s / phi
    sign = 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0
    return lam * e_bound * sign + eta * (-1.0 if r < -1.0 else 1.0 if r > 1.0 else r)


def smc_axis(u_mfc: float, e: float, de: float, k: Surface) -> tuple[float, float, float]:
    """One axis's (s_i, u_smc,i, u_i): the sliding surface s_i = e_i + lambda_i e_i'
    (eq. 13), u_smc,i of eqs. (22)-(23) and u_i = u_mfc,i + u_smc,i (eq. 11). On floats
    for one flight; controllers/kernel.py compiles it for a batch of draws."""
    lam, alpha, kp, kd, e_bound, eta, phi, rho_hat = k
    s = e + lam * de
    k_sat = switching_term(s, lam, e_bound, eta, phi)
    u = (lam * kp * e - (1.0 - lam * kd) * de - lam * rho_hat - k_sat) / (lam * alpha)
    return s, u, u_mfc + u


class MfsmcParams(ControllerParams):
    """controllers.ipd_mfsmc: per axis the sliding surface's lambda_i (eq. 13), eta_i of
    K_i (eq. 24), the boundary layer phi_i in (0, 1) (eq. 19), the bound E_i and the
    hypothetical estimation error rho_hat_i (eq. 18)."""

    lam: PosPair
    eta: PosPair
    phi: tuple[Annotated[float, Field(gt=0, lt=1)], Annotated[float, Field(gt=0, lt=1)]]
    e_bound: PosPair
    rho_hat: Pair

    # heli-experiment tune (docs/identify-and-tune.md): the surface and the reaching gain
    tunables: ClassVar[dict[str, tuple[float, float]]] = {
        "lam.0": (0.3, 10.0), "lam.1": (0.3, 10.0), "eta.0": (0.1, 10.0), "eta.1": (0.1, 10.0),
    }  # fmt: skip


class IPDMFSMC(Controller):
    """u_i = u_mfc,i + u_smc,i (eq. 11) with u_smc of eqs. (22)-(23) on the sliding
    surface s_i = e_i + lambda_i e_i' (eq. 13)."""

    name = "ipd_mfsmc"
    Params = MfsmcParams
    batchable = True

    def __init__(self, ipd: IpdParams, cfg: MfsmcParams, filt: FilterConfig, dt: float):
        self.inner = IPD(ipd, filt, dt)
        self._surfaces: tuple[Surface, Surface] = tuple(
            (cfg.lam[i], ipd.alpha[i], ipd.kp[i], ipd.kd[i], cfg.e_bound[i], cfg.eta[i],
             cfg.phi[i], cfg.rho_hat[i]) for i in range(2)
        )  # type: ignore[assignment]  # fmt: skip
        self.s: Pair = (0.0, 0.0)
        self.u_smc: Pair = (0.0, 0.0)

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> IPDMFSMC:
        ipd = ctx.params(IpdParams, "ipd")  # the inner loop is the iPD's (eq. 11)
        return cls(ipd, ctx.params(MfsmcParams), ctx.derivative_filter, ctx.period_s)

    def reset(self) -> None:
        self.inner.reset()
        self.s = (0.0, 0.0)
        self.u_smc = (0.0, 0.0)

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        if type(y[0]) is np.ndarray and self.inner.compiles():  # controllers/kernel.py
            u, r = self.inner.batched("ipd_mfsmc", y, ref, u_prev, 4, self._surfaces)
            self.s, self.u_smc = (r[0], r[1]), (r[2], r[3])
            return u
        u_mfc = self.inner.mfc(y, ref, u_prev)
        tr, (k1, k2) = self.inner.track, self._surfaces
        s1, c1, u1 = smc_axis(u_mfc[0], tr.e[0], tr.de[0], k1)
        s2, c2, u2 = smc_axis(u_mfc[1], tr.e[1], tr.de[1], k2)
        self.s, self.u_smc = (s1, s2), (c1, c2)
        return (u1, u2)

    def internals(self) -> dict[str, float]:
        return {
            **self.inner.internals(),
            "s_theta": self.s[0],
            "s_psi": self.s[1],
            "u_smc_theta": self.u_smc[0],
            "u_smc_psi": self.u_smc[1],
        }
