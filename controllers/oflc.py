"""Optimal feedback linearisation control, eqs. (47)-(49)."""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from heli_hil.config import ControllerParams, FilterConfig, Row6
from heli_hil.controllers.base import (
    Controller,
    ControllerContext,
    Gain,
    Pair,
    TrackingError,
    gain_times,
)
from heli_hil.model import HeliParams, Terms, drift_at, gains_at
from heli_hil.references import RefSample


def oflc_law(k: Terms, gain: Gain, theta: float, dtheta: float, dpsi: float,
             z: tuple[float, ...]) -> Pair:  # fmt: skip
    """u = G^-1(y) [ -F(y, y'_e) + K_oflc (Gamma_d - Gamma_e) ] (eq. 48) on the nominal
    model's terms `k` (heli_hil.model), at the pitch theta and the filtered rates, with
    z = Gamma_e - Gamma_d the tracking error. On floats for one flight;
    controllers/kernel.py compiles it for a batch of draws."""
    s, c = math.sin(theta), math.cos(theta)
    f1, f2 = drift_at(k, s, c, dtheta, dpsi)
    k1, k2 = gain_times(gain, z)  # K (Gamma_e - Gamma_d)
    v1, v2 = -f1 - k1, -f2 - k2
    g11, g12, g21, g22 = gains_at(k, c)
    det = g11 * g22 - g12 * g21
    return ((g22 * v1 - g12 * v2) / det, (g11 * v2 - g21 * v1) / det)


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
        self._terms = params.terms
        self._track = TrackingError(filt, dt)

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> OFLC:
        return cls(ctx.params(OflcParams), ctx.plant, ctx.derivative_filter, ctx.period_s)

    def reset(self) -> None:
        self._track.reset()

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        tr = self._track
        if type(y[0]) is np.ndarray:  # a batch of draws: compiled (controllers/kernel.py)
            return tr.batched("oflc", y, ref, 0, self._terms, self._gain)[0]
        tr.update(y, ref)
        return oflc_law(self._terms, self._gain, y[0], tr.dy[0], tr.dy[1], tr.vector())
