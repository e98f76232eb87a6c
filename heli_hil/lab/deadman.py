"""The dead-man (docs/estop.md): the run stops safe when no station's liveliness token
(`lab/station/*`, declared by a station's tool while it runs) has been seen for
`deadman.timeout_s`, counted from the run's first cycle and from the last token gone.
Zenoh's liveliness callback keeps the set of tokens alive; the gate only reads it."""

from __future__ import annotations

import math
import time

import zenoh

from heli_hil.config import Config
from heli_hil.safety import SafetyFault

STATIONS = "lab/station/*"


def station_token(name: str) -> str:
    """The liveliness key a station named `name` declares while it runs."""
    return f"lab/station/{name}"


class Deadman:
    """The dead-man as a gate of the cycle (heli_hil.cycle)."""

    name = "deadman"

    def __init__(self, session: zenoh.Session, timeout_s: float):
        self.timeout_s = timeout_s
        self.alive: set[str] = set()
        self.seen = 0  # tokens that appeared in this run
        self.last_seen = -math.inf  # when a token was last seen (appeared or went)
        self._started = False  # the run's first cycle counts as a sighting
        self._sub = session.liveliness().declare_subscriber(STATIONS, self._on_token,
                                                            history=True)  # fmt: skip

    @classmethod
    def from_config(cls, cfg: Config, session: zenoh.Session) -> Deadman:
        return cls(session, cfg.deadman.timeout_s)

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(name)
            self.seen += 1
        else:
            self.alive.discard(name)
        self.last_seen = time.monotonic()

    def gate(self, t: float) -> None:
        if not self._started:
            self._started = True
            self.last_seen = max(self.last_seen, time.monotonic())
        if self.alive:
            return
        gone = time.monotonic() - self.last_seen
        if gone > self.timeout_s:
            raise SafetyFault(
                f"dead-man: no station ({STATIONS}) seen for {gone:.2f} s "
                f"(deadman.timeout_s {self.timeout_s:g}) at t={t:.3f} s"
            )

    def report(self) -> dict[str, object]:
        return {"stations": sorted(s.rsplit("/", 1)[-1] for s in tuple(self.alive))}

    def notes(self) -> list[str]:
        """Nothing: a dead-man that stopped the run says so as its fault."""
        return []

    def close(self) -> None:
        self._sub.undeclare()
