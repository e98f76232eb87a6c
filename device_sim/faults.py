"""Fault injection for the device simulator (docs/faults.md).

A fault names a target (encoder.pitch, encoder.yaw, amplifier.pitch, amplifier.yaw, bus
or campaign) and a kind with its parameters; it may start late (`at_s`) and end
(`for_s`). Specs are validated: an unknown target, kind or parameter is refused.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from heli_hil.config import describe
from heli_hil.errors import HeliError

Pos = Annotated[float, Field(gt=0)]
Prob = Annotated[float, Field(gt=0, le=1)]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    at_s: Annotated[float, Field(ge=0)] = 0.0
    for_s: Pos | None = None


class EncoderFault(_Spec):
    target: Literal["encoder.pitch", "encoder.yaw"]
    kind: Literal["off", "stuck", "garbage", "offset", "slow", "delayed", "intermittent", "drift"]
    counts: int = 0  # offset
    rate_hz: Pos = 50.0  # slow: updates per second
    delay_s: Pos = 0.02  # delayed
    probability: Prob = 0.5  # intermittent: chance a sample is not updated
    counts_per_s: float = 100.0  # drift


class AmplifierFault(_Spec):
    target: Literal["amplifier.pitch", "amplifier.yaw"]
    kind: Literal["dead", "stuck", "gain"]
    factor: float = 0.5  # gain error: output = factor * commanded


class BusFault(_Spec):
    target: Literal["bus"]
    kind: Literal["drop", "duplicate", "reorder", "delay", "error_frames"]
    probability: Prob = 0.1  # drop, duplicate, reorder: per frame
    delay_s: Pos = 0.005  # delay
    rate_hz: Pos = 10.0  # error_frames


class CampaignFault(_Spec):
    target: Literal["campaign"]
    kind: Literal["random"]
    seed: int = 0
    mean_interval_s: Pos = 2.0  # between random faults
    mean_length_s: Pos = 0.5


FaultSpec = Annotated[
    EncoderFault | AmplifierFault | BusFault | CampaignFault, Field(discriminator="target")
]
_ADAPTER = TypeAdapter(FaultSpec)
_BY_TARGET: dict[str, type[_Spec]] = {
    t: m for m in (EncoderFault, AmplifierFault, BusFault, CampaignFault)
    for t in get_args(m.model_fields["target"].annotation)
}  # fmt: skip


class FaultError(HeliError, ValueError):
    """An unsupported or malformed fault, with what is wrong."""


def parse_fault(data: dict[str, Any]) -> EncoderFault | AmplifierFault | BusFault | CampaignFault:
    """A validated fault spec, or FaultError naming the problem."""
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError:
        model = _BY_TARGET.get(str(data.get("target")))
        if model is None:
            raise FaultError(
                f"fault {data!r}: target: expected one of "
                f"{', '.join(_BY_TARGET)}, got {data.get('target')!r}"
            ) from None
        try:  # that target's model alone: its keys and types, without the tag in the place
            model.model_validate(data)
        except ValidationError as own:
            raise FaultError(f"fault {data!r}: {describe(own, model)}") from None
        raise  # the union refused what its member takes: not a user's mistake


@dataclass
class _Active:
    spec: Any
    start: float
    end: float
    state: dict[str, Any] = field(default_factory=dict)

    def live(self, now: float) -> bool:
        return self.start <= now < self.end


PRUNE_AFTER_S = 1.0  # an ended fault is forgotten this long after its end


class _Campaign:
    """A seeded sequence of random encoder, amplifier and bus faults, drawn one at a
    time as the device clock reaches them (never the whole horizon at once)."""

    CHOICES: tuple[dict[str, str], ...] = (
        *(
            {"target": f"encoder.{ch}", "kind": k}
            for ch in ("pitch", "yaw")
            for k in ("stuck", "offset", "slow", "delayed", "intermittent", "drift", "garbage")
        ),
        *(
            {"target": f"amplifier.{ch}", "kind": k}
            for ch in ("pitch", "yaw")
            for k in ("dead", "gain")
        ),
        *({"target": "bus", "kind": k} for k in ("drop", "duplicate", "reorder", "delay")),
    )

    def __init__(self, spec: CampaignFault, start: float, end: float):
        self.spec, self.end = spec, end
        self._rng = random.Random(spec.seed)
        self.next_t = start + self._rng.expovariate(1.0 / spec.mean_interval_s)

    def due(self, now: float) -> list[_Active]:
        """The faults of the campaign that start by `now` and were not drawn yet."""
        out, rng, spec = [], self._rng, self.spec
        while self.next_t <= now and self.next_t < self.end:
            pick = parse_fault(dict(rng.choice(self.CHOICES)))
            length = rng.expovariate(1.0 / spec.mean_length_s)
            out.append(_Active(pick, self.next_t, min(self.next_t + length, self.end)))
            self.next_t += length + rng.expovariate(1.0 / spec.mean_interval_s)
        return out


class FaultSet:
    """The faults in force, applied by the device at its I/O points."""

    def __init__(self, seed: int = 0) -> None:
        self._faults: list[_Active] = []
        self._campaigns: list[_Campaign] = []
        self._rng = random.Random(seed)

    def add(self, spec: Any, now: float) -> None:
        start = now + spec.at_s
        end = start + spec.for_s if spec.for_s is not None else math.inf
        if isinstance(spec, CampaignFault):
            self._campaigns.append(_Campaign(spec, start, end))
        else:
            self._faults.append(_Active(spec, start, end))

    def clear(self) -> None:
        self._faults.clear()
        self._campaigns.clear()

    def _refresh(self, now: float) -> None:
        """Draw campaign faults that are due and forget those long ended."""
        if self._campaigns:
            for c in self._campaigns:
                self._faults += c.due(now)
            self._campaigns = [c for c in self._campaigns if c.next_t < c.end]
            self._faults = [f for f in self._faults if f.end > now - PRUNE_AFTER_S]

    def describe(self, now: float) -> list[dict[str, Any]]:
        """The faults in force at `now`, as specs."""
        self._refresh(now)
        return [f.spec.model_dump() for f in self._faults if f.live(now)]

    def any_live(self, now: float) -> bool:
        """Whether any fault is in force at `now`."""
        if self.idle:
            return False
        self._refresh(now)
        return any(f.live(now) for f in self._faults)

    @property
    def idle(self) -> bool:
        """No fault was ever given (the healthy rig: every I/O point asks, every sample)."""
        return not self._faults and not self._campaigns

    def _live(self, target: str, now: float) -> list[_Active]:
        if self.idle:
            return []
        self._refresh(now)
        return [f for f in self._faults if f.spec.target == target and f.live(now)]

    # -- encoder -----------------------------------------------------------------
    def encoder(self, channel: str, counts: int, now: float, history: Any) -> int:
        """The count reported for `channel` given the true `counts` at `now`.
        `history(t)` returns the true count at an earlier time t."""
        for f in self._live(f"encoder.{channel}", now):
            s, st = f.spec, f.state
            if s.kind == "off":
                counts = 0
            elif s.kind == "stuck":
                counts = st.setdefault("held", counts)
            elif s.kind == "garbage":
                counts = self._rng.randint(-(2**31), 2**31 - 1)
            elif s.kind == "offset":
                counts += s.counts
            elif s.kind == "drift":
                counts += round(s.counts_per_s * (now - f.start))
            elif s.kind == "delayed":
                counts = history(now - s.delay_s)
            elif s.kind == "slow":
                if "held" not in st or now >= st["next"]:
                    st["held"], st["next"] = counts, now + 1.0 / s.rate_hz
                counts = st["held"]
            elif s.kind == "intermittent":
                if "held" not in st or self._rng.random() >= s.probability:
                    st["held"] = counts
                counts = st["held"]
        return counts

    # -- amplifier ---------------------------------------------------------------
    def amplifier(self, channel: str, volts: float, now: float) -> float:
        """The motor voltage that reaches the motor for a commanded `volts`."""
        for f in self._live(f"amplifier.{channel}", now):
            s, st = f.spec, f.state
            if s.kind == "dead":
                volts = 0.0
            elif s.kind == "stuck":
                volts = st.setdefault("held", volts)
            elif s.kind == "gain":
                volts *= s.factor
        return volts

    # -- bus ---------------------------------------------------------------------
    def bus(self, kind: str, now: float) -> BusFault | None:
        """The bus fault of `kind` in force, if any."""
        live = self._live("bus", now)
        return next((f.spec for f in live if f.spec.kind == kind), None)

    def chance(self, p: float) -> bool:
        return self._rng.random() < p
