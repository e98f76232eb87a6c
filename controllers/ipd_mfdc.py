"""iPD-MFDDC: the iPD inner loop plus the data-driven compensator, eq. (43)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from heli_hil.config import ConfigError, ControllerParams, FilterConfig
from heli_hil.controllers.base import Controller, ControllerContext, Pair, gain_times
from heli_hil.controllers.ipd import IPD, IpdParams
from heli_hil.controllers.weights import Weights, load_weights
from heli_hil.references import RefSample


def probe_eq54(scale: float) -> Callable[[float], Pair]:
    """The probing signal of eq. (54), times `scale` (V)."""

    def probe(t: float) -> Pair:
        return (
            -0.5 * scale * (math.sin(0.4 * t) + 2.0 * math.sin(1.6 * t)),
            -0.5 * scale * (math.sin(0.5 * t) + math.sin(1.9 * t) + math.sin(9.1 * t)),
        )

    return probe


def compensated(u_mfc: Pair, w_u: Weights, z: tuple[float, ...], probed: bool,
                p: Pair) -> tuple[float, float, float, float]:  # fmt: skip
    """(u_ddc, u) of eq. (43): the compensator u_ddc = (w_u*)^T phi_u, plus the probing
    signal p if `probed`, and u = u_mfc + u_ddc. On floats for one flight;
    controllers/kernel.py compiles it for a batch of draws."""
    c1, c2 = gain_times(w_u, z)
    if probed:
        c1, c2 = c1 + p[0], c2 + p[1]
    return c1, c2, u_mfc[0] + c1, u_mfc[1] + c2


class IpdMfdcParams(ControllerParams):
    """controllers.ipd_mfdc: the compensator's weights w_u* of eq. (43), a file (relative
    to the config that names it; docs/mfdc.md)."""

    weights: Path


class IPDMFDC(Controller):
    """u = u_mfc + (w_u*)^T phi_u (eq. 43), with phi_u of eq. (56) evaluated on the
    tracking error: phi_u = (e_theta, e_psi, e_theta', e_psi', int e_theta, int e_psi).

    `probe`, if given, adds an open-loop behaviour signal u'_p(t) to the compensator, as
    in the data collection of Section V-B (eq. 54)."""

    name = "ipd_mfdc"
    Params = IpdMfdcParams
    batchable = True

    def __init__(
        self,
        ipd: IpdParams,
        w_u: Weights,
        filt: FilterConfig,
        dt: float,
        probe: Callable[[float], Pair] | None = None,
    ):
        self.inner = IPD(ipd, filt, dt)
        self._w = w_u
        self._probe = probe
        self.weights_file: Path | None = None  # where w_u came from (from_config)
        self.u_mfc: Pair = (0.0, 0.0)
        self.u_ddc: Pair = (0.0, 0.0)

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> IPDMFDC:
        try:
            path = ctx.resolve(ctx.params(IpdMfdcParams).weights)
            weights = load_weights(path)
        except ConfigError as exc:
            raise ConfigError(
                f"ipd_mfdc weights (controllers.ipd_mfdc.weights, --weights): {exc}"
            ) from None
        made = cls(ctx.params(IpdParams, "ipd"), weights, ctx.derivative_filter, ctx.period_s)
        made.weights_file = path
        return made

    def reset(self) -> None:
        self.inner.reset()
        self.u_mfc = (0.0, 0.0)
        self.u_ddc = (0.0, 0.0)

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        probe = self._probe
        p = (0.0, 0.0) if probe is None else probe(t)
        if type(y[0]) is np.ndarray and self.inner.compiles():  # controllers/kernel.py
            u, r = self.inner.batched("ipd_mfdc", y, ref, u_prev, 4, self._w, probe is not None, p)
            self.u_mfc, self.u_ddc = (r[0], r[1]), (r[2], r[3])
            return u
        u_mfc = self.inner.mfc(y, ref, u_prev)
        c1, c2, u1, u2 = compensated(
            u_mfc, self._w, self.inner.track.vector(), probe is not None, p
        )
        self.u_mfc, self.u_ddc = u_mfc, (c1, c2)
        return (u1, u2)

    def source(self) -> str | None:
        return None if self.weights_file is None else f"the weights of {self.weights_file}"

    def internals(self) -> dict[str, float]:
        return {
            **self.inner.internals(),
            "u_mfc_theta": self.u_mfc[0],
            "u_mfc_psi": self.u_mfc[1],
            "u_ddc_theta": self.u_ddc[0],
            "u_ddc_psi": self.u_ddc[1],
        }
