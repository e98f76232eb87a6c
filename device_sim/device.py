"""The rig as the bus sees it: Quanser amplifiers (gain, saturation, watchdog) and
encoders (counts, sign) on top of the plant, driven by frames and a clock.

No I/O and no clock of its own: the runner (device_sim.runner) feeds it frames with
their arrival time (and the host time, for the session lease and the lockstep watchdog)
and asks for samples at the device's sample times, in real time or in lockstep. Physics
integrates over the time each command was actually held.

Sessions (docs/protocol.md): one service at a time holds the device. OPEN takes an idle
device (or one whose session has been silent past the lease) and restarts the sequence
window; every other frame must carry the session's id and a sequence number that moves
forward. A latched watchdog survives sessions: only CLEAR, inside a session, releases it.
"""

from __future__ import annotations

import math
import secrets
from collections import deque
from typing import Any

import can

from heli_hil import protocol as P
from heli_hil.bus import is_own_echo
from heli_hil.config import Config
from heli_hil.device_sim.hardware import Hardware

U32 = 1 << 32
ENC_CODEC = P.CODECS[P.ENC]  # the sample frame, a thousand times a second
COMMAND_LOG = 4096  # (seq, device time, host time) of the latest accepted commands


class Device:
    """State machine of the amplifier board plus the simulated helicopter."""

    def __init__(self, cfg: Config, *, scenario: str | None = None, seed: int | None = None):
        d = cfg.device
        self.hw = Hardware(cfg, scenario=scenario, seed=seed)
        self.plant, self.faults, self.rig = self.hw.plant, self.hw.faults, self.hw.rig
        self.period = cfg.run.period_s
        self.encoder_rate_hz = d.encoder_rate_hz
        self._timeouts = (d.watchdog_timeout_s, d.lockstep_watchdog_s)
        self.lease = d.session_lease_s
        self.device_id = d.device_id or secrets.randbelow(65535) + 1
        self.lockstep = False  # set by the lockstep runner, reported in status
        self.session = 0  # the session served (0: none)
        self.open_request = 0  # id of the last OPEN processed, accepted or not
        self.status_due = False  # a session request waits for its status answer
        self._session_seen = -math.inf  # host time of the session's last valid frame
        self.enabled = False
        self.expired = False
        self.board = (0.0, 0.0)  # last accepted board command
        self.motor = (0.0, 0.0)  # what the amplifiers drive (saturated)
        self.saturated = (False, False)
        self.rx_count = self.rejected_count = self.dropped_count = 0
        self.seq = P.SeqTracker()
        self.last_command_t: float | None = None
        self.trip_latency_s: float | None = None
        self.sample_counter = 0
        self.command_log: deque[tuple[int, float, float]] = deque(maxlen=COMMAND_LOG)
        self.expired_at: float | None = None  # device time the outputs latched at 0 V

    # -- physics -------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Device time the physics has reached."""
        return self.hw.t

    @property
    def flying(self) -> bool:
        """The amplifiers are enabled and the watchdog has not latched them at 0 V."""
        return self.enabled and not self.expired

    def _driven(self) -> tuple[float, float]:
        return self.motor if self.flying else (0.0, 0.0)

    def applied(self, now: float) -> tuple[float, float]:
        """Motor volts reaching the motors: 0 V unless enabled and not expired."""
        return self.hw.applied(self._driven(), now)

    def advance(self, now: float) -> None:
        """Integrate the plant from the last instant to `now` with the held output."""
        self.hw.advance(now, self._driven(), self.flying)

    # -- frames in -------------------------------------------------------------------
    @property
    def timeout(self) -> float:
        """The watchdog timeout in force: on the device clock in real time, on the host
        clock in lockstep (where device time stands still between commands)."""
        return self._timeouts[self.lockstep]

    def handle(self, msg: can.Message, now: float, host: float) -> bool:
        """Take a frame that arrived at device time `now` (host time `host`). True when
        it was a valid amplifier command (the lockstep runner then steps the physics).
        Its own frames (the udp_multicast echo) are ignored; anything else invalid is
        rejected and counted."""
        if is_own_echo(msg, P.DEVICE_TX):
            return False
        try:
            values = P.unpack(msg, P.SERVICE_TX)
        except P.FrameError:
            self.rejected_count += 1
            return False
        if msg.arbitration_id == P.CMD:
            return self._command(values, now, host)
        self._control(values, now, host)
        return False

    def _in_session(self, v: Any, host: float) -> bool:
        """A frame of the session served, with a sequence number that moves forward."""
        if self.session == 0 or v.session != self.session:
            return False
        if not self.seq.accept(v.seq):
            return False
        self._session_seen = host
        return True

    def _open(self, v: Any, host: float) -> None:
        """OPEN: take the device unless another live session holds it."""
        sid = v.session
        self.open_request, self.status_due = sid, True
        held = self.session
        if held not in (0, sid) and host - self._session_seen < self.lease:
            self.rejected_count += 1  # busy: the holder was heard from within the lease
            return
        self.rx_count += 1
        self.session = sid
        self.seq.restart(v.seq)
        self._session_seen = host
        if held != sid:  # a new session starts disabled (a latched watchdog stays latched)
            self.enabled = False
            self.board = self.motor = (0.0, 0.0)

    def _command(self, v: Any, now: float, host: float) -> bool:
        if not self._in_session(v, host) or not self.enabled or self.expired:
            self.rejected_count += 1  # Quanser: I/O refused while expired, until clear
            return False
        self.rx_count += 1
        self.applied(now)  # an amplifier fault that struck before `now` holds the old output
        self.board = (v.pitch_board_v, v.yaw_board_v)
        self.motor = self.hw.motor_volts(self.board)
        self.saturated = self.rig.saturated(self.board)
        self.last_command_t = host if self.lockstep else now
        self.command_log.append((v.seq, now, host))
        return True

    def _control(self, v: Any, now: float, host: float) -> None:
        req = v.request
        if req == P.Request.OPEN:
            self._open(v, host)
            return
        if not self._in_session(v, host):
            self.rejected_count += 1
            return
        self.rx_count += 1
        if req == P.Request.CLOSE:
            self.session, self.status_due = 0, True
            self.enabled = False
            self.board = self.motor = (0.0, 0.0)
        elif req == P.Request.CLEAR:  # release the latch; motion needs a fresh ENABLE
            self.expired = False
            self.enabled = False
            self.board = self.motor = (0.0, 0.0)
            self.trip_latency_s = self.expired_at = None
        elif req == P.Request.TRIP:  # a remote E-stop: the watchdog's latch, at once
            self._expire(now)
        elif req == P.Request.ENABLE and not self.expired:
            self.enabled = True
            self.last_command_t = host if self.lockstep else now  # the watchdog runs from here
        elif req == P.Request.DISABLE:
            self.enabled = False
            self.board = self.motor = (0.0, 0.0)
        elif req == P.Request.ZERO_ENCODERS:
            self.hw.zero_encoders()

    # -- watchdog ----------------------------------------------------------------------
    def watchdog_deadline(self) -> float | None:
        """When the watchdog expires if no valid command arrives before (on the
        watchdog's clock: device time in real time, host time in lockstep)."""
        if not self.enabled or self.expired or self.last_command_t is None:
            return None
        return self.last_command_t + self.timeout

    def check_watchdog(self, now: float, clock: float | None = None) -> bool:
        """Expire if the deadline has passed on the watchdog's clock (`clock`, default
        `now`); the physics runs to device time `now`. True when the state changed."""
        clock = now if clock is None else clock
        deadline = self.watchdog_deadline()
        if deadline is None or clock < deadline:
            return False
        self._expire(now)
        self.trip_latency_s = clock - (self.last_command_t or clock)
        return True

    def _expire(self, now: float) -> None:
        """The expiration state: 0 V, latched across sessions until CLEAR."""
        self.advance(now)
        self.expired = True
        self.board = self.motor = (0.0, 0.0)
        self.expired_at = now

    # -- frames out ----------------------------------------------------------------------
    def sample(self, now: float) -> can.Message:
        """Advance to `now` and return the encoder frame for that instant."""
        self.advance(now)
        pc, yc = self.hw.counts(now)
        self.sample_counter = (self.sample_counter + 1) % U32
        events, latched = self.hw.index.wire()
        data = ENC_CODEC.encode(
            pitch_counts=_i32(pc), yaw_counts=_i32(yc), sample_counter=self.sample_counter,
            device_time_us=round(now * 1e6) % U32,
            pitch_index_counts=latched[0], yaw_index_counts=latched[1],
            pitch_index_events=events[0], yaw_index_events=events[1],
        )  # fmt: skip
        return P.message(P.ENC, data)

    def status(self, now: float) -> can.Message:
        """The status frame."""
        applied = self.applied(now)
        return P.encode(
            P.STATUS,
            {
                "enabled": int(self.enabled),
                "watchdog_expired": int(self.expired),
                "pitch_saturated": int(self.saturated[0]),
                "yaw_saturated": int(self.saturated[1]),
                "lockstep": int(self.lockstep),
                "fault_bits": int(self.faults.any_live(now)),
                "rx_count": self.rx_count % 65536,
                "rejected_count": self.rejected_count % 65536,
                "dropped_count": self.dropped_count % 65536,
                "last_seq": self.seq.last or 0,
                "pitch_motor_v": round(applied[0], 2),
                "yaw_motor_v": round(applied[1], 2),
                "session": self.session,
                "open_request": self.open_request,
                "device_id": self.device_id,
                "period_us": round(self.period * 1e6),
                "encoder_rate_hz": round(self.encoder_rate_hz),
                "watchdog_ms": max(1, round(self.timeout * 1e3)),
            },
        )

    def status_key(self, now: float) -> tuple[Any, ...]:
        """What a change of is sent at once (flags, faults, session)."""
        return (
            self.enabled, self.expired, self.saturated, self.faults.any_live(now),
            self.session, self.open_request,
        )  # fmt: skip

    def heartbeat(self, now: float, counter: int) -> can.Message:
        return P.encode(
            P.HEARTBEAT,
            {"uptime_ms": int(now * 1e3) % U32, "counter": counter % 256,
             "device_id": self.device_id},
        )  # fmt: skip

    def summary(self, now: float) -> dict[str, Any]:
        """Everything a test or a user may ask the running device (control socket)."""
        th, ps, dth, dps = self.plant.state
        return {
            "time_s": now,
            "state_rad": [th, ps, dth, dps],
            "enabled": self.enabled,
            "watchdog_expired": self.expired,
            "trip_latency_s": self.trip_latency_s,
            "expired_at_s": self.expired_at,
            "board_v": list(self.board),
            "motor_v": list(self.applied(now)),
            "saturated": list(self.saturated),
            "rx_count": self.rx_count,
            "rejected_count": self.rejected_count,
            "dropped_count": self.dropped_count,
            "sample_counter": self.sample_counter,
            "faults": self.faults.describe(now),
            "session": self.session,
            "device_id": self.device_id,
            "lockstep": self.lockstep,
        }


def _i32(v: int) -> int:
    """Wrap to signed 32 bits, as a hardware counter does."""
    return (v + (1 << 31)) % U32 - (1 << 31)
