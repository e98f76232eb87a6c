"""The helicopter as any board sees it: amplifiers (gain, saturation, injected faults)
driving the plant of eqs. (1)-(2), and quadrature encoders (counts, sign, zero, sensor
noise, injected faults). Below every board: the CAN device (device_sim.device), the
fake Quanser board (device_sim.fake_quanser) and the in-process `sim` backend all wrap
one of these. No clock of its own: every call names the instant it happens at."""

from __future__ import annotations

import bisect
import math
from collections import deque
from typing import Any

import numpy as np

from heli_hil.config import Config
from heli_hil.device_sim.faults import FaultSet
from heli_hil.device_sim.plant import Plant
from heli_hil.device_sim.scenario import RandomStreams, Uncertainty
from heli_hil.rig import EncoderSpec, IndexLatch, RigIO

HISTORY_S = 2.0  # true counts kept for the 'delayed' encoder fault
PARKED = (0.0, 0.0)  # Delta f on an arm no loop flies: none


def read_encoders(
    rig: RigIO, plant: Plant, noise: tuple[Any, Any], offset: tuple[Any, Any] | None
) -> tuple[tuple[Any, Any], tuple[Any, Any]]:
    """(raw, read): where the shaft is, in counts (its index pulse is there), and what the
    counters read. Sensor noise acts before the counter, so the encoder resolves the
    noisy angle; a scenario's encoder `offset` (rad; None: none) is read off it. For a
    flight or, with arrays over the draws, a batch (the offline backend)."""
    th, ps = plant.state[0] + noise[0], plant.state[1] + noise[1]
    raw = rig.counts(th, ps)
    return raw, raw if offset is None else rig.counts(th + offset[0], ps + offset[1])


