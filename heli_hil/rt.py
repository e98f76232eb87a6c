"""Real-time plumbing for the loop: scheduling, memory locking, GC control, sleeping to
absolute deadlines, and the timing statistics (as ros2_control and cyclictest report)."""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from heli_hil.config import RealtimeConfig

MCL_CURRENT = 1  # not MCL_FUTURE: it makes every later mapping fault in at once (docs)
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"


class _LatencyHold:
    """Holds the PM QoS CPU latency request at 0 us while open (as cyclictest does): no
    vCPU enters a deep idle state, so a sleeping loop's timer is not woken late (on this
    VM's haltpoll idle driver an idle vCPU woke timers 15+ ms late). Released on close
    or when the process ends."""

    def __init__(self) -> None:
        self._fd: int | None = None

    def hold(self) -> str | None:
        """Start holding; the reason in one line when not permitted."""
        if self._fd is not None:
            return None
        try:
            fd = os.open(CPU_DMA_LATENCY, os.O_WRONLY)
        except OSError as exc:
            return f"{CPU_DMA_LATENCY} not held at 0 ({exc.strerror}); idle CPUs may wake late"
        try:
            os.write(fd, struct.pack("i", 0))
        except OSError as exc:
            os.close(fd)
            return f"{CPU_DMA_LATENCY} not held at 0 ({exc.strerror}); idle CPUs may wake late"
        self._fd = fd
        return None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


LATENCY = _LatencyHold()


def set_fifo(priority: int) -> str | None:
    """SCHED_FIFO at `priority` for this thread; the reason in one line when refused."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        return f"SCHED_FIFO {priority} refused ({exc}); normal scheduling"
    return None


def pin(cpu: int) -> str | None:
    """This thread on `cpu` alone; the reason in one line when refused."""
    try:
        os.sched_setaffinity(0, {cpu})
    except (OSError, ValueError) as exc:
        return f"affinity to CPU {cpu} refused ({exc})"
    return None


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT); the reason in one line when refused."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT) != 0:
        return f"mlockall refused ({os.strerror(ctypes.get_errno())})"
    return None


def unlock_memory() -> None:
    """munlockall: this process's pages may be paged out again."""
    ctypes.CDLL(None).munlockall()


def make_realtime(cfg: RealtimeConfig) -> list[str]:
    """Ask for SCHED_FIFO, CPU affinity, mlockall and a zero CPU wake-up latency as
    configured; returns one line for each that was refused (the caller says so once)."""
    tried = []
    if cfg.hold_cpu_latency:
        tried.append(LATENCY.hold())
    if cfg.sched_fifo_priority > 0:
        tried.append(set_fifo(cfg.sched_fifo_priority))
    if cfg.cpu is not None:
        tried.append(pin(cfg.cpu))
    if cfg.mlockall:
        tried.append(lock_memory())
    return [why for why in tried if why is not None]


