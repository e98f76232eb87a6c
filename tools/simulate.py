"""Offline closed loop without a bus: the simulated plant and its encoders around the
service's own cycle (heli_hil.cycle: health checks, reference, controller held to its
contract, guard, log row), one control period at a time, deterministic under a seed;
for one flight, or for a batch of draws at once (docs/campaigns.md, *Batches*)."""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from heli_hil.backends.base import BackendStatus
from heli_hil.config import Config, ConfigError, ScenarioConfig
from heli_hil.contract import CheckedBatch, CheckedController
from heli_hil.controllers.base import Controller, Pair
from heli_hil.controllers.registry import make_controller
from heli_hil.csvio import write_columns
from heli_hil.cycle import NO_REPORT, Cycle
from heli_hil.device_sim.hardware import EncoderIndex
from heli_hil.device_sim.plant import Plant
from heli_hil.device_sim.scenario import RandomStreams, Uncertainty
from heli_hil.flightlog import LOG_COLUMNS, TRUE_COLUMNS, log_row
from heli_hil.metrics import j_iae
from heli_hil.references import Reference, RefSample, make_reference
from heli_hil.rig import IndexLatch
from heli_hil.safety import Guard
from heli_hil.supervision import HealthFault, HealthMonitor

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


def _numbers(row: tuple[object, ...]) -> bool:
    try:
        np.asarray(row, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def simulate(
    cfg: Config,
    controller: str | Controller | CheckedController,
    reference: str | Reference,
    scenario: str,
    *,
    seed: int | None = None,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    supervise: bool = False,
    settle_s: float = 0.0,
    skipped: Collection[int] = (),
) -> SimResult:
    """Run `controller` on `reference` in `scenario` from rest and return the series;
    both may be given by name (a --controller spec) or as ready objects. A controller
    that breaks its contract raises ControllerFault. With `settle_s` the loop first holds
    the reference's start point that long, unrecorded (t < 0), so the recorded run
    starts on the reference. With `supervise` the service's health checks
    (heli_hil.supervision) watch every cycle, with a healthy rig's report at the
    device's 10 Hz and its encoders' index latches, and a trip raises HealthFault.
    The cycles k in `skipped` do not run: their volts are held and nothing is
    recorded, as when a real-time loop misses cycles (compare a HIL log with the
    cycles its k column lacks)."""
    made = make_controller(controller, cfg) if isinstance(controller, str) else controller
    ctrl = made if isinstance(made, CheckedController) else CheckedController(made)
    ref = make_reference(reference, cfg.references) if isinstance(reference, str) else reference
    scen_cfg = cfg.scenario(scenario)
    seed = cfg.run.seed if seed is None else seed
    plant = Plant.from_config(cfg, scen_cfg)
    streams = RandomStreams(Uncertainty.from_config(scen_cfg), seed)
    health = _Supervised(cfg) if supervise else None
    data, extra = _closed_loop(cfg, plant, streams, ctrl, ref, duration, settle_s, progress,
                               health, skipped)  # fmt: skip
    if extra and extra[0]:
        try:
            ext = np.asarray(extra, dtype=float)
        except (TypeError, ValueError):  # the contract's to name, at the first such row
            k = next(i for i, row in enumerate(extra) if not _numbers(row))
            raise ctrl.fault("gave internals that are not all numbers", data["t"][k]) from None
        data |= {name: ext[:, i] for i, name in enumerate(ctrl.internals())}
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

    def run(self, j: int, scenario: str = "draw") -> SimResult:
        """Draw j's run, as `simulate` gives it for that draw alone."""
        data = {k: v if v.ndim == 1 else np.ascontiguousarray(v[:, j])
                for k, v in self.data.items()}  # fmt: skip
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
) -> BatchResult:
    """Fly the draws (a scenario and a seed each) at once: the same closed loop as
    `simulate`, with every state an array over the draws (heli_hil.elementwise) for a
    controller whose class is `batchable`. Draw j's columns equal `simulate` of that
    draw alone (tests/test_batched.py). With `supervise`, each draw has its own health
    checks (they are scalar: the cost of a flight alone); a draw whose check trips, or
    whose controller faults, is no longer checked, and its flight is over."""
    made = make_controller(controller, cfg)
    if not made.batchable:
        raise ConfigError(f"controller '{made.name}' does not fly batches of draws")
    ctrl = CheckedBatch(made, len(scenarios))
    ref = make_reference(reference, cfg.references) if isinstance(reference, str) else reference
    plant = Plant.batch(cfg, scenarios)
    streams = RandomStreams.batch([Uncertainty.from_config(s) for s in scenarios], seeds)
    health = [_Supervised(cfg) for _ in scenarios] if supervise else None
    data, _ = _closed_loop(cfg, plant, streams, ctrl, ref, duration, settle_s, health=health)
    tripped = [h.tripped for h in health] if health is not None else [None] * len(scenarios)
    return BatchResult(ctrl.name, ref.name, seeds, data, ctrl.faulted_at, tripped)


