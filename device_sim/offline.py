"""`offline`: the simulated plant behind the backend interface in virtual time, for one
flight or a batch of N draws at once (arrays over the draws, heli_hil.elementwise).
The loop (heli_hil.loop) flies it by its VirtualClock: each `read_sample` is the next
control period's sample, each `write` holds the volts over that period, and no wall
clock is read, so a run is deterministic under its seed and runs as fast as the
physics computes (`heli-experiment run`, the paper report, the campaigns, the
preflight: docs/architecture.md).

Per period, in this order: the period's draws (Delta f, sensor noise: RandomStreams),
the encoders' reading of the noisy angle (device_sim.hardware.read_encoders, as the
rig's board reads it), and after the command, the plant's RK4 over the period with
the transport delay (the last command acts until this one arrives). The true angles
are logged beside the measured ones (flightlog.TRUE_COLUMNS).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np

from heli_hil.backends.base import Backend, BackendStatus, Sample
from heli_hil.config import Config, ConfigError, ScenarioConfig
from heli_hil.controller import Pair
from heli_hil.device_sim.hardware import BatchEncoders, EncoderIndex, read_encoders
from heli_hil.device_sim.plant import Plant
from heli_hil.device_sim.scenario import RandomStreams, Uncertainty
from heli_hil.flightlog import TRUE_COLUMNS

NO_REPORT = BackendStatus()  # what an unsupervised run reports: no health check reads it


class OfflineBackend(Backend):
    """The plant of one flight (`flight`) or of a batch of draws (`batch`), from cycle
    `first` on (negative: a settling before t = 0). The cycles in `skipped` are missed:
    their volts are held and no sample of theirs is read, as when a real-time loop
    misses cycles. With `supervised` it reports as a healthy rig does, for the health
    checks: its self-report at the device's 10 Hz and its encoders' index latches (a
    batch: one of each per draw)."""

    virtual_time = True
    log_columns = TRUE_COLUMNS

    def __init__(
        self,
        cfg: Config,
        plant: Plant,
        streams: RandomStreams,
        *,
        first: int = 0,
        skipped: Collection[int] = (),
        supervised: bool = False,
    ):
        self.rig = cfg.rig.io()
        self.plant, self.streams = plant, streams
        self.dt, self.substeps = cfg.run.period_s, cfg.run.substeps
        self.draws: int | None = np.shape(plant.state[0])[0] if np.ndim(plant.state[0]) else None
        unc = plant.unc
        off = unc.encoder_offset
        self.offset = (
            off if np.any(np.asarray(off[0]) != 0.0) or np.any(np.asarray(off[1]) != 0.0) else None
        )
        self._encoders = None if self.draws is None else BatchEncoders(self.rig)
        if self.draws is not None and self.offset is not None:
            self.offset = np.stack(np.broadcast_arrays(*self.offset))
        self.delayed = bool(
            np.any(np.asarray(unc.delay_s) > 0) or np.any(np.asarray(unc.jitter_s) > 0)
        )
        if np.any(np.asarray(unc.delay_s) + np.asarray(unc.jitter_s) >= self.dt):
            raise ConfigError(
                f"transport_delay_s + transport_jitter_s must stay under the period ({self.dt:g} s)"
            )
        self.k, self.skipped = first, skipped
        self.u: Pair = (0.0, 0.0)  # the volts in force
        self._df: Pair = (0.0, 0.0)
        self._truth: Pair = (0.0, 0.0)
        self.supervised = supervised
        n = 1 if self.draws is None else self.draws
        self._index = [EncoderIndex(cfg) for _ in range(n)] if supervised else []
        self._report: BackendStatus | list[BackendStatus] = NO_REPORT
        self.status_every = max(1, round(0.1 / self.dt))  # the device's 10 Hz status

    @classmethod
    def flight(
        cls, cfg: Config, scenario: ScenarioConfig, seed: int, **kw: object
    ) -> OfflineBackend:
        """One flight's plant in `scenario` under `seed`."""
        plant = Plant.from_config(cfg, scenario)
        return cls(cfg, plant, RandomStreams(Uncertainty.from_config(scenario), seed), **kw)  # type: ignore[arg-type]

    @classmethod
    def batch(
        cls, cfg: Config, scenarios: Sequence[ScenarioConfig], seeds: Sequence[int], **kw: object
    ) -> OfflineBackend:
        """The plants of N draws (a scenario and a seed each), flown at once."""
        streams = RandomStreams.batch([Uncertainty.from_config(s) for s in scenarios], seeds)
        return cls(cfg, Plant.batch(cfg, scenarios), streams, **kw)  # type: ignore[arg-type]

    # -- Backend ------------------------------------------------------------------------
    def open(self) -> None:
        return None

    def arm(self, clear_watchdog: bool) -> list[str]:
        return []

    def read_sample(self) -> Sample:
        plant, streams = self.plant, self.streams
        row = streams.next()
        while self.k in self.skipped:  # a missed cycle: the volts held over it
            plant.advance(self.u, self.dt, self.substeps, (row[0], row[1]))
            self.k += 1
            row = streams.next()
        self._df = (row[0], row[1])
        self._truth = (plant.state[0], plant.state[1])
        if self._encoders is None:
            raw, counts = read_encoders(self.rig, plant, (row[2], row[3]), self.offset)
            angles = self.rig.angles(*counts)
        else:  # a batch: both encoders at once, rows (theta, psi) over the draws
            raw, counts = self._encoders.read(plant.pose(), row[2:], self.offset)
            both = self._encoders.angles(counts)
            angles = (both[0], both[1])
        index: tuple = (None, None)
        if self.supervised:
            index = self._supervise(raw, counts)
        return Sample(angles, self.k, 0.0, index)

    def _supervise(self, raw: tuple, counts: tuple) -> tuple:
        """The healthy rig's report and index latches for this cycle's checks."""
        k, u = self.k, self.u
        if self.draws is None:
            if k % self.status_every == 0:
                self._report = BackendStatus(k, u, enabled=True, motor_volts=self.rig.clip(u))
            self._index[0].update(raw, counts)
            return self._index[0].latches()
        r0, r1, c0, c1 = (np.asarray(v).tolist() for v in (*raw, *counts))
        if k % self.status_every == 0:
            u0, u1 = (np.broadcast_to(v, (self.draws,)).tolist() for v in u)
            self._report = [
                BackendStatus(k, (a, b), enabled=True, motor_volts=self.rig.clip((a, b)))
                for a, b in zip(u0, u1, strict=True)
            ]
        latches = []
        for j, idx in enumerate(self._index):
            idx.update((int(r0[j]), int(r1[j])), (int(c0[j]), int(c1[j])))
            latches.append(idx.latches())
        return latches  # type: ignore[return-value]  # a batch's: one pair per draw

    def log_values(self) -> tuple[float, ...]:
        return self._truth

    def write(self, motor_volts: Pair) -> None:
        plant, (df1, df2) = self.plant, self._df
        before, self.u = self.u, motor_volts
        if self.delayed:  # the last command acts until this one arrives: one RK4 step over it
            unc = plant.unc
            d = unc.delay_s + unc.jitter_s * self.streams.jitter()
            plant.advance(motor_volts, self.dt, self.substeps, (df1, df2), (before, d))
        else:
            plant.advance(motor_volts, self.dt, self.substeps, (df1, df2))
        self.k += 1

    def disarm(self) -> None:
        return None

    def status(self) -> BackendStatus:
        return self._report  # type: ignore[return-value]  # a batch's: one per draw

    def close(self) -> None:
        return None
