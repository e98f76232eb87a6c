"""The one interface the service flies the rig through (as ros2_control's hardware
interface): `can` on the device protocol, `quanser` on a Quanser HIL board, `sim` on the
device simulator in-process (heli_hil.backends picks them by name). Nothing
transport-specific lives above it."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

from heli_hil.errors import HeliError
from heli_hil.rig import IndexLatch
from heli_hil.rt import idle_until


class BackendError(HeliError, RuntimeError):
    """The rig cannot be reached, refuses, or fails under the loop: a FAULT, with what
    happened in one line."""


class BackendRefused(BackendError):
    """The rig does not match what this run was asked to do (a user mistake: mode,
    period, rates): refused before anything is armed."""


ZERO_V = 0.1  # applied motor volts below this read as 0 V (a status frame resolves 10 mV)


def driven(volts: tuple[float, float]) -> bool:
    """Whether applied motor volts a rig reports are not 0 V."""
    return abs(volts[0]) >= ZERO_V or abs(volts[1]) >= ZERO_V


class RigStillDriven(BackendError):
    """The rig took 0 V and DISABLE, yet reports its amplifiers still driving the motors
    (a stuck amplifier): nothing the service can send makes it safe."""

    def __init__(self, rig: str, volts: tuple[float, float]):
        self.volts = volts
        super().__init__(
            f"{rig} still drives the motors after DISABLE (pitch {volts[0]:.1f} V, yaw "
            f"{volts[1]:.1f} V applied): cut amplifier power"
        )


@dataclass(frozen=True, slots=True)
class Sample:
    """The newest encoder sample: angles in rad, its counter, and its age in s (from
    when the rig took it, on the host clock); per encoder its index latch where the rig
    reports one (None: no index channel, or no pulse yet)."""

    angles: tuple[float, float]
    counter: int
    age_s: float
    index: tuple[IndexLatch | None, IndexLatch | None] = (None, None)


@dataclass
class BackendStatus:
    """What the rig reports about itself. `serial` grows with every new report;
    `commanded_volts` are the motor volts of the command that report reflects (None
    when the rig cannot say), to hold `motor_volts` against."""

    serial: int = 0
    commanded_volts: tuple[float, float] | None = None
    enabled: bool = False
    watchdog_expired: bool = False
    saturated: tuple[bool, bool] = (False, False)
    motor_volts: tuple[float, float] = (0.0, 0.0)
    rejected: int = 0
    dropped: int = 0
    heartbeat_age_s: float = float("inf")
    extra: dict[str, Any] = field(default_factory=dict)


class Backend(ABC):
    """Open/arm, read the latest sample, write motor volts, disarm to the safe state.

    A context manager: `with backend:` closes it however the block ends (whoever opens
    it closes it); close is safe to call twice. A backend whose `owns_clock` is true
    paces the loop itself: its `read_sample` blocks until the rig's next sample (a
    board's hardware clock), and the service sleeps to no deadline of its own."""

    owns_clock: bool = False
    watchdog_s: float | None = None  # the rig's watchdog in force (known after open), s
    # the interval of the samples a rig streams on a clock of its own, unpaced by the loop
    # (known after open; None: it samples when read, or it paces the loop)
    sample_interval_s: float | None = None
    # time is the backend's own, one period per command, read from no clock (the offline
    # plant): the loop flies it by heli_hil.loop.VirtualClock
    virtual_time: bool = False
    log_columns: tuple[str, ...] = ()  # what it adds to each row of the log (`log_values`)

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abstractmethod
    def open(self) -> None:
        """Connect, wait for the rig's heartbeat and check that it matches this run:
        BackendError if there is no rig (or more than one), BackendRefused on a
        mismatch."""

    @abstractmethod
    def arm(self, clear_watchdog: bool) -> list[str]:
        """Take the rig for this run and enable the amplifiers (outputs at 0 V),
        confirmed by the rig. A latched watchdog is cleared only when `clear_watchdog`
        is set (a deliberate act, as Quanser's watchdog_clear); otherwise BackendError
        saying so. Returns notes for the user (e.g. that a latch was cleared)."""

    @abstractmethod
    def read_sample(self) -> Sample:
        """The newest sample (in lockstep: the one answering the last command; with
        `owns_clock`: the next sample of the rig's clock, blocking until it is taken,
        its `counter` counting the clock's ticks)."""

    def idle_until(self, t: float) -> None:
        """Wait until `t` (time.monotonic) between cycles; a backend may take the rig's
        frames on the way, so that the next `read_sample` has little left to do."""
        idle_until(t)

    def poll(self) -> None:
        """Take what the rig sent, without blocking: called on every turn of the busy
        wait just before a deadline (`service.realtime.spin_s`), so that a frame arriving
        then is no work left for the deadline. A rig read on demand has nothing to take."""
        return None

    def warm(self) -> None:
        """Run the pure part of the next `write` once, sending nothing: called as the
        busy wait before a deadline begins, so that the write finds its code and data
        in the caches (on this VM a cold encode costs ten times a warm one,
        docs/benchmarks.md). A write that is one vendor call has nothing to ready."""
        return None

    def log_values(self) -> tuple[float, ...]:
        """The values of `log_columns` for the sample just read (a rig that knows more
        than its encoders say: the offline plant's true angles)."""
        return ()

    @abstractmethod
    def write(self, motor_volts: tuple[float, float]) -> None:
        """Command motor volts (already clamped by the caller)."""

    def latch(self) -> list[str]:
        """Latch the rig's stop as its watchdog's trip does (0 V at once, and every run
        after refused until `--clear-watchdog`): a remote E-stop's, before the disarm
        (docs/estop.md). BackendError when the rig does not confirm it. A rig with no
        such request says so in the notes returned."""
        return [f"{type(self).__name__} cannot latch a stop: the next run arms as usual"]

    @abstractmethod
    def disarm(self) -> None:
        """0 V on both channels, amplifiers disabled, the rig released; safe to call at
        any time. BackendError when the rig does not confirm it; RigStillDriven when a rig
        that reports its applied volts confirms, but still drives a motor."""

    @abstractmethod
    def status(self) -> BackendStatus:
        """The rig's latest self-report."""

    @abstractmethod
    def close(self) -> None:
        """Release the transport (after disarm); a second call does nothing."""
