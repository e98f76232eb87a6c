"""The Backend on the CAN device protocol (docs/protocol.md), over any python-can bus.

A run is a session: OPEN gives it a clean sequence window on the device; every request
is confirmed by a status frame of this session whose `last_seq` has reached it, so a
stale status of an earlier run never counts. Every wait sends at most one command per
control period, whatever the bus echoes. Frames are drained without blocking inside
the loop's own thread (no receive thread to compete for the GIL); in lockstep the
sample answering the last command is waited for.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import secrets
import time
from collections.abc import Callable, Iterable
from typing import Any

import can

from heli_hil import protocol as P
from heli_hil.backends.base import (
    Backend,
    BackendError,
    BackendRefused,
    BackendStatus,
    RigStillDriven,
    Sample,
    driven,
)
from heli_hil.backends.clock import ClockMap, Unwrap
from heli_hil.bus import BusError, Pending, open_bus, received_ago, rehearse_send
from heli_hil.config import WATCHDOG_PERIODS, Config
from heli_hil.rig import IndexLatch, RigIO
from heli_hil.rt import idle_until

OPEN_TIMEOUT_S = 3.0  # rides out the lease of a session whose service died (1.5 s)
ARM_TIMEOUT_S = 2.0
RETRY_S = 0.1  # an unanswered request is sent again this often
LOCKSTEP_TIMEOUT_S = 2.0  # at least; twice the device's lockstep watchdog where longer
FOREIGN_LIVE_S = 0.3  # another service's frame this recent: that service is running
OPEN_HEARTBEATS = 3  # heard before the run goes on: a second device would show meanwhile
COMMANDS_KEPT = 64  # commands remembered, to hold a status's applied volts against
CMD_CODEC = P.CODECS[P.CMD]

Status = dict[str, Any]


def arrival(msg: can.Message, drained: float) -> float:
    """When `msg` arrived, on the monotonic clock, from its receive timestamp
    (`bus.received_ago`). Not when its drain began (`drained`): a stall of this process inside
    the drain (this VM's last 10 ms and more) would date a frame that arrived meanwhile
    before its arrival, and the clock map, which keeps the smallest transit, would then
    age every later sample by the stall for a minute. Without a usable timestamp:
    `drained`."""
    ago = received_ago(msg)
    return drained if ago is None else time.monotonic() - ago


class CanBackend(Backend):
    def __init__(
        self,
        bus_spec: str,
        rig: RigIO,
        *,
        period: float,
        lockstep: bool,
        heartbeat_timeout_s: float,
        silence_s: float,
        frames_while_waiting: bool = True,
    ):
        self.spec, self.rig, self.period, self.lockstep = bus_spec, rig, period, lockstep
        self.heartbeat_timeout_s, self.silence_s = heartbeat_timeout_s, silence_s
        self.frames_while_waiting = frames_while_waiting
        self.max_lag = max(10, round(0.1 / period))  # frames in flight, generously
        self.bus: can.BusABC | None = None
        self._pending: Pending | None = None
        self.session = 0  # this run's session id (offered, then held)
        self._held = False  # the device took the session
        self._seq = 0
        self._enc: tuple[int, int, int] | None = None  # counts, counts, counter
        # the newest sample's angles and index latches, made as it is taken (in the wait)
        self._angles = (0.0, 0.0)
        self._index: tuple[IndexLatch | None, IndexLatch | None] = (None, None)
        self._enc_t = 0.0  # host time the newest sample was taken (lockstep: arrived)
        self._clock = ClockMap()
        self._device_us = Unwrap(P.COUNTER_MODULO)
        self._consumed = -1
        self._status: Status = {}
        self._status_t = -float("inf")
        self._status_serial = 0
        self._report = BackendStatus()
        self._commanded: list[tuple[int, tuple[float, float]] | None] = [None] * COMMANDS_KEPT
        self._heartbeat_t = -float("inf")
        self._heartbeats = 0
        self._device_id: int | None = None
        self._foreign: tuple[int, float] | None = None  # another service's session, when
        self._problem: str | None = None  # a session or bus fault seen while draining
        self._armed = False
        self.rejected_frames = 0

    @classmethod
    def from_config(cls, cfg: Config, channel: str | None, *, lockstep: bool) -> CanBackend:
        """The backend for a run of `cfg` (its period, rig and service limits) on the
        bus `channel` (--bus)."""
        if not channel:
            raise BackendRefused("the can backend needs a bus: --bus vcan0, udp_multicast, ...")
        return cls(
            channel, cfg.rig.io(), period=cfg.run.period_s, lockstep=lockstep,
            heartbeat_timeout_s=cfg.service.heartbeat_timeout_s,
            silence_s=cfg.service.device_silence_s,
            frames_while_waiting=cfg.service.frames_while_waiting,
        )  # fmt: skip

    # -- frames ----------------------------------------------------------------------
    def _take(self, msg: can.Message, now: float) -> can.Message | None:
        """Take a frame that arrived by `now`; an encoder frame is returned instead, for
        `_drain` to keep the newest of them (the older ones are no news)."""
        fid = msg.arbitration_id
        if fid == P.ENC and not msg.is_error_frame:
            return msg
        if not msg.is_error_frame and fid in P.SERVICE_TX:
            try:  # our own frames come back on udp_multicast: they carry our session
                session = P.unpack(msg, P.SERVICE_TX).session
            except P.FrameError:
                return None
            if session != self.session:  # another service's
                self._foreign = (session, now)
            return None
        try:
            v = P.decode(msg, P.DEVICE_TX)
        except P.FrameError:
            self.rejected_frames += 1
            return None
        self._check_device(int(v["device_id"]))
        if fid == P.STATUS:
            self._status, self._status_t = v, now
            self._status_serial += 1
            self._report = self._report_of(v)
            if self._armed:
                self._check_session(v)
        else:
            self._heartbeat_t = now
            self._heartbeats += 1
        return None

    def _take_encoder(self, frames: list[can.Message], now: float) -> None:
        """Of the encoder frames drained at `now`, the newest by its sample counter
        becomes the sample (a duplicate or an older one than the sample held is no
        news); malformed ones are rejected and counted."""
        best = None
        counter = self._enc[2] if self._enc is not None else None
        for msg in frames:
            try:
                v = P.unpack(msg, P.DEVICE_TX)
            except P.FrameError:
                self.rejected_frames += 1
                continue
            c = v.sample_counter
            if counter is None or (c != counter and P.seq_reached(c, counter, P.COUNTER_MODULO)):
                best, counter, newest = v, c, msg
        if best is None:
            return
        self._enc = (best.pitch_counts, best.yaw_counts, best.sample_counter)
        self._angles = self.rig.angles(best.pitch_counts, best.yaw_counts)
        self._index = self.rig.index_latches(
            (best.pitch_index_events, best.yaw_index_events),
            (best.pitch_index_counts, best.yaw_index_counts),
        )
        # the newest frame's (arrival - rig time) is the smallest of the batch: the
        # others add nothing to the clock map's minimum
        taken = self._clock.host_time(
            self._device_us(best.device_time_us) * 1e-6, arrival(newest, now)
        )
        self._enc_t = now if self.lockstep else taken

    def _check_device(self, device_id: int) -> None:
        if self._device_id is None:
            self._device_id = device_id
        elif device_id != self._device_id and self._problem is None:
            self._problem = (
                f"two devices answer on bus '{self.spec}' (ids {self._device_id} and "
                f"{device_id}): stop the one that should not be there"
            )

    def _check_session(self, st: Status) -> None:
        if self._problem is not None:
            return
        if int(st["session"]) != self.session:
            self._problem = (
                f"the device no longer serves this session (0x{self.session:04x}; it serves "
                f"0x{int(st['session']):04x})"
            )
        elif (lag := P.seq_lag(self._seq, int(st["last_seq"]))) > (limit := self._lag_limit(st)):
            ms = self.period * 1e3
            self._problem = (
                f"the device is not taking this session's frames (last accepted seq "
                f"{int(st['last_seq'])}, {lag} behind: {lag * ms:.0f} ms of frames, limit "
                f"{limit * ms:.0f} ms)"
            )

    def _lag_limit(self, st: Status) -> int:
        """Frames the device's last accepted seq may trail what was sent: 100 ms of them,
        or its watchdog's worth when that is longer (a device set to ride out stalls
        gets as long here; one that took nothing for that long has tripped anyway)."""
        return max(self.max_lag, math.ceil(int(st["watchdog_ms"]) * 1e-3 / self.period))

    def _drain(self, wait: float = 0.0) -> None:
        """Every frame waiting (after up to `wait` s for the first): the encoder's
        newest is decoded in full, each other frame as it comes."""
        assert self.bus is not None and self._pending is not None
        frames: Iterable[can.Message] = self._pending()
        if wait > 0.0:
            first = self.bus.recv(timeout=wait)
            if first is None:
                return
            frames = itertools.chain((first,), frames)
        now = 0.0
        encoder: list[can.Message] = []
        for msg in frames:
            now = now or time.monotonic()  # when the first of them was taken
            if (enc := self._take(msg, now)) is not None:
                encoder.append(enc)
        if encoder:
            self._take_encoder(encoder, now)

    def _check_alive(self) -> None:
        """BackendError for a problem seen on the bus or a device gone silent."""
        if self._problem is not None:
            raise BackendError(self._problem)
        now = time.monotonic()
        # the heartbeat runs on the host clock; status too, but in lockstep it follows
        # device time, which a slow run stretches
        heard = self._heartbeat_t if self.lockstep else min(self._heartbeat_t, self._status_t)
        silent = now - heard
        if silent > self.silence_s:
            raise BackendError(
                f"the device stopped answering on bus '{self.spec}' (no heartbeat or status "
                f"for {silent * 1e3:.0f} ms)"
            )

    def _wait_for(self, pred: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not pred():
            if self._problem is not None:
                raise BackendError(self._problem)
            left = deadline - time.monotonic()
            if left <= 0:
                raise BackendError(f"{what} on bus '{self.spec}' within {timeout:g} s")
            self._drain(min(left, 0.05))

    def _next_seq(self) -> int:
        """The next sequence number of this session (one counter for HELI_CMD and
        HELI_CTRL)."""
        self._seq = (self._seq + 1) % P.SEQ_MODULO
        return self._seq

    def _request(self, req: P.Request) -> int:
        assert self.bus is not None
        seq = self._next_seq()
        self.bus.send(P.encode(P.CTRL, {"request": int(req), "seq": seq, "session": self.session}))
        return seq

    def _exchange(
        self,
        req: P.Request,
        answered: Callable[[Status, int], bool],
        timeout: float,
        what: str,
        *,
        feed: bool = False,
        heed_problems: bool = True,
    ) -> Status:
        """Send `req` (again every RETRY_S) until a status answers it; with `feed`, also
        0 V once per control period, as the device's watchdog needs after ENABLE. A
        problem seen on the bus meanwhile ends the wait, unless `heed_problems` is off
        (making the rig safe goes on whatever else is wrong)."""
        now = time.monotonic()
        deadline, retry, next_cmd = now + timeout, now + RETRY_S, now
        first = self._request(req)
        while not (self._status and answered(self._status, first)):
            if heed_problems and self._problem is not None:
                raise BackendError(self._problem)
            now = time.monotonic()
            if now >= deadline:
                raise BackendError(f"{what} on bus '{self.spec}' within {timeout:g} s")
            if feed and now >= next_cmd:
                self.write((0.0, 0.0))
                next_cmd = max(next_cmd + self.period, now)
            if now >= retry:
                self._request(req)
                retry += RETRY_S
            wake = min(deadline, retry, next_cmd if feed else deadline)
            self._drain(max(0.0, wake - time.monotonic()))
        return self._status

    def _mine(self, st: Status, seq: int) -> bool:
        """A status of this session that has seen the frame numbered `seq`."""
        return int(st["session"]) == self.session and P.seq_reached(int(st["last_seq"]), seq)

    # -- Backend ------------------------------------------------------------------------
    def open(self) -> None:
        try:
            self.bus = open_bus(self.spec, P.DEVICE_TX | P.SERVICE_TX)
            self._pending = Pending(self.bus)
        except BusError as exc:  # a --bus that names no usable bus: the user's to fix
            raise BackendRefused(str(exc)) from None
        self._wait_for(
            lambda: self._heartbeats >= OPEN_HEARTBEATS and bool(self._status),
            self.heartbeat_timeout_s,
            "no heartbeat from the device (is heli-devsim or the rig running?)",
        )
        self._check_timing(self._status)
        self.watchdog_s = int(self._status["watchdog_ms"]) * 1e-3  # on the host clock in lockstep
        if not self.lockstep:  # the device streams its samples at its encoder rate
            self.sample_interval_s = 1.0 / int(self._status["encoder_rate_hz"])

    def _check_timing(self, st: Status) -> None:
        """BackendRefused when the device's mode, period or rates do not fit this run."""
        period_ms = self.period * 1e3
        if bool(st["lockstep"]) != self.lockstep:
            raise BackendRefused(
                f"the device on bus '{self.spec}' runs in "
                + ("lockstep: add --lockstep" if st["lockstep"] else "real time: drop --lockstep")
            )
        if self.lockstep and int(st["period_us"]) != round(self.period * 1e6):
            raise BackendRefused(
                f"the lockstep device steps {int(st['period_us']) / 1e3:g} ms per command but "
                f"this run's period is {period_ms:g} ms: give heli-devsim and heli-hil the "
                "same --period"
            )
        if not self.lockstep:
            if int(st["encoder_rate_hz"]) * self.period < 1.0:
                raise BackendRefused(
                    f"the device samples its encoders at {int(st['encoder_rate_hz'])} Hz, "
                    f"slower than this run's {1 / self.period:g} Hz loop"
                )
            if int(st["watchdog_ms"]) < WATCHDOG_PERIODS * period_ms:
                raise BackendRefused(
                    f"the device's watchdog ({int(st['watchdog_ms'])} ms) is shorter than "
                    f"{WATCHDOG_PERIODS} periods of this run ({period_ms:g} ms)"
                )

    def arm(self, clear_watchdog: bool) -> list[str]:
        notes: list[str] = []
        self._open_session()
        if self._status["watchdog_expired"]:
            if not clear_watchdog:
                raise BackendError(
                    "the device's watchdog is latched (it expired in an earlier run: a "
                    "service that died or stalled, or a remote E-stop); find out why, then "
                    "run with --clear-watchdog"
                )
            self._exchange(
                P.Request.CLEAR,
                lambda st, seq: self._mine(st, seq) and not st["watchdog_expired"],
                ARM_TIMEOUT_S, "the device did not confirm CLEAR",
            )  # fmt: skip
            notes.append("cleared the device's latched watchdog (--clear-watchdog)")
        self._armed = True  # from here every status is checked against the session
        self._exchange(
            P.Request.ENABLE,
            lambda st, seq: (
                self._mine(st, seq) and bool(st["enabled"]) and not st["watchdog_expired"]
            ),
            ARM_TIMEOUT_S, "the device did not confirm ENABLE",
            feed=not self.lockstep,  # in lockstep a command would step the plant
        )  # fmt: skip
        if self.lockstep:  # the device answers ENABLE with its first sample
            self._wait_for(lambda: self._enc is not None, ARM_TIMEOUT_S, "no first sample")
        return notes

    def _open_session(self) -> None:
        """OPEN until the device takes this run's session; BackendRefused when another
        live service holds it."""
        shown = {int(self._status.get("session", 0)), int(self._status.get("open_request", 0))}
        sid = secrets.randbelow(65535) + 1
        while sid in shown:  # never the id a status already shows
            sid = secrets.randbelow(65535) + 1
        self.session = sid

        def answered(st: Status, _seq: int) -> bool:
            if int(st["open_request"]) != sid:
                return False
            if int(st["session"]) == sid:
                return True
            f = self._foreign
            live = f is not None and time.monotonic() - f[1] < FOREIGN_LIVE_S
            if f is not None and live and f[0] == int(st["session"]):
                raise BackendRefused(  # nothing of this run was armed: a refusal
                    f"the device on bus '{self.spec}' is in use by another service "
                    f"(session 0x{f[0]:04x}); stop it first"
                )
            return False  # a silent holder: its lease runs out, OPEN again

        self._exchange(
            P.Request.OPEN, answered, OPEN_TIMEOUT_S,
            "the device did not accept a session (held by a silent service?)",
        )  # fmt: skip
        self._held = True

    def read_sample(self) -> Sample:
        if self.lockstep:
            self._wait_for(
                lambda: self._enc is not None and self._enc[2] != self._consumed,
                max(LOCKSTEP_TIMEOUT_S, 2e-3 * int(self._status.get("watchdog_ms", 0))),
                "no lockstep sample",
            )  # fmt: skip
        else:
            self._drain()
        self._check_alive()
        if self._enc is None:
            raise BackendError(f"no encoder sample yet on bus '{self.spec}'")
        counter = self._consumed = self._enc[2]
        age = max(0.0, time.monotonic() - self._enc_t)
        return Sample(self._angles, counter, age, self._index)

    def idle_until(self, t: float) -> None:
        """Sleep until `t`, taking the frames that came meanwhile once on the way, a tenth
        of a period before `t`: the several encoder frames of a cycle are then no work
        left for the deadline (only the newest matters there, and the few that came
        last), for one more wake-up a cycle rather than one per frame."""
        if self.frames_while_waiting:
            idle_until(t - 0.1 * self.period)
            self._drain()
        idle_until(t)

    def poll(self) -> None:
        if self.frames_while_waiting:
            self._drain()

    def _command(self, motor_volts: tuple[float, float], seq: int) -> can.Message:
        """The HELI_CMD frame for motor volts, as sequence number `seq`."""
        bp, by = self.rig.board_volts(motor_volts)
        data = CMD_CODEC.encode(
            pitch_board_v=round(bp, 3), yaw_board_v=round(by, 3), seq=seq, session=self.session
        )
        return P.message(P.CMD, data)

    def warm(self) -> None:
        """A command frame (0 V: the volts change nothing of the work) made and, on
        udp_multicast, packed as the bus's send packs it, and thrown away (outside a
        session there is none to make)."""
        if self.bus is not None and self.session:
            rehearse_send(self.bus, self._command((0.0, 0.0), self._seq))

    def write(self, motor_volts: tuple[float, float]) -> None:
        assert self.bus is not None
        seq = self._next_seq()
        self.bus.send(self._command(motor_volts, seq))
        self._commanded[seq % COMMANDS_KEPT] = (seq, motor_volts)

    def latch(self) -> list[str]:
        """TRIP: the device latches its watchdog's expiration state (docs/protocol.md)."""
        if self.bus is None or not self._held:
            return ["the device never served this run: nothing to latch"]
        self._exchange(
            P.Request.TRIP, lambda st, seq: self._mine(st, seq) and bool(st["watchdog_expired"]),
            ARM_TIMEOUT_S, "the device did not confirm TRIP", heed_problems=False,
        )  # fmt: skip
        return ["the device latched the stop: the next run needs --clear-watchdog"]

    def disarm(self) -> None:
        if self.bus is None or not self._held:
            return  # the device never served this run: nothing of it to make safe
        self._armed = False  # whatever went wrong, still make the device safe
        if self._status.get("enabled") and not self._status.get("watchdog_expired"):
            self.write((0.0, 0.0))
        try:
            self._exchange(
                P.Request.DISABLE,
                lambda st, seq: self._mine(st, seq) and not st["enabled"],
                ARM_TIMEOUT_S, "the device did not confirm disabled",
                heed_problems=False,
            )  # fmt: skip
            self._confirm_zero_volts()
        finally:
            self._close_session()

    def _confirm_zero_volts(self) -> None:
        """After a confirmed DISABLE, the applied volts the device reports must fall to
        0 V (the next status frames, 10 a second and on every change); RigStillDriven
        with the figures when they do not."""
        deadline = time.monotonic() + ARM_TIMEOUT_S
        while driven(self._report.motor_volts):
            left = deadline - time.monotonic()
            if left <= 0:
                raise RigStillDriven(f"the device on bus '{self.spec}'", self._report.motor_volts)
            self._drain(min(left, 0.05))

    def _close_session(self) -> None:
        """CLOSE, so that the next run need not wait out the lease (best effort: the
        device drops a silent session after its lease anyway)."""
        with contextlib.suppress(BackendError):
            self._exchange(
                P.Request.CLOSE, lambda st, _seq: int(st["session"]) != self.session,
                4 * RETRY_S, "no answer to CLOSE", heed_problems=False,
            )  # fmt: skip
        self._held = False

    def _report_of(self, s: Status) -> BackendStatus:
        """The rig's report for a status frame, built once when it arrives (not per cycle),
        with the command whose `seq` it has seen."""
        last = int(s["last_seq"])
        sent = self._commanded[last % COMMANDS_KEPT]
        return BackendStatus(
            serial=self._status_serial,
            commanded_volts=sent[1] if sent is not None and sent[0] == last else None,
            enabled=bool(s["enabled"]),
            watchdog_expired=bool(s["watchdog_expired"]),
            saturated=(bool(s["pitch_saturated"]), bool(s["yaw_saturated"])),
            motor_volts=(float(s["pitch_motor_v"]), float(s["yaw_motor_v"])),
            rejected=int(s["rejected_count"]),
            dropped=int(s["dropped_count"]),
        )

    def status(self) -> BackendStatus:
        self._report.heartbeat_age_s = time.monotonic() - self._heartbeat_t
        return self._report

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
