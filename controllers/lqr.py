"""LQR: PID with gravity feed-forward, eqs. (44)-(46), gain K_pid of eq. (45)."""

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
from heli_hil.model import HeliParams, linearised_lqi
from heli_hil.references import RefSample


def pid_ff(u_ff: float, gain: Gain, z: tuple[float, ...]) -> Pair:
    """u = [u_ff, 0] + K_pid (x_d - x) (eq. 46), with z = x - x_d the tracking error.
    On floats for one flight; controllers/kernel.py compiles it for a batch of draws."""
    fb1, fb2 = gain_times(gain, z)
    return (u_ff - fb1, -fb2)


class LqrParams(ControllerParams):
    """controllers.lqr: the gravity feed-forward gain k_ff of eq. (44) and the PID gain
    K_pid of eq. (45), rows (pitch, yaw) over (e_theta, e_psi, e_theta', e_psi',
    int e_theta, int e_psi)."""

    k_ff: float
    gain: tuple[Row6, Row6]

    # heli-experiment tune (docs/identify-and-tune.md): the proportional, derivative and
    # integral gain of each axis on its own error (the cross terms stay as given)
    tunables: ClassVar[dict[str, tuple[float, float]]] = {
        "gain.0.0": (2.0, 80.0), "gain.0.2": (0.5, 40.0), "gain.0.4": (0.5, 40.0),
        "gain.1.1": (2.0, 80.0), "gain.1.3": (0.5, 40.0), "gain.1.5": (0.5, 40.0),
    }  # fmt: skip


class LQR(Controller):
    """u = [u_ff, 0] + K_pid (x_d - x) over x = [theta, psi, theta', psi', int theta,
    int psi] (eq. 46); the integral states enter as the integral of the tracking error."""

    name = "lqr"
    Params = LqrParams
    batchable = True

    def __init__(self, cfg: LqrParams, params: HeliParams, filt: FilterConfig, dt: float):
        self._gain = cfg.gain
        # eq. (44) as k_ff * c * cos(theta_d)
        self._ff = cfg.k_ff * params.gravity_voltage(0.0)
        self._track = TrackingError(filt, dt)
        self._u_ff = 0.0

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> LQR:
        return cls(ctx.params(LqrParams), ctx.plant, ctx.derivative_filter, ctx.period_s)

    def reset(self) -> None:
        self._track.reset()

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        self._u_ff = self._ff * math.cos(ref.pos[0])
        tr = self._track
        if type(y[0]) is np.ndarray:  # a batch of draws: compiled (controllers/kernel.py)
            return tr.batched("lqr", y, ref, 0, self._u_ff, self._gain)[0]
        tr.update(y, ref)
        return pid_ff(self._u_ff, self._gain, tr.vector())

    def internals(self) -> dict[str, float]:
        return {"u_ff": self._u_ff}


def design_gain(params: HeliParams, q_diag: list[float], r_diag: list[float]) -> np.ndarray:
    """The LQR gain K = R^-1 B^T P of the linearised, integral-augmented model
    (Quanser's design behind eq. 45), from scipy's continuous Riccati solver."""
    from scipy.linalg import solve_continuous_are  # here: scipy.linalg costs 0.5 s to import

    a, b = linearised_lqi(params)
    q, r = np.diag(q_diag), np.diag(r_diag)
    p = solve_continuous_are(a, b, q, r)
    return np.linalg.solve(r, b.T @ p)