class BatchEncoders:
    """`read_encoders` and `RigIO.angles` for a batch, both encoders at once: the rig's
    two EncoderSpecs as one whose counts per revolution and sign are a column each, so
    each number gets the operations it gets alone, on (2, N) rows (theta, psi) over
    the draws (the offline backend: a few numpy calls a period, not two per axis)."""

    def __init__(self, rig: RigIO):
        def col(*v: float) -> np.ndarray:
            return np.array(v, dtype=float)[:, None]

        p, y = rig.pitch_encoder, rig.yaw_encoder
        self.spec = EncoderSpec(col(p.counts_per_rev, y.counts_per_rev), col(p.sign, y.sign))  # type: ignore[arg-type]
        self.rest = col(*rig.rest_pose)

    def read(self, pose: np.ndarray, noise: np.ndarray,
             offset: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """(raw, read) counts as `read_encoders` gives them, from the true `pose`, the
        sensor `noise` and the encoder `offset` ((2, N) rows; None: no offset)."""
        seen = pose + noise
        raw = self.spec.counts(seen - self.rest)
        return raw, raw if offset is None else self.spec.counts(seen + offset - self.rest)

    def angles(self, counts: np.ndarray) -> np.ndarray:
        """`RigIO.angles` of (2, N) rows of counts."""
        return self.rest + self.spec.angle(counts)  # type: ignore[arg-type]


class Hardware:
    """Board volts in (the amplifiers' inputs), encoder counts out."""

    def __init__(self, cfg: Config, *, scenario: str | None = None, seed: int | None = None):
        scen = cfg.scenario(scenario or cfg.device.scenario)
        seed = cfg.run.seed if seed is None else seed
        self.plant = Plant.from_config(cfg, scen)
        self.streams = RandomStreams(Uncertainty.from_config(scen), seed)
        self.rig = cfg.rig.io()
        self.period = cfg.run.period_s
        self.max_substep = cfg.device.max_substep_s
        self.faults = FaultSet(seed)
        self.t = 0.0  # the instant the physics has reached
        self.zero = (0, 0)  # raw counts where the counters read zero
        self._dist = (0.0, 0.0)
        self._next_dist_t = 0.0
        self._history: deque[tuple[float, int, int]] = deque()
        self.index = EncoderIndex(cfg)
        off = self.plant.unc.encoder_offset  # the scenario's: the counters read off it
        self._offset = None if off == (0.0, 0.0) else off

    def motor_volts(self, board: tuple[float, float]) -> tuple[float, float]:
        """What the amplifiers drive for board volts (gain, saturation)."""
        return self.rig.motor_volts(board)

    def applied(self, motor: tuple[float, float], now: float) -> tuple[float, float]:
        """Motor volts reaching the motors at `now`: after amplifier faults, within the
        amplifiers' rails (`motor` is within them already)."""
        f = self.faults
        if f.idle:
            return motor
        faulted = (f.amplifier("pitch", motor[0], now), f.amplifier("yaw", motor[1], now))
        return self.rig.clip(faulted)

    def advance(self, now: float, motor: tuple[float, float], flying: bool) -> None:
        """Integrate from the last instant to `now` with the amplifiers driving `motor`.
        Delta f acts only while `flying` (amplifiers enabled under a control loop): it is
        the flight's lumped disturbance (docs/design-choices.md, *Delta f acts only in
        flight*), so a parked arm stays where it came to rest."""
        span = now - self.t
        if span <= 0.0:
            return
        steps = max(1, math.ceil(span / self.max_substep - 1e-9))
        dist = self._dist if flying else PARKED
        self.plant.advance(self.applied(motor, self.t), span, steps, dist)
        self.t = now

    def zero_encoders(self) -> None:
        """The counters read zero from here (the board's set_encoder_counts / ZERO)."""
        self.zero = read_encoders(self.rig, self.plant, (0.0, 0.0), None)[0]

    def counts(self, now: float) -> tuple[int, int]:
        """What the counters read at `now` (the physics advanced to `now` first): the
        true counts plus sensor noise, with Delta f drawn for the next control period
        and encoder faults applied."""
        df1, df2, n1, n2 = self.streams.next()
        if now >= self._next_dist_t - 1e-12:  # Delta f is held for one control period
            self._dist = (df1, df2)
            self._next_dist_t += self.period
        raw, read = read_encoders(self.rig, self.plant, (n1, n2), self._offset)
        pc, yc = read[0] - self.zero[0], read[1] - self.zero[1]
        self._remember(now, pc, yc)
        f = self.faults
        if not f.idle:
            pc = f.encoder("pitch", pc, now, lambda t: self._recall(t)[0])
            yc = f.encoder("yaw", yc, now, lambda t: self._recall(t)[1])
        self.index.update(raw, (pc, yc))
        return pc, yc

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


class EncoderIndex:
    """Each encoder's index pulse: once a revolution, where the shaft passes
    `device.encoder_index_deg`, the counter's reading is latched (as a quadrature
    decoder's index latch does) and an event count moves on. A healthy counter latches
    the same count at every pass; one that drifted, slipped or froze does not."""

    def __init__(self, cfg: Config):
        self.rig = rig = cfg.rig.io()
        self.raw = rig.counts(*cfg.device.si("encoder_index_deg"))
        self.cpr = (rig.pitch_encoder.counts_per_rev, rig.yaw_encoder.counts_per_rev)
        self.events = [0, 0]  # 1-255 cycling; 0: no pulse yet
        self.latched = [0, 0]
        self._phase: list[int | None] = [None, None]

    def update(self, raw: tuple[int, int], reported: tuple[int, int]) -> None:
        """After a sample: `raw` what the shaft's position is in counts, `reported`
        what the counter reads."""
        for i in (0, 1):
            phase, prev = raw[i] - self.raw[i], self._phase[i]
            self._phase[i] = phase
            if prev is None:
                continue
            b_prev, b_now = prev // self.cpr[i], phase // self.cpr[i]
            if b_prev != b_now:  # passed the index (phase a multiple of the revolution)
                edge = max(b_prev, b_now) * self.cpr[i]
                self.latched[i] = reported[i] - (phase - edge)  # the reading at the edge
                self.events[i] = self.events[i] % 255 + 1

    def wire(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """(pulses seen, latched counts modulo a revolution) per encoder, as HELI_ENC
        carries them."""
        counts = (self.latched[0] % self.cpr[0], self.latched[1] % self.cpr[1])
        return (self.events[0], self.events[1]), counts

    def latches(self) -> tuple[IndexLatch | None, IndexLatch | None]:
        """The latches as a backend reports them, in rad."""
        return self.rig.index_latches(*self.wire())
