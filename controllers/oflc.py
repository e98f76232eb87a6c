"""Optimal feedback linearisation control, eqs. (47)-(49)."""

from __future__ import annotations

from typing import ClassVar

from heli_hil.config import ControllerParams, FilterConfig, Row6
from heli_hil.controllers.base import (
    Controller,
    ControllerContext,
    Pair,
    TrackingError,
    gain_times,
)
from heli_hil.model import HeliParams, drift, input_gains
from heli_hil.references import RefSample


class OflcParams(ControllerParams):
    """controllers.oflc: the gain K_oflc of eq. (49), rows (pitch, yaw) over
    Gamma_d - Gamma_e of eq. (48)."""

    gain: tuple[Row6, Row6]

    # heli-experiment tune (docs/identify-and-tune.md): the proportional, derivative and
    # integral gain of each axis on its own error (the cross terms stay as given)
    tunables: ClassVar[dict[str, tuple[float, float]]] = {
        "gain.0.0": (2.0, 80.0), "gain.0.2": (0.5, 40.0), "gain.0.4": (0.5, 40.0),
        "gain.1.1": (2.0, 80.0), "gain.1.3": (0.5, 40.0), "gain.1.5": (0.5, 40.0),
    }  # fmt: skip


class OFLC(Controller):
    """u = G^-1(y) [ -F(y, y'_e) + K_oflc (Gamma_d - Gamma_e) ] (eq. 48) on the nominal
    model (47). As written in eq. (48) there is no y_d'' feed-forward term."""

    name = "oflc"
    Params = OflcParams
    batchable = True

    def __init__(self, cfg: OflcParams, params: HeliParams, filt: FilterConfig, dt: float):
        self._gain = cfg.gain
        self._p = params
        self._track = TrackingError(filt, dt)

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> OFLC:
        return cls(ctx.params(OflcParams), ctx.plant, ctx.derivative_filter, ctx.period_s)

    def reset(self) -> None:
        self._track.reset()

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        tr = self._track
        tr.update(y, ref)
        f1, f2 = drift(self._p, y[0], tr.dy[0], tr.dy[1])
        k1, k2 = gain_times(self._gain, tr.vector())  # K (Gamma_e - Gamma_d)
        v1, v2 = -f1 - k1, -f2 - k2
        g11, g12, g21, g22 = input_gains(self._p, y[0])
        det = g11 * g22 - g12 * g21
        return ((g22 * v1 - g12 * v2) / det, (g11 * v2 - g21 * v1) / det)
