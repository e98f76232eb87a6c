"""Offline closed loop without a bus: plant, encoders, controller (held to its contract,
heli_hil.contract) and the safety clamp, one control period at a time, deterministic
under a seed."""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from heli_hil.backends.base import BackendStatus
from heli_hil.config import Config
from heli_hil.contract import CheckedController
from heli_hil.controllers.base import Controller
from heli_hil.controllers.registry import make_controller
from heli_hil.csvio import write_columns
from heli_hil.device_sim.hardware import EncoderIndex
from heli_hil.device_sim.plant import Plant
from heli_hil.device_sim.scenario import RandomStreams, Uncertainty
from heli_hil.metrics import j_iae
from heli_hil.references import Reference, RefSample, make_reference
from heli_hil.safety import VoltageClamp
from heli_hil.supervision import HealthMonitor

BASE_COLUMNS = (
    "t", "theta", "psi", "theta_meas", "psi_meas", "theta_ref", "psi_ref",
    "u_cmd_theta", "u_cmd_psi", "u_theta", "u_psi",
)  # fmt: skip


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

    def errors(self) -> tuple[np.ndarray, np.ndarray]:
        """True tracking errors (theta - theta_d, psi - psi_d), rad."""
        d = self.data
        return d["theta"] - d["theta_ref"], d["psi"] - d["psi_ref"]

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
    dt, substeps = cfg.run.period_s, cfg.run.substeps
    n = round((cfg.run.duration_s if duration is None else duration) / dt)
    n_settle = round(settle_s / dt)
    start = ref.sample(0.0)
    hold = RefSample(start.pos, (0.0, 0.0), (0.0, 0.0))
    plant = Plant.from_config(cfg, scen_cfg)
    streams = RandomStreams(Uncertainty.from_config(scen_cfg), seed)
    clamp = VoltageClamp(*cfg.safety.max_motor_volts)
    rig = cfg.rig.io()

    rows: list[tuple[float, ...]] = []
    extra: list[tuple[float, ...]] = []
    u = (0.0, 0.0)
    report_every = max(1, n // 100)
    health = HealthMonitor.from_config(cfg) if supervise else None
    index = EncoderIndex(cfg)  # the simulated encoders' index pulses, for `index`
    status_every = max(1, round(0.1 / dt))
    report = BackendStatus()
    for k in range(-n_settle, n + 1):
        t = k * dt
        df1, df2, n1, n2 = streams.next()
        if k in skipped:  # a cycle the loop missed: the volts held, nothing recorded
            plant.advance(u, dt, substeps, (df1, df2))
            continue
        th, ps = plant.state[0], plant.state[1]
        # sensor noise acts before the counter: the encoder resolves the noisy angle
        counts = rig.counts(th + n1, ps + n2)
        y = rig.angles(*counts)
        if health is not None:
            if k % status_every == 0:
                report = BackendStatus(k, u, enabled=True, motor_volts=rig.clip(u))
            index.update(counts, counts)  # the counters read zero at the rest pose
            health.check(t, y, u, report, index=index.latches())
        r = ref.sample(t) if k >= 0 else hold
        u_cmd = ctrl.step(t, y, r, u)
        u = clamp.apply(u_cmd)
        if k >= 0:
            rows.append((t, th, ps, y[0], y[1], r.pos[0], r.pos[1], *u_cmd, *u))
            extra.append(tuple(ctrl.internals(t).values()))
        plant.advance(u, dt, substeps, (df1, df2))
        if progress is not None and k >= 0 and k % report_every == 0:
            progress(k / n)
    table = np.asarray(rows)
    data = {name: table[:, i] for i, name in enumerate(BASE_COLUMNS)}
    if extra and extra[0]:
        try:
            ext = np.asarray(extra, dtype=float)
        except (TypeError, ValueError):  # the contract's to name, at the first such row
            k = next(i for i, row in enumerate(extra) if not _numbers(row))
            raise ctrl.fault("gave internals that are not all numbers", rows[k][0]) from None
        data |= {name: ext[:, i] for i, name in enumerate(ctrl.internals())}
    return SimResult(ctrl.name, ref.name, scenario, seed, data)
