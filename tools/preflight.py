"""`heli-experiment preflight`: what a controller must pass before it goes near hardware
(docs/controllers.md). It flies the controller offline on every reference in both
scenarios and on MC_DRAWS plants drawn from the Monte Carlo uncertainty model, through
the contract (heli_hil.contract), the clamps and the service's health checks, and checks
that it raises nothing and returns finite volts, trips no check, is deterministic,
really resets, steps within 10 % of the period (p99), and does not ride the clamps for
long."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from heli_hil.config import Config, ConfigError
from heli_hil.contract import CheckedController, ControllerFault
from heli_hil.controllers.registry import make_controller
from heli_hil.references import REFERENCE_NAMES, reference_of
from heli_hil.safety import AT_CLAMP, SafetyFault
from heli_hil.supervision import HealthFault
from heli_hil.tools.simulate import SimResult, simulate
from heli_hil.tools.uncertainty import draw
from heli_hil.units import rad2deg

SCENARIOS = ("nominal", "uncertain")
MC_DRAWS, MC_SEED = 4, 1  # the Monte Carlo draws it also flies (docs/campaigns.md)
STEP_SHARE = 0.10  # p99 of a step at most this share of the period
CLAMP_RIDE_S = 1.0  # the longest stretch on a clamp a flight may have (the shipped: 0.04 s)


@dataclass
class Flight:
    """One offline flight of the preflight and what it showed."""

    scenario: str
    reference: str
    end: str = "tracked"  # or the fault that ended it
    j_iae_deg: float | None = None
    clamp_s: float = 0.0  # longest stretch with a command at a clamp
    steps: list[float] = field(default_factory=list, repr=False)  # step times, s


@dataclass
class Check:
    name: str
    passed: bool | None  # None: not checked (an earlier failure stopped it)
    figure: str


def _equal(a: SimResult, b: SimResult) -> bool:
    return a.data.keys() == b.data.keys() and all(
        np.array_equal(a.data[k], b.data[k]) for k in a.data
    )


def _longest_run(mask: np.ndarray) -> int:
    """The most consecutive True samples in `mask`."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    return int(runs.max()) if runs.size else 0


def _clamp_ride(cfg: Config, res: SimResult) -> float:
    """The longest stretch (s) with either command at or past AT_CLAMP of its clamp."""
    d, (pm, ym) = res.data, cfg.safety.max_motor_volts
    at = (np.abs(d["u_cmd_theta"]) >= AT_CLAMP * pm) | (np.abs(d["u_cmd_psi"]) >= AT_CLAMP * ym)
    return _longest_run(at) * cfg.run.period_s


def _checked(cfg: Config, spec: str, steps: list[float]) -> CheckedController:
    watchdog = cfg.device.watchdog_timeout_s
    return CheckedController.of(make_controller(spec, cfg), cfg.service, watchdog_s=watchdog,
                                durations=steps)  # fmt: skip


@dataclass(frozen=True)
class Case:
    """What one preflight flight flies: a named scenario, or a Monte Carlo draw."""

    label: str  # its scenario, as the table shows it
    cfg: Config
    scenario: str
    reference: str
    seed: int | None = None


def cases(cfg: Config) -> list[Case]:
    """Every reference in both scenarios, then MC_DRAWS draws of montecarlo.uncertainty
    (campaign seed MC_SEED) on the circle."""
    out = [Case(s, cfg, s, r) for s in SCENARIOS for r in REFERENCE_NAMES]
    for i in range(MC_DRAWS):
        d = draw(cfg, MC_SEED, i)
        out.append(Case(f"draw {i}", cfg.with_scenario("draw", d.scenario), "draw", "circle",
                        d.seed))  # fmt: skip
    return out


def _fly(case: Case, ctrl: CheckedController) -> SimResult:
    ref = reference_of(case.cfg, case.reference)
    with ctrl:
        return simulate(case.cfg, ctrl, ref, case.scenario, seed=case.seed, supervise=True)


def preflight(cfg: Config, spec: str) -> tuple[list[Flight], list[Check]]:
    """Fly `spec` through every check; the flights and the checks' verdicts."""
    try:
        probe = make_controller(spec, cfg)
    except ConfigError as exc:
        return [], [Check("builds from its config and resets", False, str(exc))]
    name = probe.name
    checks = [Check("builds from its config and resets", True, f"'{name}'")]
    flights: list[Flight] = []
    contract = health = None
    deterministic = resets = True
    for case in cases(cfg):
        f = Flight(case.label, case.reference)
        flights.append(f)
        ctrl = _checked(cfg, spec, f.steps)  # the first two runs timed, the fresh one not
        where = f"{case.label} {case.reference}"
        try:
            first = _fly(case, ctrl)
            ctrl.reset()
            again = _fly(case, ctrl)
            fresh = _fly(case, _checked(cfg, spec, []))
        except ControllerFault as exc:
            f.end, contract = f"FAULT: {exc}", f"{where}: {exc}"
            break
        except HealthFault as exc:
            f.end, health = f"FAULT: {exc}", f"{where}: {exc}"
            continue
        except SafetyFault as exc:  # the clamp's own refusal, below the contract
            f.end, contract = f"FAULT: {exc}", f"{where}: {exc}"
            break
        f.j_iae_deg = rad2deg(first.j_iae())
        f.clamp_s = _clamp_ride(cfg, first)
        resets &= _equal(first, again)
        deterministic &= _equal(first, fresh)
    flown = [f for f in flights if f.j_iae_deg is not None]
    ok = contract is None
    n_steps = sum(len(f.steps) for f in flights)
    checks.append(Check(
        "no exception; two finite volts every step", ok,
        contract or f"{len(flights)} flights of 3 runs, {n_steps} steps timed",
    ))  # fmt: skip
    checks.append(Check(
        "no health check trips", health is None if ok else None,
        health or f"{len(flown)} flights supervised",
    ))  # fmt: skip
    checks.append(Check("deterministic: two fresh runs bit-equal", deterministic if ok else None,
                        "every flight" if deterministic else "a flight differs"))  # fmt: skip
    checks.append(Check("reset resets: a run after reset bit-equal", resets if ok else None,
                        "every flight" if resets else "a flight differs"))  # fmt: skip
    steps = np.concatenate([f.steps for f in flights]) if n_steps else np.zeros(1)
    p50, p99 = (float(v) for v in np.percentile(steps, (50, 99)))
    budget = STEP_SHARE * cfg.run.period_s
    checks.append(Check(
        f"step p99 within {STEP_SHARE:.0%} of the period", p99 <= budget if ok else None,
        f"p50 {p50 * 1e6:.1f} us, p99 {p99 * 1e6:.1f} us of {budget * 1e6:.0f} us "
        f"({p99 / cfg.run.period_s:.1%} of the period)",
    ))  # fmt: skip
    ride = max((f.clamp_s for f in flown), default=0.0)
    checks.append(Check(
        f"clamps not ridden for long (at most {CLAMP_RIDE_S:g} s)",
        ride <= CLAMP_RIDE_S if ok and flown else None, f"longest {ride:.2f} s",
    ))  # fmt: skip
    return flights, checks
