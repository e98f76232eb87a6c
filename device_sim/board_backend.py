"""`sim`: the simulated rig in this process, no bus and no board. A SimBoard
(device_sim.board: the helicopter, its amplifiers and encoders, a watchdog that sets
0 V and latches, a sample clock with a buffer that overflows) behind the Backend
interface, so that tests of the loop and its safety run anywhere, without root or a
network namespace.

In real time the board's clock paces the loop (`owns_clock`), as on a Quanser board:
`read_sample` sleeps to the next tick of the monotonic clock. In lockstep the board's
time steps one period per command.
"""

from __future__ import annotations

import math
import time

from heli_hil.backends.base import (
    Backend,
    BackendError,
    BackendStatus,
    RigStillDriven,
    Sample,
    driven,
)
from heli_hil.config import Config
from heli_hil.device_sim.board import BoardError, SimBoard
from heli_hil.rt import sleep_until


class SimBackend(Backend):
    def __init__(
        self,
        cfg: Config,
        *,
        lockstep: bool = False,
        scenario: str | None = None,
        seed: int | None = None,
        expiration_state: bool = True,
        board: SimBoard | None = None,
    ):
        """A new simulated rig, or `board`: one that earlier backends flew (its time,
        state and latched watchdog carry over, as a real rig's do)."""
        self.cfg, self.lockstep, self.owns_clock = cfg, lockstep, not lockstep
        self.period = cfg.run.period_s
        self.rig = cfg.rig.io()
        self.board = board or SimBoard(
            cfg, scenario=scenario, seed=seed, expiration_state_supported=expiration_state
        )
        self.watchdog_s = cfg.device.watchdog_timeout_s
        self.spin_s = cfg.service.realtime.spin_s
        self._origin = 0.0
        self._t = 0.0  # board time in lockstep
        self._open = self._armed = False
        self._k = 0
        self._commanded: tuple[float, float] | None = None
        self._report = BackendStatus()

    @classmethod
    def from_config(cls, cfg: Config, channel: str | None, *, lockstep: bool) -> SimBackend:
        """`--backend sim`: the plant of `device.scenario` (a channel names another)."""
        return cls(cfg, lockstep=lockstep, scenario=channel or None)

    def now(self) -> float:
        """Board time: the monotonic clock since open, or the stepped time in lockstep."""
        return self._t if self.lockstep else time.monotonic() - self._origin

    def _board(self, what: str) -> BackendError:
        return BackendError(f"sim board: {what}")

    # -- Backend ------------------------------------------------------------------------
    def open(self) -> None:
        if self._open:
            raise BackendError("sim board: already open")
        self._t = self.board.hw.t
        self._origin = time.monotonic() - self._t
        self._open = True

    def arm(self, clear_watchdog: bool) -> list[str]:
        if not self._open:
            raise BackendError("sim board: not open")
        b, now, notes = self.board, self.now(), []
        b.advance(now)
        if b.expired:
            if not clear_watchdog:
                raise BackendError(
                    "the sim board's watchdog is latched (it expired in an earlier run); "
                    "find out why, then run with --clear-watchdog"
                )
            b.watchdog_clear(now)
            notes.append("cleared the sim board's latched watchdog (--clear-watchdog)")
        try:
            b.write_analog(now, (0.0, 0.0))
            if b.expiration_state_supported:
                b.watchdog_set_expiration_state((0.0, 0.0))
            size = max(1, math.ceil(self.cfg.quanser.buffer_s / self.period))  # as a board's
            b.task_start(now, 1.0 / self.period, size)
            b.watchdog_start(now, self.watchdog_s)
        except BoardError as exc:
            raise self._board(str(exc)) from None
        self._k, self._armed = 0, True
        return notes

    def read_sample(self) -> Sample:
        if not self._armed:
            raise BackendError("sim board: not armed")
        b = self.board
        b.advance(self.now())
        tick = b.next_tick()
        assert tick is not None
        if not b.buffer and not self.lockstep:  # a backlog is read at once, as on a board
            sleep_until(self._origin + tick, self.spin_s)
        now = self.now()
        try:
            got = b.task_take(now)
            if not b.watchdog_reload(now):
                raise self._board(f"watchdog expired (no command for {self.watchdog_s * 1e3:g} ms)")
        except BoardError as exc:
            raise self._board(str(exc)) from None
        assert got is not None  # the tick has passed
        k, pc, yc = got
        self._k = k
        taken = k * self.period + b.task_t0
        return Sample(self.rig.angles(pc, yc), k, max(0.0, now - taken))

    def write(self, motor_volts: tuple[float, float]) -> None:
        now = self.now()
        try:
            self.board.write_analog(now, self.rig.board_volts(motor_volts))
        except BoardError as exc:
            raise self._board(str(exc)) from None
        self._commanded = motor_volts
        if self.lockstep:  # on to the board's next tick, exactly
            self._t = self.board.next_tick() or self._t + self.period

    def latch(self) -> list[str]:
        """As the quanser backend: 0 V, then no more reloads, so that the watchdog expires
        into its 0 V state and latches (in lockstep the board's time runs on to it)."""
        b = self.board
        if not self._armed or b.expiration_state is None:
            return ["the sim board cannot latch a stop without an expiration state"]
        try:
            b.write_analog(self.now(), (0.0, 0.0))
        except BoardError as exc:
            raise self._board(str(exc)) from None
        if self.lockstep:
            self._t = max(self._t, b.wd_deadline)
        else:
            sleep_until(self._origin + b.wd_deadline, self.spin_s)
        b.advance(self.now())
        if not b.expired:
            raise self._board("the watchdog did not expire for the latch")
        return ["the sim board's watchdog latched the stop: the next run needs --clear-watchdog"]

    def disarm(self) -> None:
        if not self._armed:
            return
        b, now = self.board, self.now()
        self._armed = False
        b.advance(now)
        if not b.expired:
            b.write_analog(now, (0.0, 0.0))
        elif b.expiration_state is None:  # only clearing lets 0 V be written
            b.watchdog_clear(now)
            b.write_analog(now, (0.0, 0.0))
        b.task_stop()
        b.watchdog_stop(now)
        if b.outputs != (0.0, 0.0):
            raise BackendError(f"sim board: outputs at {b.outputs} V after disarm")
        if driven(applied := b.applied(now)):
            raise RigStillDriven("the sim board", applied)

    def status(self) -> BackendStatus:
        b = self.board
        r = self._report
        r.serial = self._k
        r.commanded_volts = self._commanded
        r.enabled = self._armed
        r.watchdog_expired = b.expired
        r.motor_volts = b.applied(b.hw.t)
        r.saturated = self.rig.saturated(b.outputs)
        r.heartbeat_age_s = 0.0
        return r

    def close(self) -> None:
        self._open = False
