"""`heli-experiment excite`: a closed-loop flight that identifies well (docs/identify-and-tune.md).

The loop (excite.controller, iPD by default) tracks a multisine about a hover point,
and a random telegraph signal of excite.command_v volts is added to its command: the
reference moves the arm through pitch and yaw (the gravity, Coriolis and inertia terms
of eq. 2), the telegraph excites the input gains at frequencies the loop does not
follow. Everything goes through the clamps and the service's supervision as any flight
does; the log is the service's `--log` (heli_hil.flightlog), or an offline run's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from heli_hil.config import Config, ControllerParams, ExciteConfig
from heli_hil.controller import Controller, ControllerContext, Pair
from heli_hil.csvio import write_columns
from heli_hil.references import RefSample
from heli_hil.units import deg2rad

SECTION = "excited"  # the wrapper's section: controllers.excited (written by `plan`)
REFERENCE_STEP_S = 0.001  # the reference file's sampling (derivatives from the samples)


def fade(cfg: ExciteConfig, t: np.ndarray | float) -> np.ndarray:
    """The excitation's envelope: 0 before start_s, a 4 s raised cosine up to 1, and
    down again over the last 3 s, so the flight begins and ends at the hover point."""
    t = np.asarray(t, dtype=float)
    up = np.clip((t - cfg.start_s) / 4.0, 0.0, 1.0)
    down = np.clip((cfg.duration_s - t) / 3.0, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(math.pi * np.minimum(up, down))


def multisine(cfg: ExciteConfig, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(theta_d, psi_d), rad: per axis `components` sines log-spaced over band_hz with
    Schroeder phases (a low crest factor), scaled to amplitude_deg at their peak, the
    yaw's frequencies between the pitch's so the two axes are not in step."""
    f = np.geomspace(*cfg.band_hz, 2 * cfg.components)
    out = []
    for axis, freqs in enumerate((f[0::2], f[1::2])):
        n = len(freqs)
        phases = -math.pi * np.arange(n) * (np.arange(n) + 1) / n
        s = np.sin(2.0 * math.pi * np.outer(t, freqs) + phases).sum(axis=1)
        grid = np.linspace(0.0, 1.0 / cfg.band_hz[0], 20001)
        peak = np.abs(np.sin(2.0 * math.pi * np.outer(grid, freqs) + phases).sum(axis=1)).max()
        centre = deg2rad(cfg.hover_deg[axis])
        out.append(centre + deg2rad(cfg.amplitude_deg[axis]) * fade(cfg, t) * s / peak)
    return out[0], out[1]


def write_reference(cfg: ExciteConfig, path: Path) -> Path:
    """The excitation reference as a reference file (t, theta_deg, psi_deg): what
    `heli-hil --reference FILE.csv` flies."""
    t = np.arange(0.0, cfg.duration_s + 1.0, REFERENCE_STEP_S)
    th, ps = multisine(cfg, t)
    write_columns(path, {"t": t, "theta_deg": np.degrees(th), "psi_deg": np.degrees(ps)})
    return path


class ExcitedParams(ControllerParams):
    """controllers.excited: the loop excited (a --controller spec) and the telegraph."""

    inner: str
    command_v: tuple[float, float]
    hold_s: float
    start_s: float
    duration_s: float
    seed: int


def telegraph(p: ExcitedParams, period_s: float) -> np.ndarray:
    """(periods, 2): the random telegraph, volts, faded as the reference is: each hold
    (hold_s) keeps or flips each axis's sign with equal chance, from its own seed."""
    n = round((p.duration_s + 1.0) / period_s) + 1
    per_hold = max(1, round(p.hold_s / period_s))
    rng = np.random.default_rng([p.seed, 35])
    flips = rng.integers(0, 2, size=(n // per_hold + 1, 2))
    signs = np.where(np.cumsum(flips, axis=0) % 2 == 0, 1.0, -1.0)
    signs = np.repeat(signs, per_hold, axis=0)[:n]
    shape = ExciteConfig(duration_s=p.duration_s, start_s=p.start_s)
    env = fade(shape, np.arange(n) * period_s)
    return signs * env[:, None] * np.asarray(p.command_v)


class Excited(Controller):
    """The excited loop: the inner controller's volts plus the telegraph of period k
    (internals u_excite_theta, u_excite_psi beside the inner's own)."""

    name = SECTION
    Params = ExcitedParams

    def __init__(self, inner: Controller, signal: np.ndarray, period_s: float):
        self.inner, self._signal, self._dt = inner, signal, period_s
        self._last: Pair = (0.0, 0.0)

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> Excited:
        from heli_hil.controllers.registry import make_controller

        p = ctx.params(ExcitedParams)
        inner = make_controller(p.inner, ctx.config)
        return cls(inner, telegraph(p, ctx.period_s), ctx.period_s)

    def reset(self) -> None:
        self.inner.reset()
        self._last = (0.0, 0.0)

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        # the inner loop is given the volts applied less the telegraph's share: what it
        # applied itself (an iPD's eq. 5 would otherwise sum the telegraph up)
        own = (u_prev[0] - self._last[0], u_prev[1] - self._last[1])
        u = self.inner.step(t, y, ref, own)
        k = min(max(round(t / self._dt), 0), len(self._signal) - 1)
        d = self._signal[k]
        self._last = (float(d[0]), float(d[1]))
        return u[0] + self._last[0], u[1] + self._last[1]

    def internals(self) -> dict[str, float]:
        return {**self.inner.internals(), "u_excite_theta": self._last[0],
                "u_excite_psi": self._last[1]}  # fmt: skip


SPEC = f"{__name__}:Excited"  # the --controller spec of the excited loop


def plan(cfg: Config) -> Config:
    """`cfg` with controllers.excited set from its excite section: the config the
    excitation flight flies (heli-hil takes it as --config, as the offline run does)."""
    e = cfg.excite
    section = {"inner": e.controller, "command_v": list(e.command_v), "hold_s": e.hold_s,
               "start_s": e.start_s, "duration_s": e.duration_s, "seed": e.seed}  # fmt: skip
    return cfg.updated({"controllers": {SECTION: section}, "run": {"duration_s": e.duration_s}})
