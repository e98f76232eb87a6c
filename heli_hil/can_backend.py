"""The Backend on the CAN device protocol (docs/protocol.md), over any python-can bus.

Frames are drained without blocking inside the loop's own thread (no receive thread to
compete for the GIL); in lockstep the sample answering the last command is waited for.
"""

from __future__ import annotations

import time

from heli_hil import protocol as P
from heli_hil.backend import Backend, BackendError, BackendStatus, Sample
from heli_hil.bus import BusError, is_own_echo, open_bus
from heli_hil.rig import RigIO

ARM_TIMEOUT_S = 2.0
ARM_FEED_S = 0.005  # 0 V commands while arming: well inside any watchdog timeout
LOCKSTEP_TIMEOUT_S = 2.0


class CanBackend(Backend):
    def __init__(self, bus_spec: str, rig: RigIO, *, lockstep: bool, heartbeat_timeout_s: float):
        self.spec, self.rig, self.lockstep = bus_spec, rig, lockstep
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.bus = None
        self._seq = 0
        self._enc: tuple[int, int, int] | None = None  # counts, counts, counter
        self._enc_t = 0.0
        self._consumed = -1
        self._status: dict[str, object] = {}
        self._heartbeat_t = -float("inf")
        self.rejected_frames = 0

    # -- frames ----------------------------------------------------------------------
    def _take(self, msg) -> None:
        if is_own_echo(msg, P.SERVICE_TX):
            return
        try:
            v = P.decode(msg, P.DEVICE_TX)
        except P.FrameError:
            self.rejected_frames += 1
            return
        now = time.monotonic()
        if msg.arbitration_id == P.ENC:
            self._enc = (int(v["pitch_counts"]), int(v["yaw_counts"]), int(v["sample_counter"]))
            self._enc_t = now
        elif msg.arbitration_id == P.STATUS:
            self._status = v
        else:
            self._heartbeat_t = now

    def _drain(self, wait: float = 0.0) -> None:
        msg = self.bus.recv(timeout=wait)
        while msg is not None:
            self._take(msg)
            msg = self.bus.recv(timeout=0.0)

    def _wait_for(self, pred, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not pred():
            left = deadline - time.monotonic()
            if left <= 0:
                raise BackendError(f"{what} on bus '{self.spec}' within {timeout:g} s")
            self._drain(min(left, 0.05))

    def _send(self, frame_id: int, signals: dict[str, object]) -> None:
        self._seq = (self._seq + 1) % 65536
        self.bus.send(P.encode(frame_id, {**signals, "seq": self._seq}))

    # -- Backend ------------------------------------------------------------------------
    def open(self) -> None:
        try:
            self.bus = open_bus(self.spec)
        except BusError as exc:
            raise BackendError(str(exc)) from None
        self._wait_for(
            lambda: self._heartbeat_t > 0, self.heartbeat_timeout_s,
            "no heartbeat from the device (is heli-devsim or the rig running?)",
        )  # fmt: skip

    def arm(self) -> None:
        self._send(P.CTRL, {"request": int(P.Request.CLEAR)})
        self._send(P.CTRL, {"request": int(P.Request.ENABLE)})
        enabled = lambda: bool(self._status.get("enabled"))  # noqa: E731
        if self.lockstep:  # a command would step the plant: just wait
            self._wait_for(enabled, ARM_TIMEOUT_S, "device not enabled")
            self._wait_for(lambda: self._enc is not None, ARM_TIMEOUT_S, "no first sample")
            return
        # the watchdog runs from ENABLE: feed it 0 V until the device confirms, so a slow
        # status path cannot starve it
        deadline = time.monotonic() + ARM_TIMEOUT_S
        while not enabled():
            if time.monotonic() > deadline:
                raise BackendError(
                    f"device not enabled on bus '{self.spec}' within {ARM_TIMEOUT_S:g} s"
                )
            self.write((0.0, 0.0))
            self._drain(ARM_FEED_S)

    def read_sample(self) -> Sample:
        if self.lockstep:
            self._wait_for(
                lambda: self._enc is not None and self._enc[2] != self._consumed,
                LOCKSTEP_TIMEOUT_S, "no lockstep sample",
            )  # fmt: skip
        else:
            self._drain()
        if self._enc is None:
            raise BackendError(f"no encoder sample yet on bus '{self.spec}'")
        pc, yc, counter = self._enc
        self._consumed = counter
        return Sample(self.rig.angles(pc, yc), counter, time.monotonic() - self._enc_t)

    def write(self, motor_volts: tuple[float, float]) -> None:
        bp, by = self.rig.board_volts(motor_volts)
        self._send(P.CMD, {"pitch_board_v": round(bp, 3), "yaw_board_v": round(by, 3)})

    def disarm(self) -> None:
        if self.bus is None:
            return
        self._send(P.CMD, {"pitch_board_v": 0.0, "yaw_board_v": 0.0})
        self._send(P.CTRL, {"request": int(P.Request.DISABLE)})
        self._wait_for(
            lambda: not self._status.get("enabled", True), ARM_TIMEOUT_S,
            "the device did not confirm 0 V and disabled",
        )  # fmt: skip

    def status(self) -> BackendStatus:
        s = self._status
        return BackendStatus(
            enabled=bool(s.get("enabled")),
            watchdog_expired=bool(s.get("watchdog_expired")),
            saturated=(bool(s.get("pitch_saturated")), bool(s.get("yaw_saturated"))),
            motor_volts=(float(s.get("pitch_motor_v", 0.0)), float(s.get("yaw_motor_v", 0.0))),
            rejected=int(s.get("rejected_count", 0)),
            dropped=int(s.get("dropped_count", 0)),
            heartbeat_age_s=time.monotonic() - self._heartbeat_t,
        )

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
