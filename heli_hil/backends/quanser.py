"""`quanser`: a Quanser HIL board (Q2-USB, Q8-USB, ...) through Quanser's Python SDK,
`quanser.hardware`, as docs/hardware.md (*The vendor facts*) describes it.

The board's clock paces the loop (`owns_clock`): an encoder-reader task at the loop
rate, `task_read_encoder` blocking until each sample, the analog write right after it,
as the vendor's own control example does. The board watchdog (expiration state 0 V
where the board supports it) is reloaded every cycle; its expiry, a buffer overflow or
any HIL error ends the run as a FAULT. Every way out writes 0 V, stops and deletes the
task and stops the watchdog; close() closes the card.

The SDK is not on PyPI: it is imported when the backend opens, and its absence is one
line saying what to install.
"""

from __future__ import annotations

import array
import math
import sys
import time
from typing import Any

from heli_hil.backends.base import (
    Backend,
    BackendError,
    BackendRefused,
    BackendStatus,
    RigStillDriven,
    Sample,
    driven,
)
from heli_hil.backends.clock import ClockMap
from heli_hil.config import Config, QuanserConfig
from heli_hil.rig import RigIO
from heli_hil.units import rad2deg

QERR_BOARD_NOT_FOUND = 108  # from the SDK's error list (quanser_errors)
QERR_BUFFER_OVERFLOW = 111
REST_POLL_S = 0.01  # encoder reads while checking that the arm is at rest

SDK_MISSING = (
    "the Quanser HIL SDK for Python (quanser.hardware) is not installed: install "
    "Quanser's SDK and its Python packages for this interpreter (docs/hardware.md)"
)


def import_sdk() -> Any:
    """The `quanser.hardware` module, or BackendRefused saying what is missing."""
    try:
        import quanser.hardware as hardware
    except ImportError:
        raise BackendRefused(SDK_MISSING) from None
    return hardware