def undo_realtime() -> None:
    """Back to normal scheduling and idle states (for the slow work after the loop)."""
    LATENCY.release()
    with contextlib.suppress(PermissionError, OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


class GcHold:
    """Garbage collection out of the loop: freeze what exists, disable the collector,
    and collect only at safe points. The first hold of a process collects every
    generation first (the service's one flight: as it always did); later ones only the
    young generations. A full collection scans the whole heap, which every flight of a
    long-lived process (a campaign, a test worker: 0.1 s and more) paid again after the
    last one's unfreeze; old garbage frozen meanwhile waits for the collector after the
    flight."""

    held_before = False  # in this process

    def __enter__(self) -> GcHold:
        gc.collect(1 if GcHold.held_before else 2)
        GcHold.held_before = True
        gc.freeze()
        gc.disable()
        return self

    def safe_point(self) -> None:
        """A cheap young-generation collection, called where the loop has slack."""
        gc.collect(0)

    def __exit__(self, *exc: object) -> None:
        gc.enable()
        gc.unfreeze()


def idle_until(t: float) -> None:
    """Sleep until `t` (time.monotonic)."""
    left = t - time.monotonic()
    if left > 0:
        time.sleep(left)


def sleep_until(
    deadline: float,
    spin_s: float,
    idle: Callable[[float], None] = idle_until,
    poll: Callable[[], None] | None = None,
    warm: Callable[[], None] | None = None,
) -> float:
    """Wait until `deadline` (time.monotonic): `idle` until the last `spin_s` (a plain
    sleep, or a backend's, which takes its frames on the way), then busy-wait, calling
    `warm` once as it begins (a backend readying its write) and `poll` (a backend taking
    what arrives meanwhile) on every turn; returns the wake-up time."""
    idle(deadline - spin_s)
    now = time.monotonic()
    if warm is not None and now < deadline:
        warm()
        now = time.monotonic()
    while now < deadline:
        if poll is not None:
            poll()
        now = time.monotonic()
    return now


class PhaseLock:
    """Deadlines locked to a rig that streams its samples on a clock of its own (every
    `interval` s): each new sample's age at the read, against the `lead` wanted, is a
    phase error modulo the interval (a sample that came too late for this deadline is
    one interval older, the same phase), and the deadlines move by a fraction of it,
    at most `max_step` s a cycle. Without it the phase between the two clocks is the
    chance of the start, and a sample 0 to 1 interval older than it need be for a whole
    run. `shift` gives how much earlier (s) the next deadlines go."""

    def __init__(self, interval: float, lead: float, gain: float = 0.05, max_step: float = 1e-5):
        self.interval, self.lead, self.gain, self.max_step = interval, lead, gain, max_step

    def shift(self, age: float) -> float:
        half = 0.5 * self.interval
        error = (age - self.lead + half) % self.interval - half
        return max(-self.max_step, min(self.max_step, self.gain * error))


STAGES = ("read", "checks", "reference", "controller", "guard", "write", "log", "watch",
          "telemetry")  # fmt: skip
"""Where a cycle's work goes, in order (docs/service.md): drain and decode the rig's
frames; the freshness check and the health checks' gates; the reference; the
controller's step; the clamp and slew guard; encode and send the command (compute ends
here); the log row; the health checks that watch over more than a period; the
telemetry samples."""

Percentiles = tuple[float, float, float]  # p50, p99, max, us


@dataclass
class TimingSummary:
    cycles: int
    lateness_us: Percentiles
    compute_us: Percentiles
    overruns: int
    missed_cycles: int
    stages_us: dict[str, Percentiles] = field(default_factory=dict)
    age_us: Percentiles = (0.0, 0.0, 0.0)  # of the sample each cycle flew on, at its read
    # from each cycle's deadline to its command written: lateness and compute together,
    # so that work moved before the deadline and spilling past it is not lost between them
    response_us: Percentiles = (0.0, 0.0, 0.0)
    # the longest time between two commands written, s (what the rig's watchdog sees: a
    # stall after a write is missed cycles, not lateness), the t of the one before it,
    # and whether the run ended in it (a fault before the next command)
    command_gap: tuple[float, float, bool] = (0.0, 0.0, False)

    def as_dict(self) -> dict[str, float | int]:
        out: dict[str, float | int] = {
            "cycles": self.cycles,
            "lateness_p50_us": self.lateness_us[0],
            "lateness_p99_us": self.lateness_us[1],
            "lateness_max_us": self.lateness_us[2],
            "compute_p50_us": self.compute_us[0],
            "compute_p99_us": self.compute_us[1],
            "compute_max_us": self.compute_us[2],
            "overruns": self.overruns,
            "missed_cycles": self.missed_cycles,
            "command_gap_max_us": self.command_gap[0] * 1e6,
            "age_p50_us": self.age_us[0],
            "age_p99_us": self.age_us[1],
            "age_max_us": self.age_us[2],
            "response_p50_us": self.response_us[0],
            "response_p99_us": self.response_us[1],
            "response_max_us": self.response_us[2],
        }
        for name, (p50, p99, _) in self.stages_us.items():
            out[f"{name}_p50_us"], out[f"{name}_p99_us"] = p50, p99
        return out


def _quantile(x: np.ndarray, q: float) -> np.ndarray:
    """The q-quantile of each column of the sorted `x`, interpolated linearly between
    neighbours (numpy's default method)."""
    pos = (len(x) - 1) * q
    lo = int(pos)
    hi = min(lo + 1, len(x) - 1)
    return x[lo] + (pos - lo) * (x[hi] - x[lo])


class TimingStats:
    """Wake-up lateness, compute time, the sample's age and each stage's time per cycle
    (s), one row a cycle in one preallocated array, so that a summary is one sort."""

    COLUMNS = 3 + len(STAGES)  # lateness, compute, age, STAGES

    def __init__(self, capacity: int):
        self.rows = np.zeros((capacity, self.COLUMNS))
        self.n = 0
        self.overruns = 0
        self.missed = 0
        self.command_gap: tuple[float, float, bool] = (0.0, 0.0, False)  # TimingSummary's
        # the latest command: when it was written (nan: none yet) and its cycle's t
        self._written_at, self._written_t = float("nan"), 0.0

    def add(
        self,
        lateness: float,
        compute: float,
        stages: tuple[float, ...] | None = None,
        age: float = 0.0,
    ) -> None:
        """One cycle: its lateness and compute time, where given the time of each of
        STAGES (a backend that paces the loop reads before the wake-up: its read stage
        is what is left after the wait), and the age of the sample it flew on when read
        (how old the measurement the command answers is)."""
        row = self.rows[self.n % len(self.rows)]
        row[0], row[1], row[2] = lateness, compute, age
        if stages is not None:
            row[3:] = stages
        self.n += 1

    def wrote(self, at: float, t: float) -> None:
        """A command written at `at` (time.monotonic) by the cycle of time t."""
        if at - self._written_at > self.command_gap[0]:  # never true before the first
            self.command_gap = (at - self._written_at, self._written_t, False)
        self._written_at, self._written_t = at, t

    def ended(self, at: float) -> None:
        """The run ended at `at` without another command: the time since the latest
        one, where that is the longest."""
        if at - self._written_at > self.command_gap[0]:
            self.command_gap = (at - self._written_at, self._written_t, True)

    def summary(self, last: int | None = None) -> TimingSummary:
        """Statistics over all cycles kept, or the `last` ones."""
        n = min(self.n, len(self.rows))
        idx = np.arange(self.n - min(n, last or n), self.n) % len(self.rows)
        if len(idx) == 0:
            zero = (0.0, 0.0, 0.0)
            return TimingSummary(0, zero, zero, self.overruns, self.missed,
                                 command_gap=self.command_gap)  # fmt: skip
        rows = self.rows[idx]
        response = rows[:, 0] + rows[:, 1]  # per cycle, before the columns are sorted apart
        # numpy's percentile is 10x slower here than one sort
        x = np.sort(np.column_stack((rows, response)), axis=0) * 1e6
        p50, p99, top = _quantile(x, 0.5), _quantile(x, 0.99), x[-1]
        cols = [(float(a), float(b), float(c)) for a, b, c in zip(p50, p99, top, strict=True)]
        stages = dict(zip(STAGES, cols[3:-1], strict=True))
        return TimingSummary(
            self.n, cols[0], cols[1], self.overruns, self.missed, stages,
            age_us=cols[2], response_us=cols[-1], command_gap=self.command_gap,
        )  # fmt: skip
