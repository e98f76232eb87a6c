"""Offline flights without a bus: the one loop (heli_hil.loop) over the simulated plant
behind the backend interface in virtual time (device_sim.offline), deterministic under
a seed; for one flight, or for a batch of draws at once (docs/campaigns.md, *Batches*)."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from heli_hil.config import Config, ConfigError, ScenarioConfig
from heli_hil.contract import CheckedBatch, CheckedController
from heli_hil.controller import Controller
from heli_hil.controllers.registry import make_controller
from heli_hil.csvio import write_columns
from heli_hil.cycle import Cycle
from heli_hil.device_sim.offline import OfflineBackend
from heli_hil.flightlog import LOG_COLUMNS, TRUE_COLUMNS
from heli_hil.loop import Loop, VirtualClock, check_log_fits
from heli_hil.metrics import j_iae
from heli_hil.references import Reference, Settled, make_reference
from heli_hil.safety import Guard
from heli_hil.supervision import BatchMonitor, HealthFault, HealthMonitor

BASE_COLUMNS = (*LOG_COLUMNS, *TRUE_COLUMNS)  # the one log schema, and the true angles


@dataclass
class SimResult:
    """Time series of one run (SI units, rad) and what produced it."""

    controller: str
    reference: str
    scenario: str
    seed: int
    data: dict[str, np.ndarray] = field(repr=False)

    @property
    def t(self) -> np.ndarray:
        return self.data["t"]

    def angles(self) -> tuple[np.ndarray, np.ndarray]:
        """(theta, psi), rad: the true angles where the run knows them (offline), else the
        measured ones (a HIL recording, heli-telemetry plot)."""
        d = self.data
        return (d["theta_true"], d["psi_true"]) if "theta_true" in d else (d["theta"], d["psi"])

    def errors(self) -> tuple[np.ndarray, np.ndarray]:
        """Tracking errors (theta - theta_d, psi - psi_d) of `angles`, rad."""
        th, ps = self.angles()
        return th - self.data["theta_ref"], ps - self.data["psi_ref"]

    def j_iae(self) -> float:
        """Eq. (63) on the true angles, rad."""
        return j_iae(self.t, *self.errors())

    def save_csv(self, path: Path) -> None:
        """All columns as CSV with a header line; SI units, rad."""
        write_columns(path, self.data)


def recorded_cycles(cfg: Config, duration: float | None = None) -> int:
    """The cycles after t = 0 of a flight of `duration` (default run.duration_s) at
    run.period_s; a ConfigError for one shorter than a period (no J_IAE to score)."""
    dt = cfg.run.period_s
    d = cfg.run.duration_s if duration is None else duration
    if d < dt:
        raise ConfigError(
            f"a flight of {d:g} s (--duration, run.duration_s) is shorter than one control "
            f"period (run.period_s {dt:g} s): it has no J_IAE to score"
        )
    return round(d / dt)


def check_flights(cfg: Config) -> None:
    """Refuse, before anything is flown or written, a run.duration_s no flight can fly:
    shorter than a period, or a log that would pass the machine's memory
    (heli_hil.loop.check_log_fits, which each flight's Loop meets again, exactly)."""
    check_log_fits(cfg.run.period_s, recorded_cycles(cfg) + 1)


def simulate(
    cfg: Config,
    controller: str | Controller | CheckedController,
    reference: str | Reference,
    scenario: str,
    *,
    seed: int | None = None,
    duration: float | None = None,
    supervise: bool = False,
    settle_s: float = 0.0,
    skipped: Collection[int] = (),
) -> SimResult:
    """Run `controller` on `reference` in `scenario` from rest and return the series;
    both may be given by name (a --controller spec) or as ready objects. A controller
    that breaks its contract raises ControllerFault (one that blocks, once its step has
    run service.controller_timeout_s). With `settle_s` the loop first holds
    the reference's start point that long, unrecorded (t < 0), so the recorded run
    starts on the reference. With `supervise` the service's health checks
    (heli_hil.supervision) watch every cycle, with a healthy rig's report at the
    device's 10 Hz and its encoders' index latches, and a trip raises HealthFault.
    The cycles k in `skipped` do not run: their volts are held and nothing is
    recorded, as when a real-time loop misses cycles (compare a HIL log with the
    cycles its k column lacks)."""
    made = make_controller(controller, cfg) if isinstance(controller, str) else controller
    # a controller given held to its contract is armed by its caller (the preflight's);
    # else this flight holds it to the service's step timeout, so that none hangs a run
    mine = not isinstance(made, CheckedController)
    ctrl = CheckedController(made, timeout_s=cfg.service.controller_timeout_s) if mine else made
    ref = make_reference(reference, cfg.references) if isinstance(reference, str) else reference
    seed = cfg.run.seed if seed is None else seed
    first = -round(settle_s / cfg.run.period_s)
    backend = OfflineBackend.flight(cfg, cfg.scenario(scenario), seed, first=first,
                                    skipped=skipped, supervised=supervise)  # fmt: skip
    health = HealthMonitor.from_config(cfg) if supervise else None
    with ctrl if mine else nullcontext():
        data = _fly(cfg, backend, ctrl, ref, duration, first, health)
    return SimResult(ctrl.name, ref.name, scenario, seed, data)


@dataclass
class BatchResult:
    """The runs of N draws flown at once (`simulate_batch`): columns over time, those
    that differ by draw with a second axis over the draws; `faulted_at` is when each
    draw's controller broke its contract (NaN: it did not), and `tripped` the health
    check that ended each draw's flight (None: none did, or it was not supervised)."""

    controller: str
    reference: str
    seeds: Sequence[int]
    data: dict[str, np.ndarray] = field(repr=False)
    faulted_at: np.ndarray
    tripped: list[HealthFault | None]

    def run(self, j: int, scenario: str = "draw",
            columns: Sequence[str] | None = None) -> SimResult:  # fmt: skip
        """Draw j's run, as `simulate` gives it for that draw alone (only `columns`, if
        given: each is a copy of the draw's)."""
        data = {k: v if v.ndim == 1 else np.ascontiguousarray(v[:, j])
                for k, v in self.data.items() if columns is None or k in columns}  # fmt: skip
        return SimResult(self.controller, self.reference, scenario, self.seeds[j], data)


def simulate_batch(
    cfg: Config,
    controller: str,
    reference: str | Reference,
    scenarios: Sequence[ScenarioConfig],
    seeds: Sequence[int],
    *,
    duration: float | None = None,
    settle_s: float = 0.0,
    supervise: bool = False,
    columns: Sequence[str] | None = None,
) -> BatchResult:
    """Fly the draws (a scenario and a seed each) at once: the same closed loop as
    `simulate`, with every state an array over the draws (heli_hil.elementwise) for a
    controller whose class is `batchable`. Draw j's columns equal `simulate` of that
    draw alone (tests/test_batched.py). With `supervise`, each draw has its own health
    checks (they are scalar: the cost of a flight alone); a draw whose check trips, or
    whose controller faults, is no longer checked, and its flight is over. With
    `columns`, only those are logged (a campaign's rows need a few)."""
    made = make_controller(controller, cfg)
    if not made.batchable:
        raise ConfigError(f"controller '{made.name}' does not fly batches of draws")
    ctrl = CheckedBatch(made, len(scenarios))
    ref = make_reference(reference, cfg.references) if isinstance(reference, str) else reference
    first = -round(settle_s / cfg.run.period_s)
    backend = OfflineBackend.batch(cfg, scenarios, seeds, first=first, supervised=supervise)
    health = BatchMonitor(cfg, ctrl.faulted_at) if supervise else None
    data = _fly(cfg, backend, ctrl, ref, duration, first, health, columns)
    tripped = health.tripped if health is not None else [None] * len(scenarios)
    return BatchResult(ctrl.name, ref.name, seeds, data, ctrl.faulted_at, tripped)


def _fly(
    cfg: Config,
    backend: OfflineBackend,
    ctrl: CheckedController | CheckedBatch,
    ref: Reference,
    duration: float | None,
    first: int,
    health: HealthMonitor | BatchMonitor | None,
    keep: Sequence[str] | None = None,
) -> dict[str, np.ndarray]:
    """The one loop (heli_hil.loop) over the offline backend in virtual time, from cycle
    `first` (negative: settling on the reference's start, unrecorded) to the duration's
    end: the columns of BASE_COLUMNS and the controller's internals."""
    dt = cfg.run.period_s
    n = recorded_cycles(cfg, duration)
    cycle = Cycle(Settled(ref), ctrl, Guard.from_config(cfg), health)  # type: ignore[arg-type]
    loop = Loop(backend, VirtualClock(), cycle, period=dt, n_max=n + 1, draws=backend.draws,
                keep=keep)  # fmt: skip
    loop.run(first)
    return loop.data()
