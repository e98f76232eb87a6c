"""Controllers that misbehave (docs/controllers.md, what the service survives): each
flies 0 V for half a second, then breaks the contract in its own way. (StartsAThread
leaves a thread running for an hour and EndsItsProcess ends the process: fly them only
in a child process.)"""

from __future__ import annotations

import math
import os
import threading
import time

from heli_hil.controllers.base import Controller

AT_S = 0.5  # when each of them goes wrong


class _Bad(Controller):
    def __init__(self, ctx):
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def step(self, t, y, ref, u_prev):
        self.k += 1
        return (0.0, 0.0) if t < AT_S else self.bad(t)

    def bad(self, t):
        raise NotImplementedError


class Raises(_Bad):
    name = "raises"

    def bad(self, t):
        return (1.0 / 0.0, 0.0)


class RaisesKeyboardInterrupt(_Bad):
    """As a controller's own code might (not a Ctrl-C: no signal)."""

    name = "raises_keyboard_interrupt"

    def bad(self, t):
        raise KeyboardInterrupt


class RaisesSystemExit(_Bad):
    """A `sys.exit(0)` in step: a fault, not the documented SAFE of exit 0."""

    name = "raises_system_exit"

    def bad(self, t):
        raise SystemExit(0)


class ReturnsNaN(_Bad):
    name = "returns_nan"

    def bad(self, t):
        return (math.nan, 0.0)


class ReturnsInf(_Bad):
    name = "returns_inf"

    def bad(self, t):
        return (0.0, -math.inf)


class WrongShape(_Bad):
    name = "wrong_shape"

    def bad(self, t):
        return (1.0, 2.0, 3.0)


class WrongType(_Bad):
    name = "wrong_type"

    def bad(self, t):
        return ("1.0", 0.0)


class ReturnsNone(_Bad):
    name = "returns_none"

    def bad(self, t):
        return None


class Slow(_Bad):
    """3 ms a step: three times the default budget (service.controller_budget_s)."""

    name = "slow"

    def bad(self, t):
        time.sleep(0.003)
        return (0.0, 0.0)


class BlocksPastWatchdog(_Bad):
    """Once, 1.5 s: past the lockstep device's watchdog (device.lockstep_watchdog_s, 1 s),
    within the service's step timeout (2 s)."""

    name = "blocks_past_watchdog"

    def bad(self, t):
        if not getattr(self, "blocked", False):
            self.blocked = True
            time.sleep(1.5)
        return (0.0, 0.0)


class BlocksForever(_Bad):
    name = "blocks_forever"

    def bad(self, t):
        time.sleep(3600.0)
        return (0.0, 0.0)


class RenamesInternals(_Bad):
    name = "renames_internals"

    def internals(self):
        return {f"x{self.k}": 0.0}

    def bad(self, t):
        return (0.0, 0.0)


class FailsToBuild(_Bad):
    name = "fails_to_build"

    def __init__(self, ctx):
        raise RuntimeError("no calibration file")


class ExitsWhileBuilding(_Bad):
    name = "exits_while_building"

    def __init__(self, ctx):
        raise SystemExit("no rig found")


class FailsToReset(_Bad):
    name = "fails_to_reset"

    def reset(self) -> None:
        raise ValueError("reset is not implemented")


class Unseeded(_Bad):
    """Noise from the unseeded global generator: no two runs alike."""

    name = "unseeded"

    def bad(self, t):
        import random

        return (random.random(), 0.0)


class ForgetfulReset(_Bad):
    """An integral that reset() forgets to clear."""

    name = "forgetful_reset"

    def __init__(self, ctx):
        super().__init__(ctx)
        self.total = 0.0

    def bad(self, t):
        self.total += 1e-3
        return (self.total, 0.0)


class SlowButWithinBudget(_Bad):
    """0.7 ms a step: within the service's 1 ms budget, past the preflight's 10 %."""

    name = "slow_but_within_budget"

    def step(self, t, y, ref, u_prev):
        time.sleep(0.0007)
        return (0.0, 0.0)


class RidesTheClamp(_Bad):
    """Full pitch volts from the start."""

    name = "rides_the_clamp"

    def step(self, t, y, ref, u_prev):
        return (100.0, 0.0)


class WordyInternals(_Bad):
    """Internals that are not numbers, from the half-second on."""

    name = "wordy_internals"

    def internals(self):
        return {"mode": 0.0 if self.k * 0.005 < AT_S else "hover"}

    def bad(self, t):
        return (0.0, 0.0)


class StartsAThread(_Bad):
    """At the half-second, a thread that is not a daemon and runs for an hour; the
    controller itself flies on at 0 V."""

    name = "starts_a_thread"

    def bad(self, t):
        if not getattr(self, "started", False):
            self.started = True
            threading.Thread(target=time.sleep, args=(3600.0,), name="left_running").start()
        return (0.0, 0.0)


class EndsItsProcess(_Bad):
    """os._exit(3) at the half-second: no exception, no contract can catch it."""

    name = "ends_its_process"

    def bad(self, t):
        os._exit(3)


class SlowSometimes(_Bad):
    """3 ms every 50th step: over the 1 ms budget, never 5 steps in a row."""

    name = "slow_sometimes"

    def step(self, t, y, ref, u_prev):
        self.k += 1
        if self.k % 50 == 0:
            time.sleep(0.003)
        return (0.0, 0.0)
