"""The one read-update-write loop every flight runs (docs/architecture.md): heli-hil on
a bus or a board, the offline runs, the paper report, the campaigns and the preflight.
A clock says when each cycle is due and which it is; the loop reads the backend's
sample, runs the cycle (heli_hil.cycle: the gates, the reference, the controller held
to its contract, the guard), writes the volts, logs the row, runs the watch and
publishes, and hands each stage the cycle's time t = k * period (as ros2_control's
controller_manager hands its controllers time and period).

The clocks (`clock_for` picks one from the backend and the run):
- `DeadlineClock`: the host's absolute deadlines, t0 + k * period (real time);
- `LockstepClock`: the rig answers each command; the next cycle is due at once;
- `PacedClock`: the rig's own sample clock paces the loop (a Quanser board's task);
- `VirtualClock`: a backend in virtual time (the offline plant) gives cycle after
  cycle, with no wall clock at all.
"""

from __future__ import annotations

import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from heli_hil.backends.base import Backend, Sample
from heli_hil.config import ConfigError
from heli_hil.contract import CheckedController
from heli_hil.cycle import Cycle
from heli_hil.flightlog import LOG_COLUMNS, log_row
from heli_hil.rt import GcHold, PhaseLock, TimingStats, sleep_until
from heli_hil.safety import SafetyFault
from heli_hil.telemetry import NoTelemetry, Telemetry


class Clock(ABC):
    """When each cycle is due, and which cycle a sample belongs to. `wait` returns the
    cycle's sample with its index k, its deadline and when the loop woke (both
    time.monotonic); `new` hears of each new sample; `taken` is when the sample was taken
    on the run's time axis; `after` handles a cycle that ran past the next one's due
    time, returning the cycles skipped."""

    answers: bool = False  # every sample answers the last command (no held samples)
    timed: bool = True  # the loop keeps each cycle's stage times (heli_hil.rt.TimingStats)

    def start(self, backend: Backend, period: float) -> None:
        self.backend, self.period = backend, period

    @abstractmethod
    def wait(self, k: int) -> tuple[Sample, int, float, float]: ...

    def new(self, sample: Sample) -> None:
        return None

    def taken(self, t: float, t_read: float, sample: Sample) -> float:
        return t  # the sample answers cycle k: taken at its time

    def after(self, stats: TimingStats, deadline: float, k: int) -> int:
        return 0


class LockstepClock(Clock):
    """The rig answers each command: the next cycle is due as soon as it has."""

    answers = True

    def wait(self, k: int) -> tuple[Sample, int, float, float]:
        wake = time.monotonic()
        return self.backend.read_sample(), k, wake, wake


class VirtualClock(Clock):
    """A backend in virtual time (`Backend.virtual_time`): its sample counter is the
    cycle's index, cycles it skips are missed ones, and no wall clock is read; nor are
    the stages timed (the offline flights', which nothing reads: 2 us a period)."""

    answers = True
    timed = False

    def wait(self, k: int) -> tuple[Sample, int, float, float]:
        sample = self.backend.read_sample()
        return sample, sample.counter, 0.0, 0.0