Latches = tuple[IndexLatch | None, IndexLatch | None]


class _Supervised:
    """One flight's health checks (heli_hil.supervision) with a healthy rig's report at
    the device's 10 Hz and its encoders' index latches."""

    def __init__(self, cfg: Config):
        self.monitor = HealthMonitor.from_config(cfg)
        self.index = EncoderIndex(cfg)  # the simulated encoders' index pulses, for `index`
        self.rig = cfg.rig.io()
        self.status_every = max(1, round(0.1 / cfg.run.period_s))
        self.report = BackendStatus()
        self.tripped: HealthFault | None = None

    def inputs(self, k: int, raw: tuple[int, int], counts: tuple[int, int],
               u: Pair) -> tuple[BackendStatus, Latches]:  # fmt: skip
        """The rig's self-report and index latches at cycle k, for the checks (`raw`:
        where the shaft is, in counts from the rest pose; `counts`: what the counters
        read; `u`: the volts in force)."""
        if k % self.status_every == 0:
            self.report = BackendStatus(k, u, enabled=True, motor_volts=self.rig.clip(u))
        self.index.update(raw, counts)
        return self.report, self.index.latches()

    @staticmethod
    def check_batch(flights: list[_Supervised], faulted_at: np.ndarray, k: int, t: float,
                    raw: Sequence[np.ndarray], counts: Sequence[np.ndarray], y: Pair,
                    u: Pair) -> None:  # fmt: skip
        """Cycle k of each draw still flying (not tripped, its controller not faulted)."""
        r0, r1, c0, c1, y0, y1 = (np.asarray(v).tolist() for v in (*raw, *counts, *y))
        u0, u1 = (np.broadcast_to(v, faulted_at.shape).tolist() for v in u)
        for j, f in enumerate(flights):
            if f.tripped is None and faulted_at[j] != faulted_at[j]:  # NaN: not faulted
                uj = (u0[j], u1[j])
                status, index = f.inputs(k, (int(r0[j]), int(r1[j])), (int(c0[j]), int(c1[j])), uj)
                try:
                    f.monitor.check(t, (y0[j], y1[j]), uj, status, index=index)
                except HealthFault as exc:
                    f.tripped = exc


class _Settled:
    """The reference, but holding its start point at rest before t = 0 (the settling
    before a run's recorded part, `settle_s`)."""

    def __init__(self, ref: Reference):
        self.ref, self.name = ref, ref.name
        self._hold = RefSample(ref.sample(0.0).pos, (0.0, 0.0), (0.0, 0.0))

    def sample(self, t: float) -> RefSample:
        return self.ref.sample(t) if t >= 0.0 else self._hold


