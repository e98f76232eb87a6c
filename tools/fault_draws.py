"""`heli-experiment montecarlo --faults` (docs/campaigns.md): every fault kind of
docs/faults.md that the simulated rig takes in process (the encoder and amplifier
faults; the bus faults need the bus) injected at a random time into every draw, flown
by the service's own loop over the `sim` backend in lockstep, and how each check
caught it: the detection time's distribution and whether the error stayed bounded."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from heli_hil.config import Config
from heli_hil.controllers.registry import make_controller
from heli_hil.device_sim.board_backend import SimBackend
from heli_hil.device_sim.faults import parse_fault
from heli_hil.references import reference_of
from heli_hil.safety import State
from heli_hil.service import Service
from heli_hil.telemetry import NoTelemetry
from heli_hil.tools.fault_campaign import (
    FAULTS,
    label,
    trip_time,
    true_peak_error,
    what_tripped,
)
from heli_hil.tools.uncertainty import draw
from heli_hil.units import deg2rad, rad2deg

IN_PROCESS = [f for f in FAULTS if f["target"] != "bus"]  # what the sim backend takes
ONSET_S = (4.0, 12.0)  # the fault's onset, drawn uniformly: after lift-off, while tracking
AFTER_S = 7.0  # the flight goes on this long after the onset
BOUNDED_DEG = 10.0  # a fault is bounded where the true error before detection stays below


def onset(seed: int, index: int, fault_no: int) -> float:
    """The onset of fault `fault_no` in draw `index`: from (seed, index, fault) alone."""
    return float(np.random.default_rng([seed, index, 1 + fault_no]).uniform(*ONSET_S))


class FaultFlyer:
    """Flies one (draw, controller, fault) through the service's loop and makes its row
    (a task of one row): a picklable callable for the engines of tools.montecarlo."""

    def __init__(self, cfg: Config, specs: dict[str, str], seed: int):
        self.cfg, self.specs, self.seed = cfg, specs, seed

    def __call__(self, job: tuple[int, str, int]) -> list[dict[str, Any]]:
        index, name, k = job
        spec = IN_PROCESS[k]
        d = draw(self.cfg, self.seed, index)
        cfg = self.cfg.with_scenario("draw", d.scenario)
        at = onset(self.seed, index, k)
        backend = SimBackend(cfg, lockstep=True, scenario="draw", seed=d.seed)
        backend.board.hw.faults.add(parse_fault({**spec, "at_s": at}), 0.0)
        svc = Service(cfg, backend, make_controller(self.specs[name], cfg),
                      reference_of(cfg, "circle"), NoTelemetry(), duration=at + AFTER_S,
                      lockstep=True)  # fmt: skip
        with backend:
            res = svc.run()
        t_trip = trip_time(cfg, res)
        tripped = res.state is State.FAULT
        check = res.detection.check if res.detection is not None else what_tripped(res.fault)
        if tripped and t_trip < at:
            end = f"tripped before the fault: {check}"
        else:
            end = f"detected {check}" if tripped else "not detected"
        peak = true_peak_error(cfg, "draw", res, spec, at, t_trip, seed=d.seed)
        return [{
            "draw": index, "controller": name, "seed": d.seed, "fault": label(spec),
            "onset_s": at, "end": end,
            "detect_s": t_trip - at if tripped and t_trip >= at else math.inf,
            "peak_error_rad": deg2rad(peak),
        }]  # fmt: skip


def jobs(draws: int, names: list[str]) -> list[tuple[int, str, int]]:
    return [(i, n, k) for i in range(draws) for n in names for k in range(len(IN_PROCESS))]


def table(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown lines: per fault, how often and by what it was detected, the detection
    time's p50/p95, the true error's p95, and the bounded share."""
    lines = ["| fault | flights | detected | by | detection p50 / p95, ms | peak true error "
             f"p95, deg | bounded (under {BOUNDED_DEG:g}°) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for fault in dict.fromkeys(r["fault"] for r in rows):
        mine = [r for r in rows if r["fault"] == fault]
        hit = [r for r in mine if r["end"].startswith("detected")]
        by: dict[str, int] = {}
        for r in hit:
            c = r["end"].removeprefix("detected ")
            by[c] = by.get(c, 0) + 1
        t = np.array([r["detect_s"] for r in hit]) * 1e3
        times = f"{np.percentile(t, 50):.0f} / {np.percentile(t, 95):.0f}" if hit else "-"
        peak = np.array([rad2deg(r["peak_error_rad"]) for r in mine])
        bounded = float(np.mean(peak < BOUNDED_DEG))
        checks = ", ".join(f"{c} {n}" for c, n in sorted(by.items(), key=lambda x: -x[1]))
        lines.append(f"| {fault} | {len(mine)} | {len(hit)} | {checks or '-'} | {times} | "
                     f"{np.percentile(peak, 95):.2f} | {bounded:.0%} |")  # fmt: skip
    early = [r for r in rows if r["end"].startswith("tripped before")]
    lines += ["", f"Tripped before the fault's onset (false alarms): {len(early)} of {len(rows)}."]
    lines += [f"- draw {r['draw']} {r['controller']} {r['fault']}: {r['end']}" for r in early]
    return lines
