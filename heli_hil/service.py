"""The controller service: a session on a rig around the one loop (heli_hil.loop):
open, arm, fly, and make safe. Every path out of the loop (end, signal, fault,
exception) commands 0 V and disarms the amplifiers before it returns, and the run ends
SAFE only when the rig confirmed it; the status stream says each state once."""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from heli_hil.backends.base import Backend, BackendError, BackendRefused, RigStillDriven
from heli_hil.config import Config
from heli_hil.contract import CheckedController
from heli_hil.controller import Controller
from heli_hil.cycle import Cycle
from heli_hil.errors import (
    EXIT_FAULT,
    EXIT_INTERNAL,
    EXIT_REFUSED,
    EXIT_SAFE,
    EXIT_STILL_DRIVEN,
)
from heli_hil.loop import Loop, clock_for
from heli_hil.metrics import j_iae
from heli_hil.references import Reference
from heli_hil.rt import TimingSummary, make_realtime, undo_realtime
from heli_hil.safety import Guard, SafetyFault, State, Supervisor
from heli_hil.supervision import HealthFault, HealthMonitor
from heli_hil.telemetry import NoTelemetry, Telemetry


@dataclass
class RunResult:
    """How a run ended, its timing, and its time series (measured angles, rad)."""

    state: State
    fault: str | None
    timing: TimingSummary
    log: dict[str, np.ndarray]
    notes: list[str] = field(default_factory=list)
    refused: bool = False  # the rig did not match the run: nothing was armed
    internal: bool = False  # a bug ended the run (after the rig was made safe)
    holds: int = 0  # cycles flown on a held sample (no new one in time)
    max_age_s: float = 0.0  # the oldest sample flown on
    detection: HealthFault | None = None  # the health check that tripped, if one did
    safe_after_s: float | None = None  # from the trip to 0 V and disabled, confirmed
    # the index pulses this run read (rad; pitch, yaw)
    index_reads: tuple[list[float], list[float]] = field(default_factory=lambda: ([], []))
    # the volts the rig still applied after 0 V and DISABLE (a stuck amplifier), if so
    still_driven: tuple[float, float] | None = None
    # the time t of the cycle the run faulted in (None: it did not fault in the loop);
    # its row is in the log when its command went out (a watch check), else not
    tripped_t: float | None = None

    @property
    def exit_code(self) -> int:
        """0 SAFE, 1 FAULT, 2 refused as a user mistake, 3 internal error, 4 the rig is
        still driven after the disarm (before anything else: someone must cut power)."""
        if self.still_driven is not None:
            return EXIT_STILL_DRIVEN
        if self.internal:
            return EXIT_INTERNAL
        if self.refused:
            return EXIT_REFUSED
        return EXIT_SAFE if self.state is State.SAFE else EXIT_FAULT

    def j_iae(self) -> float | None:
        """Eq. (63) on the measured angles, rad (None for a run too short)."""
        d = self.log
        if len(d["t"]) < 2:
            return None
        return j_iae(d["t"], d["theta"] - d["theta_ref"], d["psi"] - d["psi_ref"])


class RemoteGate(Protocol):
    """A stop the network may ask for, as a gate of the cycle (heli_hil.cycle): the
    remote E-stop, the dead-man (heli_hil.lab). Its state is a part of the status."""

    name: str  # its key in the status stream

    def gate(self, t: float) -> None:
        """Raise a SafetyFault when the run must stop at the cycle of time t (never wait)."""

    def report(self) -> dict[str, Any]: ...

    def notes(self) -> list[str]:
        """What the run's summary says of it (what it refused), in lines."""

    def close(self) -> None: ...


