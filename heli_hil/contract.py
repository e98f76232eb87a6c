"""What the framework holds every controller to (docs/controllers.md), in one place for
every flight (heli_hil.loop) and the preflight: `step` returns two finite volts, raises
nothing, keeps its internals' names, and stays within its time budget. A controller
that breaks it ends the run with a ControllerFault naming what it did, where and when;
the service then makes the rig safe as for any other fault. "Raises nothing" counts a
KeyboardInterrupt or SystemExit out of the controller's code (a `sys.exit()` in it) as
its fault too; only a real Ctrl-C, marked by the SIGINT handler that `mark_interrupts`
puts in place of Python's default (`signalled`), goes on up as a stop."""

from __future__ import annotations

import math
import signal
import threading
import time
import traceback
from numbers import Real
from pathlib import Path
from typing import Any

import numpy as np

from heli_hil.config import ServiceConfig
from heli_hil.controller import Controller, Pair
from heli_hil.references import RefSample
from heli_hil.safety import SafetyFault

_SOONEST_S = 1e-4  # the shortest alarm set (a zero one would disarm the timer)


class ControllerFault(SafetyFault):
    """A controller broke its contract: the run ends FAULT, 0 V and disarmed."""


class _Blocked(BaseException):
    """Raised into a step that outlived the timeout (SIGALRM): not an Exception, so a
    controller's own `except Exception` cannot swallow it."""


# What a controller's code may raise that is its own fault (unless `signalled`): an
# Exception, or a KeyboardInterrupt or SystemExit it raised itself.
RAISED = (Exception, KeyboardInterrupt, SystemExit)


def interrupt(signum: int, frame: object) -> None:
    """A SIGINT (or SIGTERM) handler: Python's default one, its KeyboardInterrupt marked
    as the signal's (`signalled`)."""
    exc = KeyboardInterrupt()
    exc.heli_hil_signal = signum  # type: ignore[attr-defined]
    raise exc


def signalled(exc: BaseException) -> bool:
    """Whether `exc` is a real Ctrl-C (or SIGTERM) that `interrupt` raised: a stop,
    never a fault of the code it arrived in."""
    return isinstance(exc, KeyboardInterrupt) and hasattr(exc, "heli_hil_signal")


def mark_interrupts() -> None:
    """Put `interrupt` in place of Python's default SIGINT handler (on the main thread,
    where signals are handled; a handler of the program's own is left alone), so that a
    real Ctrl-C in a controller's code is told from a KeyboardInterrupt the controller
    raised. Called wherever controller code is run."""
    if (
        threading.current_thread() is threading.main_thread()
        and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    ):
        signal.signal(signal.SIGINT, interrupt)