class _Overruns(Clock):
    """A wall clock's cycle that ends past the next one's due time: an overrun, and the
    cycles missed are a fault (overrun_policy: fault) or skipped to stay on the grid
    (the reference follows the clock)."""

    def __init__(self, policy_fault: bool):
        self.policy_fault = policy_fault

    def after(self, stats: TimingStats, deadline: float, k: int) -> int:
        behind = time.monotonic() - (deadline + self.period)
        if behind <= 0:
            return 0
        stats.overruns += 1
        missed = int(behind // self.period)
        if missed and self.policy_fault:
            raise SafetyFault(f"overrun: {missed} cycle(s) missed at k={k}")
        stats.missed += missed
        return self._skip(missed)

    def _skip(self, missed: int) -> int:
        return missed


class PacedClock(_Overruns):
    """The rig's sample clock paces the loop (`Backend.owns_clock`): `read_sample` blocks
    until its next tick, and the tick count is the cycle's index (missed ticks show)."""

    def start(self, backend: Backend, period: float) -> None:
        super().start(backend, period)
        self.k0: int | None = None

    def wait(self, k: int) -> tuple[Sample, int, float, float]:
        sample = self.backend.read_sample()  # blocks until the rig's next tick
        wake = time.monotonic()
        if self.k0 is None:
            self.k0 = sample.counter
        return sample, sample.counter - self.k0, wake - sample.age_s, wake

    def _skip(self, missed: int) -> int:
        for _ in range(missed):  # the rig buffered their samples: read and dropped
            self.backend.read_sample()
        return 0  # the next sample's counter says where the loop is


class DeadlineClock(_Overruns):
    """The host's absolute deadlines t0 + k * period on the monotonic clock, with the
    busy wait of `spin_s` before each, and (with `sample_lead_s`, on a rig that streams
    on a clock of its own) the deadlines phase-locked after its samples."""

    def __init__(self, policy_fault: bool, spin_s: float, lead_s: float | None):
        super().__init__(policy_fault)
        self.spin_s, self.lead_s = spin_s, lead_s

    def start(self, backend: Backend, period: float) -> None:
        super().start(backend, period)
        interval = backend.sample_interval_s
        self.lock = (
            PhaseLock(interval, self.lead_s) if self.lead_s is not None and interval else None
        )
        self.early = 0.0  # how much earlier than t0 + k * period the deadlines now are
        self.t0 = time.monotonic()

    def wait(self, k: int) -> tuple[Sample, int, float, float]:
        b = self.backend
        deadline = self.t0 - self.early + k * self.period
        wake = sleep_until(deadline, self.spin_s, b.idle_until, b.poll, b.warm)
        return b.read_sample(), k, deadline, wake

    def new(self, sample: Sample) -> None:
        """A new sample: the next deadlines follow the rig's samples (the phase lock)."""
        if self.lock is not None:
            self.early += self.lock.shift(sample.age_s)

    def taken(self, t: float, t_read: float, sample: Sample) -> float:
        return t_read - self.t0 - sample.age_s  # a late frame was taken before this cycle


def clock_for(backend: Backend, lockstep: bool, *, policy_fault: bool = False,
              spin_s: float = 0.0, lead_s: float | None = None) -> Clock:  # fmt: skip
    """The clock a run on `backend` flies by (module docstring)."""
    if backend.virtual_time:
        return VirtualClock()
    if lockstep:
        return LockstepClock()
    if backend.owns_clock:
        return PacedClock(policy_fault)
    return DeadlineClock(policy_fault, spin_s, lead_s)


class FlightTooLong(ConfigError):
    """A flight whose log would not fit in this machine's memory."""


def _size(n_bytes: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n_bytes < 1024:
            return f"{n_bytes:.1f} {unit}"
        n_bytes /= 1024
    return f"{n_bytes:.1f} TiB"


LEAST_ROW_BYTES = 8 * (len(LOG_COLUMNS) + TimingStats.COLUMNS)  # a cycle's log and timing


def check_log_fits(period: float, n_max: int, row_bytes: int = LEAST_ROW_BYTES) -> None:
    """Refuse (FlightTooLong) a flight of `n_max` cycles of `period` whose log and
    timing, `row_bytes` a cycle (default: the least any flight's take), would pass this
    machine's memory: before anything is allocated or flown (numpy's zeros may be given
    pages the machine cannot back, and the flight die when they are written). Every Loop
    checks its own rows; a tool checks the least up front, before it writes a file."""
    need = n_max * row_bytes
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > have:
        raise FlightTooLong(
            f"a flight of {(n_max - 1) * period:g} s ({n_max:.3g} cycles of {period:g} s) "
            f"needs at least {_size(need)} for its log, more than this machine's "
            f"{_size(have)} of memory: fly a shorter --duration"
        )


class FlightLog:
    """A flight's rows as they are flown: one array of floats (a flight) or a column
    each (a batch: those that differ by draw with an axis over the draws; only the
    `keep` ones, if given: a campaign's rows need a few, and each is rows x draws)."""

    SHARED = ("t", "k", "theta_ref", "psi_ref")  # the same for every draw of a batch

    def __init__(self, rows: int, columns: tuple[str, ...], draws: int | None = None,
                 keep: Sequence[str] | None = None):  # fmt: skip
        self.columns, self.draws = columns, draws
        if draws is None:
            self.rows = np.zeros((rows, len(columns)))
        else:
            self.kept = [(i, c, np.zeros((rows,) if c in self.SHARED else (rows, draws)))
                         for i, c in enumerate(columns) if keep is None or c in keep]  # fmt: skip

    @classmethod
    def row_bytes(cls, columns: tuple[str, ...], draws: int | None = None,
                  keep: Sequence[str] | None = None) -> int:  # fmt: skip
        """The bytes a row of such a log takes (float64)."""
        if draws is None:
            return 8 * len(columns)
        return 8 * sum(1 if c in cls.SHARED else draws
                       for c in columns if keep is None or c in keep)  # fmt: skip

    def put(self, row: int, values: tuple[Any, ...]) -> None:
        if self.draws is None:
            self.rows[row] = values
        else:
            for i, _, col in self.kept:
                col[row] = values[i]

    def data(self, n: int) -> dict[str, np.ndarray]:
        """The first n rows, by column."""
        if self.draws is None:
            return {c: self.rows[:n, i] for i, c in enumerate(self.columns)}
        return {c: col[:n] for _, c, col in self.kept}


class Loop:
    """The loop over `backend`, by `clock`, running `cycle` (its controller held to its
    contract: a flight's CheckedController, or a batch's CheckedBatch), for cycles
    k < `n_max`; a cycle's failure
    (a SafetyFault, a BackendError) ends it, with `cycle_t` the time of the cycle it
    failed in. Rows are logged for t >= 0 (a run may settle before, unrecorded);
    `status` publishes the service's status stream (None: no status stream)."""

    def __init__(
        self,
        backend: Backend,
        clock: Clock,
        cycle: Cycle,
        *,
        period: float,
        n_max: int,
        tel: Telemetry | NoTelemetry | None = None,
        status: Callable[[], None] | None = None,
        status_rate_hz: float = 10.0,
        timing_rate_hz: float = 1.0,
        draws: int | None = None,
        keep: Sequence[str] | None = None,
    ):
        self.backend, self.clock, self.cycle = backend, clock, cycle
        ctrl = self.ctrl = cycle.ctrl  # held to its contract: a flight's, or a batch's
        self.period, self.n_max = period, n_max
        self.tel = tel if tel is not None else NoTelemetry()
        self.status = status
        self.status_every = max(1, round(1.0 / (status_rate_hz * period)))
        self.timing_every = max(1, round(1.0 / (timing_rate_hz * period)))
        self.internal_names = ctrl.internals() if isinstance(ctrl, CheckedController) else {}
        self.columns = (*LOG_COLUMNS, *backend.log_columns, *self.internal_names)
        stats_row = 8 * TimingStats.COLUMNS
        check_log_fits(period, n_max, FlightLog.row_bytes(self.columns, draws, keep) + stats_row)
        self.log = FlightLog(n_max, self.columns, draws, keep)
        self.stats = TimingStats(n_max)
        self.rows = 0  # rows logged so far
        self.cycle_t: float | None = None  # the time t of the cycle running (None: none yet)

    def data(self) -> dict[str, np.ndarray]:
        return self.log.data(self.rows)

    def run(self, first: int = 0, stop: Callable[[], bool] | None = None,
            arm: Callable[[], None] | None = None) -> None:  # fmt: skip
        """Cycles from k = `first` (negative: settling, unrecorded) until n_max, or until
        `stop()` is true at the start of a cycle; `arm` is called just before the clock
        starts (the rig's watchdog runs from its ENABLE to the first command)."""
        backend, tel, cycle, clock = self.backend, self.tel, self.cycle, self.clock
        guard, ctrl = cycle.guard, self.ctrl
        period, n_max, log, stats = self.period, self.n_max, self.log, self.stats
        status_every, timing_every, status = self.status_every, self.timing_every, self.status
        internals = ctrl.internals if isinstance(ctrl, CheckedController) else None
        extra = backend.log_columns and backend.log_values
        answers, timed = clock.answers, clock.timed
        mono = time.monotonic
        u = (0.0, 0.0)
        k = first
        with GcHold() as gc_hold:
            if arm is not None:
                arm()
            clock.start(backend, period)
            while k < n_max and not (stop is not None and stop()):
                self.cycle_t = k * period  # a read that fails fails this cycle
                sample, k, deadline, wake = clock.wait(k)
                if k >= n_max:
                    break
                t_read = mono()
                new = answers or guard.check_sample(sample.counter, sample.age_s)
                if new:
                    clock.new(sample)  # the phase lock: the next deadlines, after the samples
                t = self.cycle_t = k * period
                taken = clock.taken(t, t_read, sample)
                u_prev = u
                y = sample.angles
                r, u_cmd, u = cycle.run(t, taken, y, u_prev, backend.status(), new, sample.index)
                t_checks, t_ref, t_ctrl, t_guard = cycle.stamps
                backend.write(u)
                done = mono()
                if timed:
                    stats.wrote(done, t)
                values: dict[str, float] = {}
                if k >= 0:  # one row per cycle run; skipped cycles have none
                    row = log_row(t, k, y, r, u_cmd, u)
                    if extra:
                        row += extra()
                    if internals is not None and (values := internals(t)):
                        row += tuple(values.values())
                    try:
                        log.put(self.rows, row)
                    except (TypeError, ValueError):  # not numbers: the contract's to name
                        raise ctrl.fault("gave internals that are not all numbers", t) from None
                    self.rows += 1
                t_log = mono()
                cycle.watch(taken, y, u_prev, new)  # the command is out and logged
                t_watch = mono()
                if tel.wants("state"):  # built only for a subscriber
                    tel.publish(
                        "state",
                        {
                            "t": t, "k": k, "y": y, "y_ref": r.pos,
                            "e": (y[0] - r.pos[0], y[1] - r.pos[1]), "u_cmd": u_cmd, "u": u,
                            "age_s": sample.age_s, "counter": sample.counter,
                            "internals": values,
                        },
                    )  # fmt: skip
                if status is not None and k % status_every == 0:
                    status()
                if timed:
                    t_tel = mono()
                    stats.add(
                        wake - deadline, done - wake,
                        (t_read - wake, t_checks - t_read, t_ref - t_checks, t_ctrl - t_ref,
                         t_guard - t_ctrl, done - t_guard, t_log - done, t_watch - t_log,
                         t_tel - t_watch),
                        sample.age_s,
                    )  # fmt: skip
                if k % timing_every == timing_every - 1:  # 1 Hz slack work, after the stages
                    if timed and tel.wants("timing"):
                        tel.publish("timing", stats.summary(last=timing_every).as_dict())
                    gc_hold.safe_point()
                k += 1
                k += clock.after(stats, deadline, k)
