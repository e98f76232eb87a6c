"""The device simulator as a real OS process, and a minimal client of the protocol:
what tests and benchmarks use to drive a device over a real bus (docs/protocol.md)."""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import os
import secrets
import select
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can

from heli_hil import protocol as P
from heli_hil.bus import is_own_echo, open_bus
from heli_hil.device_sim.runner import control_request

# generous: a cold interpreter start on a loaded 2-core machine; an emulated kernel
# (tools/kernel_vm.py) starts Python some 20 times slower and sets its own
READY_TIMEOUT_S = float(os.environ.get("HELI_READY_TIMEOUT_S", "20"))
PR_SET_PDEATHSIG = 1
_groups = itertools.count(10)


def die_with_parent() -> None:
    """In a child before exec: the kernel sends it SIGTERM when its parent dies, so a
    device simulator never outlives the tool or test that started it (even after a
    SIGKILL of the parent)."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))


def fresh_bus_spec() -> str:
    """A udp_multicast group no other test of this run uses."""
    n = next(_groups)
    return f"udp_multicast:239.74.{n // 250}.{n % 250 + 1}"


class _Child:
    """A simulator child process, started when its ready line appears; it dies with its
    parent."""

    what = "heli-devsim"

    def _start(
        self, cmd: list[str], env: dict[str, str] | None = None, own_session: bool = False
    ) -> None:
        """Start `cmd`; with `own_session` in a session of its own, so that a terminal's
        Ctrl-C (SIGINT to the foreground process group) does not reach it and whoever
        started it decides when it stops."""
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            preexec_fn=die_with_parent, env=env, start_new_session=own_session,
        )  # fmt: skip
        self._wait_ready()

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        assert self.proc.stdout is not None
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.5)
            if ready:
                line = self.proc.stdout.readline()
                if "ready" in line:
                    return
                if not line:
                    break
        with contextlib.suppress(subprocess.TimeoutExpired):  # its stdout closed: exiting
            self.proc.wait(timeout=5)
        err = self.proc.stderr.read() if self.proc.poll() is not None else ""
        self.stop()
        raise RuntimeError(f"{self.what} did not become ready: {err}")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for s in (self.proc.stdout, self.proc.stderr):
            if s:
                s.close()
        return self.proc.returncode


class DeviceProcess(_Child):
    """`heli-devsim` on a bus as a child process."""

    def __init__(
        self,
        bus: str,
        tmp: Path,
        *extra: str,
        config: Path | None = None,
        program: Sequence[str] = (sys.executable, "-m", "heli_hil.device_sim"),
        own_session: bool = False,
    ):
        """`program` runs heli-devsim: this interpreter's by default, or another
        installation's `heli-devsim`; `own_session` keeps a terminal's Ctrl-C from it."""
        self.bus = bus
        self.control = tmp / f"dev{abs(hash(bus)) % 10**6}.sock"  # AF_UNIX paths are short
        cmd = [*program, "--bus", bus, "--control", str(self.control)]
        if config is not None:
            cmd += ["--config", str(config)]
        self._start([*cmd, *extra], own_session=own_session)

    def ask(self, op: str, **kw: Any) -> dict[str, Any]:
        return control_request(self.control, {"op": op, **kw})


class FakeBoardProcess(_Child):
    """A FAKE Quanser board (`heli-devsim quanser`) as a child process, with the
    environment under which `quanser.hardware` is the fake (for heli-hil children)."""

    what = "heli-devsim quanser"

    def __init__(self, board: str, *extra: str, config: Path | None = None):
        from heli_hil.device_sim.fake_quanser import FAKE_SDK_PATH

        self.board = board
        self.env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(FAKE_SDK_PATH), *filter(None, [os.environ.get("PYTHONPATH")])]
        )}  # fmt: skip
        cmd = [sys.executable, "-m", "heli_hil.device_sim", "quanser", "--board", board]
        if config is not None:
            cmd += ["--config", str(config)]
        self._start([*cmd, *extra])

    def ask(self, op: str, **kw: Any) -> dict[str, Any]:
        from heli_hil.device_sim.fake_quanser.server import request

        return request(self.board, {"op": op, **kw})


class Client:
    """The service's side of the protocol, stripped to what tests need: an independent
    client written from docs/protocol.md (it shares only the DBC codec)."""

    def __init__(self, bus_spec: str):
        self.bus: can.BusABC = open_bus(bus_spec)
        self.seq = 0
        self.session = secrets.randbelow(65535) + 1

    def close(self) -> None:
        self.bus.shutdown()

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) % 65536
        return self.seq

    def request(self, req: P.Request) -> None:
        self.bus.send(
            P.encode(
                P.CTRL, {"request": int(req), "seq": self._next_seq(), "session": self.session}
            )
        )

    def request_until(
        self, req: P.Request, pred: Any, retry_s: float = 0.1, timeout: float = 10.0
    ) -> dict[str, Any]:
        """Send `req`, again every `retry_s` as the service does, until a status frame
        satisfies pred; returns that status. A frame can be lost on a UDP bus (a full
        receive queue drops it), so a request is not taken as delivered."""
        return self._sending_until(lambda: self.request(req), retry_s, pred, timeout,
                                   f"no status answered {req.name}")  # fmt: skip

    def _sending_until(
        self, send: Any, every: float, pred: Any, timeout: float, failure: str
    ) -> dict[str, Any]:
        """Call send() every `every` s until a status frame satisfies pred; returns it."""
        deadline = time.monotonic() + timeout
        next_tx = time.monotonic()
        st: dict[str, Any] | None = None
        while time.monotonic() < deadline:
            if time.monotonic() >= next_tx:
                send()
                next_tx += every
            msg = self.bus.recv(timeout=max(0.0, min(next_tx, deadline) - time.monotonic()))
            if msg is None or msg.is_error_frame or msg.arbitration_id != P.STATUS:
                continue
            st = P.decode(msg, P.DEVICE_TX)
            if pred(st):
                return st
        raise TimeoutError(f"{failure} (last status: {st})")

    def open_session(self, timeout: float = 10.0) -> dict[str, Any]:
        """OPEN this client's session; returns the status that confirms it."""
        return self.request_until(
            P.Request.OPEN, lambda s: s["session"] == self.session, timeout=timeout
        )

    def enable(self) -> dict[str, Any]:
        """ENABLE a real-time device whose session is open; returns the status that
        confirms it. Not for lockstep, where the device answers ENABLE with its first
        sample and a repeated ENABLE would sample again."""
        return self.request_until(P.Request.ENABLE, lambda s: bool(s["enabled"]))

    def command(self, pitch_board_v: float, yaw_board_v: float) -> None:
        self.bus.send(
            P.encode(
                P.CMD,
                {
                    "pitch_board_v": pitch_board_v,
                    "yaw_board_v": yaw_board_v,
                    "seq": self._next_seq(),
                    "session": self.session,
                },
            )
        )

    def frames(self, frame_id: int, n: int, timeout: float = 10.0) -> list[dict[str, Any]]:
        """The next `n` decoded frames with `frame_id` (others are skipped)."""
        out: list[dict[str, Any]] = []
        deadline = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < deadline:
            msg = self.bus.recv(timeout=0.2)
            if msg is None or is_own_echo(msg, P.SERVICE_TX) or msg.is_error_frame:
                continue
            if msg.arbitration_id == frame_id:
                out.append(P.decode(msg, P.DEVICE_TX) | {"_t": time.monotonic()})
        if len(out) < n:
            raise TimeoutError(f"got {len(out)} of {n} frames 0x{frame_id:x}")
        return out

    def status_where(self, pred: Any, timeout: float = 10.0) -> dict[str, Any]:
        """The first status frame for which pred(status) holds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st = self.frames(P.STATUS, 1, timeout=deadline - time.monotonic())[0]
            if pred(st):
                return st
        raise TimeoutError("no status frame matched")

    def command_until(
        self, board: tuple[float, float], pred: Any, period: float = 0.005, timeout: float = 10.0
    ) -> dict[str, Any]:
        """Command `board` every `period` s, as a service does, until a status frame
        satisfies pred; returns that status."""
        return self._sending_until(lambda: self.command(*board), period, pred, timeout,
                                   "no status frame matched while commanding")  # fmt: skip

    def drain(self) -> None:
        while self.bus.recv(timeout=0.0) is not None:
            pass
