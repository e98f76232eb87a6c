"""A rig's sample clock on the host's monotonic clock, so that a sample's age counts
from when the rig took it (bus delay, USB latency and the service's own stalls
included), for every backend whose rig stamps or paces its samples."""

from __future__ import annotations

CLOCK_SLACK_PPM = 200.0  # rig clock drift the mapping follows either way


class ClockMap:
    """Rig time (s) to host time: offset = the smallest (arrival - rig time) seen, its
    floor rising by CLOCK_SLACK_PPM so that drift either way is followed. A sample's
    host time is then when the rig took it, plus the fastest transit seen."""

    def __init__(self) -> None:
        self._offset: float | None = None
        self._last_arrival = 0.0

    def host_time(self, rig_t: float, arrival: float) -> float:
        candidate = arrival - rig_t
        if self._offset is None:
            self._offset = candidate
        else:
            rise = (arrival - self._last_arrival) * CLOCK_SLACK_PPM * 1e-6
            self._offset = min(self._offset + rise, candidate)
        self._last_arrival = arrival
        return rig_t + self._offset


class Unwrap:
    """A counter that wraps at `modulo` made monotonic (it may step back by less than
    half the range: a reordered frame)."""

    def __init__(self, modulo: int) -> None:
        self.modulo = modulo
        self._last: int | None = None
        self._wraps = 0

    def __call__(self, value: int) -> int:
        if self._last is not None and value < self._last - self.modulo // 2:
            self._wraps += 1
        self._last = value
        return self._wraps * self.modulo + value
