"""The helicopter's physics: eqs. (1)-(2) integrated by RK4, with the pitch stops and the
scenario's uncertainty (Section V-C). The volts it is given are what the motors get: the
amplifiers' rails are the rig's (heli_hil.rig, applied by device_sim.hardware)."""

from __future__ import annotations

import math

from heli_hil.config import Config, ScenarioConfig
from heli_hil.device_sim.scenario import Uncertainty
from heli_hil.model import HeliParams

State = tuple[float, float, float, float]


class Plant:
    """The true helicopter. `advance` holds motor voltages (zero-order hold) for a span
    of time and integrates with RK4 in `substeps` equal steps per control period."""

    def __init__(
        self,
        params: HeliParams,
        unc: Uncertainty,
        pitch_stops: tuple[float, float],
        rest_pose: tuple[float, float],
    ):
        self.p = params
        self.unc = unc
        self.pitch_stops = pitch_stops
        self.rest_pose = rest_pose
        self.state: State = (rest_pose[0], rest_pose[1], 0.0, 0.0)

    @classmethod
    def from_config(cls, cfg: Config, scenario: ScenarioConfig) -> Plant:
        return cls(
            scenario.params(cfg.rig.params),
            Uncertainty.from_config(scenario),
            cfg.rig.si("pitch_stops_deg"),
            cfg.rig.si("rest_pose_deg"),
        )

    def reset(self) -> None:
        """Back to rest on the lower pitch stop."""
        self.state = (self.rest_pose[0], self.rest_pose[1], 0.0, 0.0)

    def advance(
        self, u: tuple[float, float], span: float, substeps: int, dist: tuple[float, float]
    ) -> State:
        """Integrate for `span` s with motor voltages `u` held and drift disturbance `dist`."""
        vp, vy = u
        p = self.p
        sg11, sg12, sg21, sg22 = self.unc.gain_scale
        ml2 = p.m_heli * p.l_cm * p.l_cm
        mgl = p.m_heli * p.gravity * p.l_cm
        l1 = p.lambda1
        # eq. (2): constant parts of the pitch row
        tp = (sg11 * p.k_pp * vp + sg12 * p.k_py * vy) / l1 + dist[0]
        ty = sg21 * p.k_yp * vp + sg22 * p.k_yy * vy
        bp, by, jy, df2 = p.b_p, p.b_y, p.j_eq_y, dist[1]
        sin, cos = math.sin, math.cos

        # eq. (2) inlined with the uncertainty, not through heli_hil.model.accelerations:
        # twice as fast (docs/benchmarks.md, the offline control core)
        def deriv(th: float, dth: float, dps: float) -> tuple[float, float]:
            s, c = sin(th), cos(th)
            sc = s * c
            ddth = tp - (ml2 * dps * dps * sc + bp * dth + mgl * c) / l1
            ddps = (ty + 2.0 * ml2 * dth * dps * sc - by * dps) / (jy + ml2 * c * c) + df2
            return ddth, ddps

        lo, hi = self.pitch_stops
        th, ps, dth, dps = self.state
        h = span / substeps
        h2, h6 = h / 2.0, h / 6.0
        for _ in range(substeps):
            a1, b1 = deriv(th, dth, dps)
            a2, b2 = deriv(th + h2 * dth, dth + h2 * a1, dps + h2 * b1)
            a3, b3 = deriv(th + h2 * (dth + h2 * a1), dth + h2 * a2, dps + h2 * b2)
            a4, b4 = deriv(th + h * (dth + h2 * a2), dth + h * a3, dps + h * b3)
            th += h6 * (dth + 2.0 * (dth + h2 * a1) + 2.0 * (dth + h2 * a2) + (dth + h * a3))
            ps += h6 * (dps + 2.0 * (dps + h2 * b1) + 2.0 * (dps + h2 * b2) + (dps + h * b3))
            dth += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            dps += h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            # the stops are inelastic: the pitch arm stops dead on them
            if th < lo:
                th, dth = lo, max(dth, 0.0)
            elif th > hi:
                th, dth = hi, min(dth, 0.0)
        self.state = (th, ps, dth, dps)
        return self.state