class Service:
    def __init__(
        self,
        cfg: Config,
        backend: Backend,
        controller: Controller,
        reference: Reference,
        telemetry: Telemetry | NoTelemetry,
        *,
        duration: float,
        lockstep: bool,
        clear_watchdog: bool = False,
        remote: Sequence[RemoteGate] = (),
    ):
        self.cfg, self.backend, self.ctrl, self.ref = cfg, backend, controller, reference
        self.checked = CheckedController.of(controller, cfg.service)  # the contract, below it
        self.tel, self.duration, self.lockstep = telemetry, duration, lockstep
        self.clear_watchdog = clear_watchdog
        self.period = cfg.run.period_s
        self.guard = Guard.from_config(cfg)
        self.health = HealthMonitor.from_config(cfg)
        self.remote = tuple(remote)
        self.cycle = Cycle(
            reference, self.checked, self.guard, self.health, tuple(g.gate for g in self.remote)
        )
        self.latch = False  # the fault asks the rig to latch its stop (a remote E-stop)
        self.detection: HealthFault | None = None
        self.sup = Supervisor()
        self.stop = threading.Event()
        self.loop: Loop | None = None  # the run's loop (heli_hil.loop), once it runs
        self.still_driven: tuple[float, float] | None = None  # after the disarm, if so
        self._last_status: tuple[Any, ...] | None = None

    # -- telemetry helpers (after the command is written) ------------------------------
    def _status(self, force: bool = False, reliable: bool = False) -> None:
        st = self.backend.status()
        key = (self.sup.state, self.sup.fault, st.enabled, st.watchdog_expired, st.saturated)
        if force or key != self._last_status:
            self._last_status = key
            device = {
                "enabled": st.enabled, "watchdog_expired": st.watchdog_expired,
                "saturated": list(st.saturated), "motor_volts": list(st.motor_volts),
                "rejected": st.rejected, "dropped": st.dropped,
            }  # fmt: skip
            if math.isfinite(st.heartbeat_age_s):  # absent before the first heartbeat
                device["heartbeat_age_s"] = st.heartbeat_age_s
            payload = {
                "state": self.sup.state.value,
                "fault": self.sup.fault or "",  # empty: no fault (docs/telemetry.md)
                "controller": self.ctrl.name,
                "rig_still_driven": self.still_driven is not None,
                "device": device,
            }
            for g in self.remote:  # present only with the stop configured
                payload[g.name] = g.report()
            if self.detection is not None:  # absent while no health check has tripped
                payload["detection"] = {
                    "check": self.detection.check,
                    "figures": [{"name": n, "value": v} for n, v in self.detection.figures.items()],
                }
            self.tel.publish("status", payload, reliable=reliable)

    # -- the loop --------------------------------------------------------------------------
    def run(self) -> RunResult:
        cfg = self.cfg
        clock = clock_for(
            self.backend, self.lockstep, policy_fault=cfg.service.overrun_policy == "fault",
            spin_s=cfg.service.realtime.spin_s, lead_s=cfg.service.sample_lead_s,
        )  # fmt: skip
        loop = self.loop = Loop(
            self.backend, clock, self.cycle, period=self.period,
            n_max=round(self.duration / self.period) + 1, tel=self.tel,
            status=lambda: self._status(force=True), status_rate_hz=cfg.telemetry.status_rate_hz,
            timing_rate_hz=cfg.telemetry.timing_rate_hz,
        )  # fmt: skip
        stats = loop.stats
        notes: list[str] = []
        refused = internal = False
        tripped_t: float | None = None
        wait = cfg.telemetry.wait_for_subscriber_s
        if wait > 0 and not self.tel.wait_for_subscriber(wait):
            notes.append(f"no telemetry subscriber within {wait:g} s; flying anyway")
        self._announce(notes, reliable=True)  # INIT, after the wait: a recorder sees it
        try:
            self.backend.open()
            self.checked.watchdog_s = self.backend.watchdog_s
            if not self.lockstep:
                notes += make_realtime(cfg.service.realtime)
            with self.checked:
                loop.run(stop=self.stop.is_set, arm=lambda: self._arm(notes))
        except BackendRefused as exc:
            refused = True
            self.sup.trip(str(exc))
        except (SafetyFault, BackendError) as exc:
            if isinstance(exc, HealthFault):
                self.detection = exc
            self.latch = isinstance(exc, SafetyFault) and exc.latch
            tripped_t = loop.cycle_t
            self.sup.trip(str(exc))
        except Exception as exc:  # a bug: make safe first, then show it in full
            internal = True
            tripped_t = loop.cycle_t
            self.sup.trip(f"internal error: {type(exc).__name__}: {exc}")
            traceback.print_exc(file=sys.stderr)
        finally:
            tripped = time.monotonic()
            if self.sup.state is State.FAULT:
                stats.ended(tripped)
                self._announce(notes)  # before the disarm: what the rig is doing now
            notes += self._make_safe()
            safe_after = time.monotonic() - tripped
        for g in self.remote:
            notes += g.notes()
        if over := self.checked.overruns:
            notes.append(
                f"the controller overran its budget in {over} of {loop.rows} step(s), the "
                f"longest {self.checked.longest * 1e3:.2f} ms (service.controller_budget_s "
                f"{cfg.service.controller_budget_s * 1e3:g} ms)"
            )
        g = self.guard
        return RunResult(
            self.sup.state, self.sup.fault, stats.summary(), loop.data(), notes, refused,
            internal, g.holds, g.max_age_s, self.detection,
            safe_after if self.sup.state is State.FAULT and loop.rows and not self.still_driven
            else None,
            self.health.index_reads, self.still_driven, tripped_t,
        )  # fmt: skip

    def _arm(self, notes: list[str]) -> None:
        """Arm last, just before the clock starts: the device's watchdog runs from ENABLE
        to the first command."""
        notes += self.backend.arm(self.clear_watchdog)
        self.sup.go(State.ARMED)
        self._announce(notes)
        self.sup.go(State.RUNNING)
        self._announce(notes)

    def _make_safe(self) -> list[str]:
        """0 V, disarm, and the state that says how it ended: SAFE only when the rig
        confirmed 0 V and disabled; an unconfirmed disarm is a FAULT."""
        notes: list[str] = []
        if self.sup.state is not State.FAULT:
            self.sup.go(State.STOPPING)
            self._announce(notes)
        if self.latch:  # 0 V at once, latched for the runs after (docs/estop.md)
            try:
                notes += self.backend.latch()
            except BackendError as exc:
                notes.append(f"latch unconfirmed: {exc}")
        try:
            self.backend.disarm()
        except RigStillDriven as exc:  # no command of ours helps: the summary's first line,
            self.still_driven = exc.volts  # the last status and the exit code say so
            self.sup.trip(f"disarm unconfirmed: {exc}")
        except BackendError as exc:
            if self.sup.state is State.FAULT:
                notes.append(f"disarm unconfirmed: {exc}")
            self.sup.trip(f"disarm unconfirmed: {exc}")
        finally:
            undo_realtime()
        if self.loop.rows and self.backend.status().watchdog_expired and not self.latch:
            notes.append(
                "the rig's watchdog expired in this run (it set 0 V itself) and stays latched: "
                "the next run needs --clear-watchdog"
            )
        if self.sup.state is State.STOPPING:
            self.sup.go(State.SAFE)
        self._announce(notes, reliable=True)  # the rig is safe: this one may wait
        return notes

    def _announce(self, notes: list[str], reliable: bool = False) -> None:
        """Publish the state just entered (every state once, docs/telemetry.md); a
        telemetry failure is a note, never in the way of making the rig safe. Only the
        first and the last status are `reliable`: the others must not wait, the
        amplifiers are armed then."""
        try:
            self._status(force=True, reliable=reliable)
        except Exception as exc:
            notes.append(f"{self.sup.state.value} status not published: {exc}")
