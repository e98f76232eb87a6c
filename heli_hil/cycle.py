"""The control cycle between the read of a sample and the write of its volts
(docs/service.md, *The loop*): the remote stops' gates (docs/estop.md), the health
checks' gates on the sample, the reference,
the controller held to its contract and the guard below it; once the command is written
and logged, the checks that watch over more than a period. The one loop
(heli_hil.loop) runs it on every flight, over any backend."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Protocol

from heli_hil.backends.base import BackendStatus
from heli_hil.controller import Pair
from heli_hil.references import Reference, RefSample
from heli_hil.rig import IndexLatch
from heli_hil.safety import Guard
from heli_hil.supervision import HealthMonitor


class Stepper(Protocol):
    """A controller held to its contract (heli_hil.contract): one flight's or a batch's."""

    name: str

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair: ...


class Cycle:
    """One cycle of the read-update-write loop, between the read of a sample and the
    write of the volts: `run` gives the reference sample, the controller's volts and
    the guarded volts, and leaves the stages' end times (time.monotonic) in `stamps`
    for the service's budget (docs/benchmarks.md)."""

    def __init__(self, ref: Reference, ctrl: Stepper, guard: Guard,
                 health: HealthMonitor | None = None,
                 gates: Sequence[Callable[[float], None]] = ()):  # fmt: skip
        self.ref, self.ctrl, self.guard, self.health = ref, ctrl, guard, health
        self.gates = tuple(gates)  # stops asked from outside (remote E-stop, dead-man)
        self.stamps = (0.0, 0.0, 0.0, 0.0)  # after the checks, reference, controller, guard

    def run(
        self,
        t: float,
        taken: float,
        y: Pair,
        u_prev: Pair,
        status: BackendStatus,
        new: bool = True,
        index: tuple[IndexLatch | None, IndexLatch | None] = (None, None),
    ) -> tuple[RefSample, Pair, Pair]:
        """Cycle at time t on sample y, taken at `taken` (s; `new` false: held, the rig
        sent nothing since), with the volts u_prev in force and the rig's self-report
        and index latches for the health checks' gates (a HealthFault ends the run)."""
        mono = time.monotonic
        for gate in self.gates:  # a stop asked for ends the run before this cycle's write
            gate(t)
        if self.health is not None:
            self.health.gate(taken, y, u_prev, status, new, index)
        t_checks = mono()
        r = self.ref.sample(t)
        t_ref = mono()
        u_cmd = self.ctrl.step(t, y, r, u_prev)
        t_ctrl = mono()
        u = self.guard.command(u_cmd)
        self.stamps = (t_checks, t_ref, t_ctrl, mono())
        return r, u_cmd, u

    def watch(self, taken: float, y: Pair, u_prev: Pair, new: bool = True) -> None:
        """The health checks that trip only on a hold of more than a period, on the
        cycle's sample and the volts in force when it was taken (the arguments of the
        `run` before): after its command is written and logged."""
        if self.health is not None:
            self.health.watch(taken, y, u_prev, new)
