"""A data-acquisition board with the helicopter wired to it, as Quanser's HIL boards
behave (docs/hardware.md, *The vendor facts*): two analog outputs into the
amplifiers (DAC range), two encoder counters, a sample clock that fills a buffer of
`samples_in_buffer` and overflows when its reader falls behind, and a watchdog that
sets the outputs to an expiration state and then refuses I/O until cleared.

No clock and no I/O of its own: every call names the board time it happens at. The
fake Quanser board process (device_sim.fake_quanser) and the in-process `sim` backend
(heli_hil.device_sim.board_backend) run one on their clocks.
"""

from __future__ import annotations

from collections import deque

from heli_hil.config import Config
from heli_hil.device_sim.hardware import Hardware
from heli_hil.errors import HeliError


class BoardError(HeliError, RuntimeError):
    """What the board refuses, as the vendor's error (`code` names it)."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


class SimBoard:
    def __init__(
        self,
        cfg: Config,
        *,
        scenario: str | None = None,
        seed: int | None = None,
        expiration_state_supported: bool = True,
    ):
        self.hw = Hardware(cfg, scenario=scenario, seed=seed)
        self.dac_range_v = cfg.quanser.dac_range_v  # the board's, as the quanser backend's
        self.expiration_state_supported = expiration_state_supported
        self.outputs = (0.0, 0.0)  # DAC volts in force
        self.expiration_state: tuple[float, float] | None = None
        self.wd_timeout: float | None = None  # running when set
        self.wd_deadline = 0.0
        self.expired = False
        self.expired_at: float | None = None
        self.last_reload: float | None = None
        # the sample clock of one encoder-reader task
        self.task_period: float | None = None
        self.task_t0 = 0.0
        self.task_next = 0  # index of the next tick to sample
        self.task_size = 0
        self.buffer: deque[tuple[int, int, int]] = deque()  # (index, pitch, yaw)
        self.overflowed = False

    # -- time ---------------------------------------------------------------------------
    def advance(self, now: float) -> None:
        """Physics, the watchdog and the task clock up to board time `now`, in order."""
        if self.task_period is not None:
            while (t_k := self.task_t0 + self.task_next * self.task_period) <= now:
                self._physics(t_k)
                pc, yc = self.hw.counts(t_k)
                self.buffer.append((self.task_next, pc, yc))
                self.task_next += 1
                if len(self.buffer) > self.task_size:
                    self.overflowed = True
                    self.buffer.popleft()
        self._physics(now)

    def _physics(self, now: float) -> None:
        if self.wd_timeout is not None and not self.expired and self.wd_deadline <= now:
            self.hw.advance(self.wd_deadline, self._motor(), True)
            self.expired, self.expired_at = True, self.wd_deadline
            if self.expiration_state is not None:
                self.outputs = self.expiration_state
        self.hw.advance(now, self._motor(), self.flying)

    @property
    def flying(self) -> bool:
        """A control loop flies the rig: its watchdog runs and has not expired (the
        backends start it when they arm and stop it when they disarm)."""
        return self.wd_timeout is not None and not self.expired

    def _motor(self) -> tuple[float, float]:
        return self.hw.motor_volts(self.outputs)

    def applied(self, now: float) -> tuple[float, float]:
        """Motor volts reaching the motors (what a current monitor would show)."""
        return self.hw.applied(self._motor(), now)

    def _live(self, now: float) -> None:
        self.advance(now)
        if self.expired:
            raise BoardError(
                "QERR_WATCHDOG_EXPIRED",
                "the watchdog timer has expired: I/O is refused until watchdog_clear",
            )

    # -- immediate I/O ------------------------------------------------------------------
    def write_analog(self, now: float, volts: tuple[float, float]) -> None:
        self._live(now)
        for v in volts:
            if not abs(v) <= self.dac_range_v:
                raise BoardError(
                    "QERR_INVALID_ANALOG_OUTPUT_RANGE",
                    f"analog output {v} V is outside +-{self.dac_range_v} V",
                )
        self.outputs = (float(volts[0]), float(volts[1]))

    def read_monitor(self, now: float) -> tuple[float, float]:
        """The applied motor volts, as a voltage monitor on the analog inputs reads them."""
        self._live(now)
        return self.applied(now)

    def read_encoder(self, now: float) -> tuple[int, int]:
        self._live(now)
        return self.hw.counts(now)

    def zero_encoders(self, now: float) -> None:
        self._live(now)
        self.hw.zero_encoders()

    # -- task ---------------------------------------------------------------------------
    def task_start(self, now: float, frequency_hz: float, samples_in_buffer: int) -> None:
        self.advance(now)
        self.task_period, self.task_t0 = 1.0 / frequency_hz, now
        self.task_next, self.task_size = 0, samples_in_buffer
        self.buffer.clear()
        self.overflowed = False

    def task_stop(self) -> None:
        self.task_period = None
        self.buffer.clear()

    def next_tick(self) -> float | None:
        """Board time of the task's next sample (None without a running task)."""
        if self.task_period is None:
            return None
        return self.task_t0 + self.task_next * self.task_period

    def task_take(self, now: float) -> tuple[int, int, int] | None:
        """The oldest buffered sample (index, counts, counts), None when none is due yet;
        BoardError after an overflow (the task must be stopped) or once expired."""
        self._live(now)
        if self.overflowed:
            raise BoardError(
                "QERR_BUFFER_OVERFLOW",
                f"the task buffer ({self.task_size} samples) overflowed: the reader fell "
                "behind the board's clock",
            )
        return self.buffer.popleft() if self.buffer else None

    # -- watchdog -------------------------------------------------------------------------
    def watchdog_set_expiration_state(self, volts: tuple[float, float]) -> None:
        if not self.expiration_state_supported:
            raise BoardError(
                "QERR_FUNCTION_NOT_SUPPORTED",
                "this board cannot set an analog expiration state",
            )
        self.expiration_state = (float(volts[0]), float(volts[1]))

    def watchdog_start(self, now: float, timeout_s: float) -> None:
        self._live(now)
        self.wd_timeout = timeout_s
        self.wd_deadline = now + timeout_s
        self.last_reload = now

    def watchdog_reload(self, now: float) -> bool:
        """True when reloaded in time, False when it had already expired."""
        self.advance(now)
        if self.expired or self.wd_timeout is None:
            return not self.expired
        self.wd_deadline = now + self.wd_timeout
        self.last_reload = now
        return True

    def watchdog_stop(self, now: float) -> None:
        self.advance(now)
        self.wd_timeout = None  # an expired state stays expired

    def watchdog_clear(self, now: float) -> None:
        self.advance(now)
        self.expired, self.expired_at = False, None
        self.wd_timeout = None
