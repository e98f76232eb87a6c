"""A PD attitude controller with gravity feed-forward: the worked example of
docs/controllers.md. Fly it as a file or, pip-installed, by its name gravity_pd."""

from __future__ import annotations

import math

from pydantic import BaseModel, Field

from heli_hil.controllers.base import Controller, ControllerContext, Pair, TrackingError
from heli_hil.references import RefSample


class GravityPDParams(BaseModel):
    """controllers.gravity_pd of the config: PD gains per axis (pitch, yaw)."""

    kp: tuple[float, float] = Field(description="V/rad")
    kd: tuple[float, float] = Field(description="V s/rad")
    gravity_ff: bool = True  # add the volts that hold the arm against gravity (eq. 44)


class GravityPD(Controller):
    """u = u_g cos(theta_d) e_1 - Kp e - Kd e' with e = y - y_d (e' from eq. 6)."""

    name = "gravity_pd"
    Params = GravityPDParams  # installed, its section is checked as a config is loaded

    def __init__(self, ctx: ControllerContext):
        p = ctx.params(GravityPDParams)
        self.kp, self.kd = p.kp, p.kd
        self.u_g = ctx.plant.gravity_voltage(0.0) if p.gravity_ff else 0.0
        self.track = TrackingError(ctx.derivative_filter, ctx.period_s)
        self.u_ff = 0.0

    def reset(self) -> None:
        self.track.reset()
        self.u_ff = 0.0

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        tr = self.track
        tr.update(y, ref)  # e, e' (filtered) against the reference sample
        self.u_ff = self.u_g * math.cos(ref.pos[0])
        return (
            self.u_ff - self.kp[0] * tr.e[0] - self.kd[0] * tr.de[0],
            -self.kp[1] * tr.e[1] - self.kd[1] * tr.de[1],
        )

    def internals(self) -> dict[str, float]:
        return {"u_ff": self.u_ff, "e_theta": self.track.e[0], "e_psi": self.track.e[1]}
