"""Safety below every controller, in one place.

Every path from a controller to a plant or an amplifier goes through `VoltageClamp`:
it refuses non-finite commands and limits each channel to its configured bound. The
service adds `Guard` (clamp, slew rate, sample freshness) and the `Supervisor` state
machine on top of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from functools import cache
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from heli_hil.elementwise import clip
from heli_hil.errors import HeliError

if TYPE_CHECKING:
    from heli_hil.config import Config


class NonFiniteCommand(HeliError, RuntimeError):
    """A controller produced NaN or infinity; the caller must go to the safe state."""


AT_CLAMP = 0.98  # a command at or past this share of its clamp rides the clamp


@dataclass(frozen=True, slots=True)
class VoltageClamp:
    """Motor-voltage limits (pitch, yaw) in volts, symmetric about zero."""

    pitch_max: float
    yaw_max: float

    def apply(self, u: tuple[float, float]) -> tuple[float, float]:
        """`u` limited to the clamps; raises NonFiniteCommand on NaN or infinity."""
        up, uy = u
        if isinstance(up, np.ndarray):  # a batch of draws (docs/campaigns.md)
            return self._apply_batch(up, uy)
        if not (math.isfinite(up) and math.isfinite(uy)):
            raise NonFiniteCommand(f"controller output is not finite: ({up}, {uy}) V")
        return clamped(up, uy, self.pitch_max, self.yaw_max)

    def _apply_batch(self, up: np.ndarray, uy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`clamped` on every draw, compiled (heli_hil/kernel.py): one call a period."""
        ok, u = _kernel().clamp(up, uy, self.pitch_max, self.yaw_max)
        if not ok:
            raise NonFiniteCommand("controller output is not finite in a batch of draws")
        return u[0], u[1]


def clamped(up: float, uy: float, pm: float, ym: float) -> tuple[float, float]:
    """(up, uy) limited to [-pm, pm] and [-ym, ym] (finite: checked before). On floats
    for one flight; heli_hil/kernel.py compiles it for a batch of draws."""
    return (pm if up > pm else -pm if up < -pm else up, ym if uy > ym else -ym if uy < -ym else uy)


@cache
def _kernel() -> ModuleType:
    """heli_hil/kernel.py, imported at a batch's first clamp (numba: for batches only)."""
    from heli_hil import kernel

    return kernel


class SafetyFault(HeliError, RuntimeError):
    """A condition that stops the loop and latches FAULT, with its reason."""

    latch = False  # the rig is to latch its stop too (a remote E-stop: docs/estop.md)


class State(Enum):
    """INIT -> ARMED -> RUNNING -> STOPPING -> SAFE; FAULT is latched until reset."""

    INIT = "INIT"
    ARMED = "ARMED"
    RUNNING = "RUNNING"
    STOPPING = "STOPPING"
    SAFE = "SAFE"
    FAULT = "FAULT"


_NEXT = {
    State.INIT: {State.ARMED, State.STOPPING, State.FAULT},
    State.ARMED: {State.RUNNING, State.STOPPING, State.FAULT},
    State.RUNNING: {State.STOPPING, State.FAULT},
    State.STOPPING: {State.SAFE, State.FAULT},
    State.SAFE: set(),
    State.FAULT: {State.INIT},  # only by an explicit reset
}


class Supervisor:
    """The service's state machine; FAULT stays until `reset()`."""

    def __init__(self) -> None:
        self.state = State.INIT
        self.fault: str | None = None

    def go(self, new: State) -> None:
        if self.state is State.FAULT and new is not State.INIT:
            return  # latched
        if new not in _NEXT[self.state]:
            raise RuntimeError(f"no transition {self.state.value} -> {new.value}")
        self.state = new

    def trip(self, reason: str) -> None:
        if self.state is not State.FAULT:
            self.fault = reason
            self.state = State.FAULT

    def reset(self) -> None:
        self.fault = None
        self.state = State.INIT


class Guard:
    """Everything between a controller and the actuators, in one place: the clamp, the
    optional slew-rate limit, and the freshness check on the sample fed back."""

    def __init__(
        self,
        clamp: VoltageClamp,
        period: float,
        stale_limit_s: float,
        slew_rate: float | None,
    ):
        self.clamp = clamp
        self._max_age = stale_limit_s
        self._max_step = None if slew_rate is None else slew_rate * period
        self._last_counter: int | None = None
        self.holds = 0  # cycles flown on a held (not new) sample
        self.max_age_s = 0.0  # the oldest sample flown on
        self.last = (0.0, 0.0)

    @classmethod
    def from_config(cls, cfg: Config) -> Guard:
        """The guard of cfg: its clamps (safety), slew limit and freshness (service)."""
        s = cfg.service
        return cls(VoltageClamp(*cfg.safety.max_motor_volts), cfg.run.period_s,
                   s.stale_limit_s, s.slew_rate_v_per_s)  # fmt: skip

    def check_sample(self, counter: int, age_s: float) -> bool:
        """Ride through a sample that is not new (hold the last value, counted) while
        its age, measured from when the device took it, is within the limit; past the
        limit SafetyFault. The limit is in seconds: the same at 200 Hz and 1 kHz.
        True when the sample is new."""
        if age_s > self._max_age:
            raise SafetyFault(
                f"stale encoder sample: {age_s * 1e3:.1f} ms old (limit "
                f"{self._max_age * 1e3:.0f} ms)"
            )
        new = counter != self._last_counter
        if not new:
            self.holds += 1
        self._last_counter = counter
        if age_s > self.max_age_s:
            self.max_age_s = age_s
        return new

    def command(self, u: tuple[float, float]) -> tuple[float, float]:
        """The voltages to apply for controller output `u`."""
        try:
            up, uy = self.clamp.apply(u)
        except NonFiniteCommand as exc:
            raise SafetyFault(str(exc)) from None
        if self._max_step is not None:
            s, (lp, ly) = self._max_step, self.last
            up, uy = clip(up, lp - s, lp + s), clip(uy, ly - s, ly + s)
        self.last = (up, uy)
        return self.last