def described(exc: BaseException) -> str:
    """`exc` as a fault names it: "ZeroDivisionError: float division by zero (f.py:3 in
    step)", the type alone where it has no message (a bare KeyboardInterrupt)."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}{': ' + text if text else ''}{where(exc)}"


def where(exc: BaseException) -> str:
    """ " (file:line in function)" of the innermost frame of `exc`, where a user's code
    went wrong (for a SyntaxError, the line that does not parse); "" without one."""
    if isinstance(exc, SyntaxError) and exc.lineno is not None:
        return f" ({Path(exc.filename or '?').name}:{exc.lineno})"
    tb = traceback.extract_tb(exc.__traceback__)
    return f" ({Path(tb[-1].filename).name}:{tb[-1].lineno} in {tb[-1].name})" if tb else ""


def _describe(u: object) -> str:
    text = repr(u)
    return text if len(text) <= 60 else text[:57] + "..."


class CheckedController:
    """`ctrl` held to the contract. `budget_s`: a step longer is an overrun, and
    `overruns` of them in a row a fault. `watchdog_s`: a step longer than the rig's
    watchdog is a fault when it returns (the watchdog has cut the amplifiers by then).
    `timeout_s`: a step that long is interrupted and a fault, when this runs on the main
    thread: a SIGALRM every quarter of the timeout looks at how long the step in
    progress has run (two stores a step, no system call), and once less than a quarter
    is left sets the next alarm at the timeout itself, so that the step is interrupted
    at the timeout and not up to a quarter past it (a step stuck in C code that holds
    the GIL is not interrupted). `durations`,
    if given, records every step's time (s) for the preflight."""

    def __init__(
        self,
        ctrl: Controller,
        *,
        budget_s: float | None = None,
        overruns: int = 1,
        watchdog_s: float | None = None,
        timeout_s: float | None = None,
        durations: list[float] | None = None,
    ):
        self.ctrl, self.name = ctrl, ctrl.name
        self._budget, self._max_in_a_row = budget_s, overruns
        self.watchdog_s = watchdog_s
        self._timeout = timeout_s
        self._durations = durations
        self.overruns = 0  # steps over budget, all told
        self.longest = 0.0  # s: the longest of them
        self._in_a_row = 0
        self._names: tuple[str, ...] | None = None
        self._since: float | None = None  # when the step in progress began
        self._tick = 0.0  # the alarm's period, s (set on entry)
        mark_interrupts()

    @classmethod
    def of(cls, ctrl: Controller, service: ServiceConfig, **kw: Any) -> CheckedController:
        """`ctrl` held to the service's terms: service.controller_budget_s,
        controller_overruns and controller_timeout_s (`kw`: the rest, as __init__'s)."""
        return cls(ctrl, budget_s=service.controller_budget_s,
                   overruns=service.controller_overruns,
                   timeout_s=service.controller_timeout_s, **kw)  # fmt: skip

    def __enter__(self) -> CheckedController:
        """Arm the step timeout's SIGALRM handler (main thread only)."""
        if self._timeout is not None and threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGALRM, self._alarm)
            self._tick = self._timeout / 4
            signal.setitimer(signal.ITIMER_REAL, self._tick, self._tick)
        else:
            self._timeout = None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._timeout is not None:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, self._old)

    def _alarm(self, signum: int, frame: object) -> None:
        since, timeout = self._since, self._timeout
        if since is None or timeout is None:
            return
        left = timeout - (time.perf_counter() - since)
        if left <= 0.0:
            raise _Blocked
        if left < self._tick:  # the next alarm at the timeout, then every tick again
            signal.setitimer(signal.ITIMER_REAL, max(left, _SOONEST_S), self._tick)

    def fault(self, what: str, t: float) -> ControllerFault:
        return ControllerFault(f"controller '{self.name}' {what} at t = {t:.3f} s")

    def reset(self) -> None:
        try:
            self.ctrl.reset()
        except RAISED as exc:
            if signalled(exc):
                raise
            raise ControllerFault(
                f"controller '{self.name}' reset raised {described(exc)}"
            ) from None
        self._in_a_row = 0

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        t0 = time.perf_counter()
        try:  # an alarm in the inner finally is caught here too
            self._since = t0
            try:
                u = self.ctrl.step(t, y, ref, u_prev)
            finally:
                self._since = None
        except _Blocked:
            raise self.fault(
                f"blocked in step for {time.perf_counter() - t0:.1f} s, past "
                f"service.controller_timeout_s ({self._timeout:g} s): interrupted", t,
            ) from None  # fmt: skip
        except RAISED as exc:
            if signalled(exc):
                raise
            raise self.fault(f"raised {described(exc)}", t) from None
        took = time.perf_counter() - t0
        if self._durations is not None:
            self._durations.append(took)
        try:
            a, b = u  # type: ignore[misc]
        except (TypeError, ValueError):
            raise self.fault(f"returned {_describe(u)}, not two volts (pitch, yaw)", t) from None
        if type(a) is not float or type(b) is not float:
            if not all(isinstance(v, Real) and not isinstance(v, bool) for v in (a, b)):
                raise self.fault(
                    f"returned {_describe(u)}: the volts must be real numbers, not "
                    f"{type(a).__name__}/{type(b).__name__}", t,
                )  # fmt: skip
            a, b = float(a), float(b)
        if not (math.isfinite(a) and math.isfinite(b)):
            raise self.fault(f"returned volts that are not finite: ({a}, {b})", t)
        self._timed(took, t)
        return (a, b)

    def _timed(self, took: float, t: float) -> None:
        if self.watchdog_s is not None and took > self.watchdog_s:
            raise self.fault(
                f"blocked in step for {took:.3f} s, longer than the rig's watchdog "
                f"({self.watchdog_s:g} s)", t,
            )  # fmt: skip
        if self._budget is None:
            return
        if took <= self._budget:
            self._in_a_row = 0
            return
        self.overruns += 1
        self.longest = max(self.longest, took)
        self._in_a_row += 1
        if self._in_a_row >= self._max_in_a_row:
            raise self.fault(
                f"overran its budget {self._in_a_row} steps in a row (last step "
                f"{took * 1e3:.2f} ms, service.controller_budget_s {self._budget * 1e3:g} ms)",
                t,
            )

    def internals(self, t: float = math.nan) -> dict[str, float]:
        """The controller's internals; the same names every step, as the log's columns."""
        try:
            d = self.ctrl.internals()
        except RAISED as exc:
            if signalled(exc):
                raise
            raise self.fault(f"internals raised {described(exc)}", t) from None
        if self._names is None:
            if not all(isinstance(v, Real) and not isinstance(v, bool) for v in d.values()):
                raise self.fault("gave internals that are not all numbers", t)
            self._names = tuple(d)
        elif len(d) != len(self._names) or tuple(d) != self._names:
            raise self.fault(f"changed its internals' names to {list(d)}", t)
        return d


class CheckedBatch:
    """The contract for a controller that flies N draws at once (`Controller.batchable`,
    docs/campaigns.md): its step gets arrays over the draws and must return two of them
    (or numbers, the same for all). An exception is a ControllerFault of the batch,
    which is then flown draw by draw; a draw whose volts are not finite is faulted
    alone: from then on it gets 0 V, and `faulted_at` holds the time (else NaN)."""

    def __init__(self, ctrl: Controller, draws: int):
        self.ctrl, self.name, self._n = ctrl, ctrl.name, draws
        self.faulted_at = np.full(draws, np.nan)
        self._clean = True  # no draw faulted yet
        from heli_hil.kernel import finite  # numba: imported for batches only

        self._finite = finite  # compiled: one call a period for every draw's check
        mark_interrupts()

    def _over(self, v: object) -> np.ndarray:
        """v as volts over the draws: an array of them as it is, a number broadcast (into
        an array of its own, as the compiled checks take them)."""
        if type(v) is np.ndarray and v.shape == (self._n,) and v.dtype == np.float64:
            return v
        return np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=float), (self._n,)))

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        try:
            a, b = self.ctrl.step(t, y, ref, u_prev)
            a, b = self._over(a), self._over(b)
        except RAISED as exc:
            if signalled(exc):
                raise
            raise ControllerFault(
                f"controller '{self.name}' failed on a batch at t = {t:.3f} s: {described(exc)}"
            ) from None
        if self._clean and self._finite(a, b):
            return (a, b)
        bad = ~(np.isfinite(a) & np.isfinite(b)) | ~np.isnan(self.faulted_at)
        self._clean = not bad.any()
        if not self._clean:
            self.faulted_at[bad & np.isnan(self.faulted_at)] = t
            a, b = np.where(bad, 0.0, a), np.where(bad, 0.0, b)
        return (a, b)  # type: ignore[return-value]