class QuanserBackend(Backend):
    owns_clock = True

    def __init__(self, q: QuanserConfig, rig: RigIO, *, period: float, board: str | None = None):
        self.q, self.rig, self.period = q, rig, period
        self.watchdog_s = q.watchdog_s
        kind, _, ident = (board or q.board).partition(":")
        self.board_type, self.board_id = kind, ident or "0"
        self.name = f"{self.board_type}:{self.board_id}"
        self.hw: Any = None
        self.card: Any = None
        self.task: Any = None
        self._watchdog_running = False
        self._armed = False
        self._touched = False  # this run wrote to the outputs (so disarm has work to do)
        self._expiration_state = False
        self._k = -1
        self._clock = ClockMap()
        self._enc = array.array("I", q.encoder_channels)
        self._ao = array.array("I", q.analog_channels)
        self._counts = array.array("i", [0, 0])
        self._volts = array.array("d", [0.0, 0.0])
        self._monitor = q.monitor
        self._ai = array.array("I", q.monitor.channels if q.monitor else (0, 0))
        self._ai_volts = array.array("d", [0.0, 0.0])
        self._report = BackendStatus()
        self._last_volts: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_config(cls, cfg: Config, channel: str | None, *, lockstep: bool) -> QuanserBackend:
        """`--backend quanser [--board TYPE:ID]` (default: quanser.board)."""
        if lockstep:
            raise BackendRefused("a Quanser board runs on its own clock: drop --lockstep")
        if channel is not None and ":" not in channel:
            raise BackendRefused(f"--board '{channel}' must be TYPE:ID, e.g. q2_usb:0")
        return cls(cfg.quanser, cfg.rig.io(), period=cfg.run.period_s, board=channel)

    def _err(self, what: str, exc: Any) -> BackendError:
        return BackendError(f"{self.name}: {what}: {exc.get_error_message() or exc}")

    # -- Backend ------------------------------------------------------------------------
    def open(self) -> None:
        self.hw = import_sdk()
        card = self.hw.HIL()
        try:
            card.open(self.board_type, self.board_id)
        except self.hw.HILError as exc:
            if abs(exc.error_code) == QERR_BOARD_NOT_FOUND:
                raise BackendError(
                    f"no {self.board_type} board '{self.board_id}' found (is it plugged in "
                    "and its driver installed?)"
                ) from None
            raise self._err("cannot open the board", exc) from None
        self.card = card

    def arm(self, clear_watchdog: bool) -> list[str]:
        notes: list[str] = []
        card, HILError = self.card, self.hw.HILError
        try:
            if card.watchdog_is_expired():
                if not clear_watchdog:
                    raise BackendError(
                        f"{self.name}: the board's watchdog is latched (it expired in an "
                        "earlier run: a service that died or stalled); find out why, then "
                        "run with --clear-watchdog"
                    )
                card.watchdog_clear()
                notes.append("cleared the board's latched watchdog (--clear-watchdog)")
            self._touched = True
            self._write_board((0.0, 0.0))
            if self._monitor is not None:
                self._check_monitor()
            self._check_rest()
            card.set_encoder_counts(self._enc, 2, array.array("i", [0, 0]))
            try:
                card.watchdog_set_analog_expiration_state(self._ao, 2, array.array("d", [0.0, 0.0]))
                self._expiration_state = True
            except HILError:
                notes.append(
                    f"{self.name} cannot set a watchdog expiration state: if this process "
                    "dies, its last volts stay on the amplifiers; keep the E-stop at hand "
                    "(every normal way out still writes 0 V)"
                )
            self._k, self._clock = -1, ClockMap()  # the task's ticks count from 0
            buffer = max(2, math.ceil(self.q.buffer_s / self.period))
            self.task = card.task_create_encoder_reader(buffer, self._enc, 2)
            card.watchdog_start(self.q.watchdog_s)
            self._watchdog_running = True
            card.task_start(
                self.task, self.hw.Clock.HARDWARE_CLOCK_0, 1.0 / self.period, self.hw.HIL.INFINITE
            )
        except HILError as exc:
            raise self._err("cannot arm", exc) from None
        self._armed = True
        return notes

    def _check_monitor(self) -> None:
        """BackendRefused unless the voltage monitor reads 0 V with 0 V written (its
        channels or gain are wrong otherwise, and every cycle would fault)."""
        self._read_monitor()
        read = self._report.motor_volts
        if max(map(abs, read)) > 0.25:
            raise BackendRefused(
                f"{self.name}: the voltage monitor reads {read[0]:.2f} V / {read[1]:.2f} V "
                "with 0 V written: check quanser.monitor (channels, gain) against the wiring"
            )

    def _check_rest(self) -> None:
        """BackendRefused unless the pitch lies still on its stop for
        quanser.rest_check_s: the pitch encoder is zeroed there and the rest pose is its
        offset. Yaw has no stop: its zero is wherever it is when the run starts."""
        enc = self.rig.pitch_encoder
        self.card.read_encoder(self._enc, 2, self._counts)
        lo = hi = self._counts[0]
        end = time.monotonic() + self.q.rest_check_s
        while time.monotonic() < end:
            time.sleep(REST_POLL_S)
            self.card.read_encoder(self._enc, 2, self._counts)
            lo, hi = min(lo, self._counts[0]), max(hi, self._counts[0])
            moved = (hi - lo) * enc.rad_per_count
            if moved > self.q.si("rest_tolerance_deg"):
                raise BackendRefused(
                    f"{self.name}: the pitch is moving ({rad2deg(moved):.1f} deg within "
                    f"{self.q.rest_check_s:g} s); let the arm come to rest on its stop, then "
                    "start again (the pitch encoder is zeroed at the rest pose)"
                )

    def read_sample(self) -> Sample:
        card = self.card
        try:
            card.task_read_encoder(self.task, 1, self._counts)
            reloaded = card.watchdog_reload()
        except self.hw.HILError as exc:
            if abs(exc.error_code) == QERR_BUFFER_OVERFLOW:
                raise BackendError(
                    f"{self.name}: the board's sample buffer overflowed: the loop fell behind "
                    f"its clock by more than {self.q.buffer_s:g} s"
                ) from None
            raise self._err("reading the encoders failed", exc) from None
        if not reloaded:
            raise BackendError(
                f"{self.name}: the board's watchdog expired (no reload for "
                f"{self.q.watchdog_s * 1e3:g} ms)"
            )
        if self._monitor is not None:
            self._read_monitor()
        now = time.monotonic()
        self._k += 1
        taken = self._clock.host_time(self._k * self.period, now)
        angles = self.rig.angles(self._counts[0], self._counts[1])
        return Sample(angles, self._k, max(0.0, now - taken))

    def _read_monitor(self) -> None:
        """The applied motor volts from the voltage monitor, read right after the sample
        and before this cycle's write: they reflect the command written last cycle."""
        try:
            self.card.read_analog(self._ai, 2, self._ai_volts)
        except self.hw.HILError as exc:
            raise self._err("reading the voltage monitor failed", exc) from None
        g = self._monitor.gain  # type: ignore[union-attr]
        r = self._report
        r.motor_volts = (self._ai_volts[0] / g, self._ai_volts[1] / g)
        r.commanded_volts = self._last_volts

    def _write_board(self, motor_volts: tuple[float, float]) -> None:
        b = self.rig.board_volts(motor_volts)
        self._volts[0], self._volts[1] = b[0], b[1]
        self.card.write_analog(self._ao, 2, self._volts)
        self._last_volts = motor_volts

    def write(self, motor_volts: tuple[float, float]) -> None:
        try:
            self._write_board(motor_volts)
        except self.hw.HILError as exc:
            raise self._err("writing the amplifier volts failed", exc) from None

    def latch(self) -> list[str]:
        """0 V, then no more reloads: the board's watchdog expires into its 0 V
        expiration state and stays latched until watchdog_clear (`--clear-watchdog`)."""
        if self.card is None or not self._touched or not self._expiration_state:
            return [f"{self.name} cannot latch a stop without a watchdog expiration state"]
        card = self.card
        try:
            self._write_board((0.0, 0.0))
            deadline = time.monotonic() + 3.0 * self.q.watchdog_s
            while not card.watchdog_is_expired():
                if time.monotonic() >= deadline:
                    raise BackendError(f"{self.name}: the watchdog did not expire for the latch")
                time.sleep(self.q.watchdog_s / 10.0)
        except self.hw.HILError as exc:
            raise self._err("latching the stop failed", exc) from None
        return ["the board's watchdog latched the stop: the next run needs --clear-watchdog"]

    def disarm(self) -> None:
        """0 V, then the task stopped and deleted and the watchdog stopped, each tried
        whatever failed before it; BackendError if 0 V could not be confirmed."""
        if self.card is None or not self._touched:
            return  # this run never drove the outputs: nothing of it to make safe
        card, HILError = self.card, self.hw.HILError
        problems: list[str] = []
        zero = False
        try:
            expired = card.watchdog_is_expired()
            if expired and self._expiration_state:
                zero = True  # the board set its expiration state, 0 V
            else:
                if expired:  # no expiration state: clearing is the only way to write 0 V
                    card.watchdog_clear()
                    problems.append("the watchdog had expired; cleared to write 0 V")
                self._write_board((0.0, 0.0))
                zero = True
        except HILError as exc:
            problems.append(f"0 V not written: {exc.get_error_message()}")
        if self.task is not None:
            for step in (card.task_stop, card.task_delete):
                try:
                    step(self.task)
                except HILError as exc:
                    problems.append(f"{step.__name__}: {exc.get_error_message()}")
            self.task = None
        if self._watchdog_running:
            try:
                card.watchdog_stop()
            except HILError as exc:
                problems.append(f"watchdog_stop: {exc.get_error_message()}")
            self._watchdog_running = False
        self._armed = self._touched = False
        if not zero:
            raise BackendError(f"{self.name}: " + "; ".join(problems))
        if self._monitor is not None:  # the monitor says what the amplifiers drive now
            try:
                self._read_monitor()
            except BackendError:
                return  # 0 V was written; the monitor's own failure is no news of the rig
            if driven(self._report.motor_volts):
                raise RigStillDriven(self.name, self._report.motor_volts)

    def status(self) -> BackendStatus:
        r = self._report
        r.serial = self._k
        r.enabled = self._armed
        if self._monitor is None:
            r.commanded_volts = None  # the UPM reports no applied volts to the board
        r.heartbeat_age_s = 0.0
        return r

    def close(self) -> None:
        """Close the card (after disarm); a failure to close is said on stderr, as the
        run's outcome is already decided."""
        if self.card is not None:
            card, self.card = self.card, None
            try:
                card.close()
            except self.hw.HILError as exc:
                print(f"heli-hil: {self._err('closing the card failed', exc)}", file=sys.stderr)
