"""The three backends' rigs for the conformance suite (tests/test_backends.py): how to
make a backend for one rig, and how the rig itself (not the backend) shows its outputs
and its watchdog. `can` is a heli-devsim process on a real udp_multicast bus, `sim` a
SimBoard in this process, `quanser` the FAKE Quanser board process behind the fake
`quanser.hardware` (device_sim.fake_quanser: no real board exists on this machine)."""

from __future__ import annotations

import itertools
import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from heli_hil.backends.base import Backend
from heli_hil.backends.can import CanBackend
from heli_hil.backends.quanser import QuanserBackend
from heli_hil.config import Config
from heli_hil.device_sim.board import SimBoard
from heli_hil.device_sim.board_backend import SimBackend
from heli_hil.device_sim.fake_quanser import FAKE_SDK_PATH
from heli_hil.rt import sleep_until
from heli_hil.tools.devclient import DeviceProcess, FakeBoardProcess, fresh_bus_spec

_ids = itertools.count()


def fresh_board_spec(kind: str = "q2_usb") -> str:
    """A fake board identifier no other test (or xdist worker) uses."""
    return f"{kind}:t{os.getpid()}x{next(_ids)}"


class Rig:
    name = ""
    watchdog_s = 0.0

    def backend(self) -> Backend: ...
    def nowhere(self) -> Backend | None:
        """A backend pointed where no rig is (None: this backend is its own rig)."""

    def outputs(self) -> list[float]:
        """Motor volts the rig's amplifiers drive now."""

    def expired(self) -> bool: ...
    def close(self) -> None: ...


class CanRig(Rig):
    name = "can"

    def __init__(self, cfg: Config, tmp: Path):
        self.cfg, self.spec = cfg, fresh_bus_spec()
        self.watchdog_s = cfg.device.watchdog_timeout_s
        self.dev = DeviceProcess(self.spec, tmp)

    def backend(self) -> Backend:
        return CanBackend.from_config(self.cfg, self.spec, lockstep=False)

    def nowhere(self) -> Backend:
        return CanBackend.from_config(self.cfg, fresh_bus_spec(), lockstep=False)

    def outputs(self) -> list[float]:
        return self.dev.ask("status")["motor_v"]

    def expired(self) -> bool:
        return bool(self.dev.ask("status")["watchdog_expired"])

    def close(self) -> None:
        self.dev.stop()


class SimRig(Rig):
    name = "sim"

    def __init__(self, cfg: Config, **kw: object):
        self.cfg = cfg
        self.watchdog_s = cfg.device.watchdog_timeout_s
        self.board = SimBoard(cfg, **kw)  # type: ignore[arg-type]
        self._last: SimBackend | None = None

    def backend(self) -> Backend:
        self._last = SimBackend(self.cfg, board=self.board)
        return self._last

    def nowhere(self) -> None:
        return None

    def _now(self) -> None:
        """The board runs on in real time while a backend holds it open."""
        if self._last is not None and self._last._open:
            self.board.advance(self._last.now())

    def outputs(self) -> list[float]:
        self._now()
        return list(self.board.applied(self.board.hw.t))

    def expired(self) -> bool:
        self._now()
        return self.board.expired

    def close(self) -> None:
        pass


class QuanserRig(Rig):
    name = "quanser"

    def __init__(self, cfg: Config, *extra: str, config: Path | None = None):
        self.cfg, self.spec = cfg, fresh_board_spec()
        self.watchdog_s = cfg.quanser.watchdog_s
        self.board = FakeBoardProcess(self.spec, *extra, config=config)

    def backend(self) -> Backend:
        return QuanserBackend.from_config(self.cfg, self.spec, lockstep=False)

    def nowhere(self) -> Backend:
        return QuanserBackend.from_config(self.cfg, fresh_board_spec(), lockstep=False)

    def outputs(self) -> list[float]:
        return self.board.ask("inspect")["motor_v"]

    def expired(self) -> bool:
        return bool(self.board.ask("inspect")["watchdog_expired"])

    def close(self) -> None:
        self.board.stop()


@contextmanager
def fake_sdk() -> Iterator[None]:
    """The FAKE `quanser.hardware` importable in this process while inside."""
    sys.path.insert(0, str(FAKE_SDK_PATH))
    try:
        yield
    finally:
        sys.path.remove(str(FAKE_SDK_PATH))


def cycles(backend: Backend, u: tuple[float, float], n: int, period: float) -> None:
    """`n` control cycles writing `u`: paced by the rig's clock where it owns one, on
    period deadlines otherwise (as the service paces them)."""
    t0 = time.monotonic()
    for k in range(n):
        if not backend.owns_clock:
            sleep_until(t0 + k * period, 0.0)
        backend.read_sample()
        backend.write(u)
