"""The helicopter's physics: eqs. (1)-(2) integrated by RK4, with the pitch stops and the
scenario's uncertainty (Section V-C). The volts it is given are what the motors get: the
amplifiers' rails are the rig's (heli_hil.rig, applied by device_sim.hardware)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from heli_hil.config import Config, ScenarioConfig
from heli_hil.device_sim.scenario import Uncertainty
from heli_hil.elementwise import stacked
from heli_hil.model import HeliParams

State = tuple[float, float, float, float]
Terms = tuple[float, float, float, float, float, float, float]  # eq. (2)'s, Plant._terms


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
        self.reset()
        # eq. (2)'s terms that a run does not change, once: the device advances its plant
        # thousands of times a second
        p, (sg11, sg12, sg21, sg22) = params, unc.gain_scale
        ml2 = p.m_heli * p.l_cm * p.l_cm
        self._terms = (ml2, 2.0 * ml2, p.m_heli * p.gravity * p.l_cm, p.lambda1,
                       p.b_p, p.b_y, p.j_eq_y)  # fmt: skip
        self._gains = (sg11 * p.k_pp, sg12 * p.k_py, sg21 * p.k_yp, sg22 * p.k_yy)
        self._batch = None  # a batch of draws: `integrate` compiled (docs/campaigns.md)
        if isinstance(p.m_heli, np.ndarray):
            from heli_hil.device_sim.kernel import BatchIntegrator  # numba: for batches only

            n = p.m_heli.shape[0]
            self._batch = BatchIntegrator(self._terms, self._gains, pitch_stops, n)

    @classmethod
    def from_config(cls, cfg: Config, scenario: ScenarioConfig) -> Plant:
        return cls(
            scenario.params(cfg.rig.params),
            Uncertainty.from_config(scenario),
            cfg.rig.si("pitch_stops_deg"),
            cfg.rig.si("rest_pose_deg"),
        )

    @classmethod
    def batch(cls, cfg: Config, scenarios: Sequence[ScenarioConfig]) -> Plant:
        """The plants of N scenarios flown at once: each term an array over them."""
        return cls(
            stacked([s.params(cfg.rig.params) for s in scenarios]),
            stacked([Uncertainty.from_config(s) for s in scenarios]),
            cfg.rig.si("pitch_stops_deg"),
            cfg.rig.si("rest_pose_deg"),
        )

    def reset(self) -> None:
        """Back to rest on the lower pitch stop (for a batch, every draw)."""
        zero = 0.0 * self.p.m_heli  # 0.0, or zeros over a batch's draws
        self.state: State = (self.rest_pose[0] + zero, self.rest_pose[1] + zero, zero, zero)

    def pose(self) -> np.ndarray:
        """A batch's (theta, psi) as (2, N) rows."""
        if self._batch is None:
            return np.array(self.state[:2])
        return self._batch.rows(self.state)[:2]

    def advance(
        self,
        u: tuple[float, float],
        span: float,
        substeps: int,
        dist: tuple[float, float],
        held: tuple[tuple[float, float], float] | None = None,
    ) -> State:
        """Integrate for `span` s with motor voltages `u` held and drift disturbance `dist`
        (a batch: each an array over the draws, or a number for all of them). With
        `held` (volts, delay): those volts act for the first `delay` s (one RK4 step),
        `u` for the rest (the transport delay)."""
        if self._batch is not None:
            before, delay = held if held is not None else (None, None)
            self.state = self._batch(self.state, u, span, substeps, dist, before, delay)
            return self.state
        gains, terms, stops = self._gains, self._terms, self.pitch_stops
        if held is not None:
            self.state = integrate(self.state, held[0], held[1], 1, dist, gains, terms, stops)
            span = span - held[1]
        self.state = integrate(self.state, u, span, substeps, dist, gains, terms, stops)
        return self.state


def rates(th: float, dth: float, dps: float, force: tuple[float, float, float],
          terms: Terms) -> tuple[float, float]:  # fmt: skip
    """Eq. (2) with the uncertainty: (theta'', psi'') at pitch `th` and rates `dth`,
    `dps`, under `force` (the pitch row's input and drift part, the yaw row's input,
    the yaw row's drift). Inlined, not through heli_hil.model.accelerations: twice as
    fast (docs/benchmarks.md, the offline control core)."""
    tp, ty, df2 = force
    ml2, ml2x2, mgl, l1, bp, by, jy = terms
    s, c = math.sin(th), math.cos(th)
    sc = s * c
    ddth = tp - (ml2 * dps * dps * sc + bp * dth + mgl * c) / l1
    ddps = (ty + ml2x2 * dth * dps * sc - by * dps) / (jy + ml2 * c * c) + df2
    return ddth, ddps


def landed(th: float, dth: float, stops: tuple[float, float]) -> tuple[float, float]:
    """(theta, theta') onto the pitch stops: the arm stops dead on them, the speed into a
    stop is gone."""
    if th < stops[0]:
        return stops[0], max(dth, 0.0)
    if th > stops[1]:
        return stops[1], min(dth, 0.0)
    return th, dth


def integrate(
    state: State,
    u: tuple[float, float],
    span: float,
    substeps: int,
    dist: tuple[float, float],
    gains: tuple[float, float, float, float],
    terms: Terms,
    stops: tuple[float, float],
) -> State:
    """One plant's `state` after `span` s of eq. (2) with the motor volts `u` held and the
    drift disturbance `dist`, by RK4 in `substeps` equal steps, onto the pitch stops
    after each. On Python floats for one flight; device_sim.kernel compiles this same
    function, and the two it calls, for a batch of draws (docs/campaigns.md, *Batches*)."""
    vp, vy = u
    g11, g12, g21, g22 = gains
    force = ((g11 * vp + g12 * vy) / terms[3] + dist[0], g21 * vp + g22 * vy, dist[1])
    th, ps, dth, dps = state
    h = span / substeps
    h2, h6 = h / 2.0, h / 6.0
    for _ in range(substeps):  # RK4: the stages' rates, then their weighted sum
        a1, b1 = rates(th, dth, dps, force, terms)
        v2, w2 = dth + h2 * a1, dps + h2 * b1
        a2, b2 = rates(th + h2 * dth, v2, w2, force, terms)
        v3, w3 = dth + h2 * a2, dps + h2 * b2
        a3, b3 = rates(th + h2 * v2, v3, w3, force, terms)
        v4, w4 = dth + h * a3, dps + h * b3
        a4, b4 = rates(th + h * v3, v4, w4, force, terms)
        ps = ps + h6 * (dps + 2.0 * w2 + 2.0 * w3 + w4)
        dps = dps + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        th, dth = landed(th + h6 * (dth + 2.0 * v2 + 2.0 * v3 + v4),
                         dth + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4), stops)  # fmt: skip
    return (th, ps, dth, dps)