def _closed_loop(
    cfg: Config,
    plant: Plant,
    streams: RandomStreams,
    ctrl: CheckedController | CheckedBatch,
    ref: Reference,
    duration: float | None,
    settle_s: float,
    progress: Callable[[float], None] | None = None,
    health: _Supervised | list[_Supervised] | None = None,
    skipped: Collection[int] = (),
) -> tuple[dict[str, np.ndarray], list[tuple[float, ...]]]:
    """The offline loop, for one flight (numbers) or a batch (arrays over the draws): the
    simulated plant's samples through the service's cycle (heli_hil.cycle); the columns
    of BASE_COLUMNS and the controller's internals, row by row."""
    dt, substeps = cfg.run.period_s, cfg.run.substeps
    n = round((cfg.run.duration_s if duration is None else duration) / dt)
    n_settle = round(settle_s / dt)
    one = health if isinstance(health, _Supervised) else None
    cycle = Cycle(_Settled(ref), ctrl, Guard.from_config(cfg), one.monitor if one else None)
    rig = cfg.rig.io()
    internals = ctrl.internals if isinstance(ctrl, CheckedController) else None
    unc = plant.unc
    off_th, off_ps = unc.encoder_offset
    offset = bool(np.any(np.asarray(off_th) != 0.0) or np.any(np.asarray(off_ps) != 0.0))
    delayed = bool(np.any(np.asarray(unc.delay_s) > 0) or np.any(np.asarray(unc.jitter_s) > 0))
    if np.any(np.asarray(unc.delay_s) + np.asarray(unc.jitter_s) >= dt):
        raise ConfigError(f"transport_delay_s + transport_jitter_s must stay under the period "
                          f"({dt:g} s)")  # fmt: skip

    draws = np.shape(plant.state[0])  # () for one flight, (N,) for a batch
    shared = ("t", "k", "theta_ref", "psi_ref")  # the same for every draw of a batch
    cols = [np.empty((n + 1, *(() if c in shared else draws))) for c in BASE_COLUMNS]
    rows = 0
    extra: list[tuple[float, ...]] = []
    u = (0.0, 0.0)
    report_every = max(1, n // 100)
    for k in range(-n_settle, n + 1):
        t = k * dt
        df1, df2, n1, n2 = streams.next()
        if k in skipped:  # a cycle the loop missed: the volts held, nothing recorded
            plant.advance(u, dt, substeps, (df1, df2))
            continue
        th, ps = plant.state[0], plant.state[1]
        # sensor noise acts before the counter: the encoder resolves the noisy angle; the
        # counters read the encoders' offset off it, their index pulses where the shaft is
        raw = rig.counts(th + n1, ps + n2)
        counts = rig.counts(th + n1 + off_th, ps + n2 + off_ps) if offset else raw
        y = rig.angles(*counts)
        status, index = one.inputs(k, raw, counts, u) if one else (NO_REPORT, (None, None))
        if isinstance(health, list):  # a batch: each draw's own checks
            assert isinstance(ctrl, CheckedBatch)
            _Supervised.check_batch(health, ctrl.faulted_at, k, t, raw, counts, y, u)
        r, u_cmd, u_new = cycle.run(t, t, y, u, status, True, index)
        u_before, u = u, u_new
        if k >= 0:
            for col, v in zip(cols, (*log_row(t, k, y, r, u_cmd, u), th, ps), strict=True):
                col[rows] = v
            rows += 1
            if internals is not None:
                extra.append(tuple(internals(t).values()))
        cycle.watch(t, y, u_before)  # as in the service: after the command and its row
        if delayed:  # the last command acts until this one arrives: one RK4 step over it
            d = unc.delay_s + unc.jitter_s * streams.jitter()
            plant.advance(u_before, d, 1, (df1, df2))
            plant.advance(u, dt - d, substeps, (df1, df2))
        else:
            plant.advance(u, dt, substeps, (df1, df2))
        if progress is not None and k >= 0 and k % report_every == 0:
            progress(k / n)
    return {c: col[:rows] for c, col in zip(BASE_COLUMNS, cols, strict=True)}, extra
