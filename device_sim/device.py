"""The rig as the bus sees it: Quanser amplifiers (gain, saturation, watchdog) and
encoders (counts, sign) on top of the plant, driven by frames and a clock.

No I/O and no clock of its own: the runner (device_sim.runner) feeds it frames with
their arrival time and asks for samples at the device's sample times, in real time or
in lockstep. Physics integrates over the time each command was actually held.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from typing import Any

import can

from device_sim.faults import FaultSet
from device_sim.plant import Plant
from device_sim.scenario import RandomStreams, Uncertainty
from heli_hil import protocol as P
from heli_hil.bus import is_own_echo
from heli_hil.config import Config

HISTORY_S = 2.0  # true counts kept for the 'delayed' encoder fault
U32 = 1 << 32
COMMAND_LOG = 4096  # (seq, device time) of the latest accepted commands, for latency reports


class Device:
    """State machine of the amplifier board plus the simulated helicopter."""

    def __init__(self, cfg: Config, *, scenario: str | None = None, seed: int | None = None):
        d = cfg.device
        scen = cfg.scenario(scenario or d.scenario)
        seed = cfg.run.seed if seed is None else seed
        self.plant = Plant.from_config(cfg, scen)
        self.streams = RandomStreams(Uncertainty.from_config(scen), seed)
        self.rig = cfg.rig.io()
        self.period = cfg.run.period_s
        self.max_substep = d.max_substep_s
        self.timeout = d.watchdog_timeout_s
        self.faults = FaultSet(seed)
        self.lockstep = False  # set by the lockstep runner, reported in status
        self.t = 0.0  # device time the physics has reached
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
        self.zero = (0, 0)
        self._dist = (0.0, 0.0)
        self._next_dist_t = 0.0
        self._history: deque[tuple[float, int, int]] = deque()
        self.command_log: deque[tuple[int, float]] = deque(maxlen=COMMAND_LOG)  # (seq, time)

    # -- physics -------------------------------------------------------------------
    def applied(self, now: float) -> tuple[float, float]:
        """Motor volts reaching the motors: 0 V unless enabled and not expired."""
        if not self.enabled or self.expired:
            return (0.0, 0.0)
        f = self.faults
        return (f.amplifier("pitch", self.motor[0], now), f.amplifier("yaw", self.motor[1], now))

    def advance(self, now: float) -> None:
        """Integrate the plant from the last instant to `now` with the held output."""
        span = now - self.t
        if span <= 0.0:
            return
        steps = max(1, math.ceil(span / self.max_substep - 1e-9))
        self.plant.advance(self.applied(self.t), span, steps, self._dist)
        self.t = now

    # -- frames in -------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float) -> bool:
        """Take a frame that arrived at `now`. True when it was a valid amplifier
        command (the lockstep runner then steps the physics). Its own frames (the
        udp_multicast echo) are ignored; anything else invalid is rejected and counted."""
        if is_own_echo(msg, P.DEVICE_TX):
            return False
        try:
            values = P.decode(msg, P.SERVICE_TX)
        except P.FrameError:
            self.rejected_count += 1
            return False
        if msg.arbitration_id == P.CMD:
            return self._command(values, now)
        self._control(values, now)
        return False

    def _command(self, v: dict[str, Any], now: float) -> bool:
        if not self.enabled or self.expired or not self.seq.accept(int(v["seq"])):
            self.rejected_count += 1  # Quanser: I/O refused while expired, until clear
            return False
        self.rx_count += 1
        self.board = (float(v["pitch_board_v"]), float(v["yaw_board_v"]))
        self.motor = self.rig.motor_volts(self.board)
        amps = (self.rig.pitch_amp, self.rig.yaw_amp)
        self.saturated = tuple(  # type: ignore[assignment]
            abs(b * a.gain) > a.max_motor_volts for b, a in zip(self.board, amps, strict=True)
        )
        self.last_command_t = now
        self.command_log.append((int(v["seq"]), now))
        return True

    def _control(self, v: dict[str, Any], now: float) -> None:
        if not self.seq.accept(int(v["seq"])):
            self.rejected_count += 1
            return
        self.rx_count += 1
        req = int(v["request"])
        if req == P.Request.CLEAR:  # release the latch; motion needs a fresh ENABLE
            self.expired = False
            self.enabled = False
            self.board = self.motor = (0.0, 0.0)
            self.trip_latency_s = None
        elif req == P.Request.ENABLE and not self.expired:
            self.enabled = True
            self.last_command_t = now  # the watchdog runs from here
        elif req == P.Request.DISABLE:
            self.enabled = False
            self.board = self.motor = (0.0, 0.0)
        elif req == P.Request.ZERO_ENCODERS:
            th, ps = self.plant.state[0], self.plant.state[1]
            pc, yc = self.rig.counts(th, ps)
            self.zero = (pc, yc)

    # -- watchdog ----------------------------------------------------------------------
    def watchdog_deadline(self) -> float | None:
        """When the watchdog expires if no valid command arrives before."""
        if not self.enabled or self.expired or self.last_command_t is None:
            return None
        return self.last_command_t + self.timeout

    def check_watchdog(self, now: float) -> bool:
        """Expire if the deadline has passed; True when the state changed."""
        deadline = self.watchdog_deadline()
        if deadline is None or now < deadline:
            return False
        self.advance(now)
        self.expired = True
        self.board = self.motor = (0.0, 0.0)  # expiration state: 0 V, latched
        self.trip_latency_s = now - (self.last_command_t or now)
        return True

    # -- frames out ----------------------------------------------------------------------
    def sample(self, now: float) -> can.Message:
        """Advance to `now` and return the encoder frame for that instant."""
        self.advance(now)
        df1, df2, n1, n2 = self.streams.next()
        if now >= self._next_dist_t - 1e-12:  # Delta f is held for one control period
            self._dist = (df1, df2)
            self._next_dist_t += self.period
        th, ps = self.plant.state[0], self.plant.state[1]
        pc, yc = self.rig.counts(th + n1, ps + n2)
        pc, yc = pc - self.zero[0], yc - self.zero[1]
        self._remember(now, pc, yc)
        f = self.faults
        pc = f.encoder("pitch", pc, now, lambda t: self._recall(t)[0])
        yc = f.encoder("yaw", yc, now, lambda t: self._recall(t)[1])
        self.sample_counter = (self.sample_counter + 1) % U32
        return P.encode(
            P.ENC,
            {
                "pitch_counts": _i32(pc),
                "yaw_counts": _i32(yc),
                "sample_counter": self.sample_counter,
                "device_time_us": round(now * 1e6) % U32,
            },
        )

    def _remember(self, now: float, pc: int, yc: int) -> None:
        h = self._history
        h.append((now, pc, yc))
        while h and h[0][0] < now - HISTORY_S:
            h.popleft()

    def _recall(self, t: float) -> tuple[int, int]:
        h = self._history
        i = bisect.bisect_right([e[0] for e in h], t + 1e-9) - 1  # t lands on a sample
        e = h[max(i, 0)]
        return e[1], e[2]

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
                "fault_bits": int(bool(self.faults.describe(now))),
                "rx_count": self.rx_count % 65536,
                "rejected_count": self.rejected_count % 65536,
                "dropped_count": self.dropped_count % 65536,
                "last_seq": self.seq.last or 0,
                "pitch_motor_v": round(applied[0], 2),
                "yaw_motor_v": round(applied[1], 2),
            },
        )

    def heartbeat(self, now: float, counter: int) -> can.Message:
        return P.encode(P.HEARTBEAT, {"uptime_ms": int(now * 1e3) % U32, "counter": counter % 256})

    def summary(self, now: float) -> dict[str, Any]:
        """Everything a test or a user may ask the running device (control socket)."""
        th, ps, dth, dps = self.plant.state
        return {
            "time_s": now,
            "state_rad": [th, ps, dth, dps],
            "enabled": self.enabled,
            "watchdog_expired": self.expired,
            "trip_latency_s": self.trip_latency_s,
            "board_v": list(self.board),
            "motor_v": list(self.applied(now)),
            "saturated": list(self.saturated),
            "rx_count": self.rx_count,
            "rejected_count": self.rejected_count,
            "dropped_count": self.dropped_count,
            "sample_counter": self.sample_counter,
            "faults": self.faults.describe(now),
            "commands": [list(c) for c in self.command_log],
        }


def _i32(v: int) -> int:
    """Wrap to signed 32 bits, as a hardware counter does."""
    return (v + (1 << 31)) % U32 - (1 << 31)
