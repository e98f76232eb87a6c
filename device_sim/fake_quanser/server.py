"""The FAKE Quanser board process: a SimBoard (device_sim.board) on this process's
monotonic clock, serving the fake `quanser.hardware` over a Unix socket (one JSON
request per line). It lives on when its client is killed, as a board does: its
watchdog then sets the expiration state on time.

Wiring as on the 2-DOF helicopter: encoder channel 0 pitch, 1 yaw; analog output 0 the
pitch amplifier, 1 the yaw amplifier (other channels of a Q8 read 0 and drive nothing);
analog inputs read 0 V unless `quanser.monitor` wires the amplifier outputs to them.
Besides the card's own calls, any connection may `inspect` the board, inject a `fault`
(device_sim.faults) or `stop` it, without opening the card.
"""

from __future__ import annotations

import contextlib
import json
import selectors
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import heli_hil.device_sim.fake_quanser as fq
from heli_hil.config import Config, ConfigError
from heli_hil.device_sim.board import BoardError, SimBoard
from heli_hil.device_sim.faults import FaultError, parse_fault
from heli_hil.device_sim.runner import control_request

IDLE_WAKE_S = 0.05  # longest select while nothing is due
Reply = dict[str, Any]


class Refused(Exception):
    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


@dataclass
class _Task:
    channels: list[int]
    samples_in_buffer: int
    started: bool = False


@dataclass
class _Conn:
    sock: socket.socket
    data: bytes = b""


class FakeBoardServer:
    def __init__(
        self,
        cfg: Config,
        board_type: str,
        identifier: str,
        *,
        scenario: str | None = None,
        seed: int | None = None,
        expiration_state: bool | None = None,
    ):
        if board_type not in fq.BOARDS:
            raise ConfigError(f"unknown fake board type '{board_type}' ({', '.join(fq.BOARDS)})")
        self.n_enc, self.n_ao, supported = fq.BOARDS[board_type]
        if expiration_state is not None:
            supported = expiration_state
        self.board = SimBoard(
            cfg, scenario=scenario, seed=seed, expiration_state_supported=supported
        )
        self.name = f"{board_type}:{identifier}"
        self.monitor = cfg.quanser.monitor  # what is wired to the analog inputs
        self.path: Path = fq.socket_path(board_type, identifier)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        self._listen = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._listen.bind(str(self.path))
        self._listen.listen(8)
        self._origin = time.monotonic()
        self._conns: dict[socket.socket, _Conn] = {}
        self._holder: socket.socket | None = None  # the connection with the card open
        self._tasks: dict[int, _Task] = {}
        self._next_task = 1
        self._pending: tuple[socket.socket, int] | None = None  # a blocked task read
        self.opens = 0
        self.served = 0  # task samples handed to readers
        self.stopping = False

    def now(self) -> float:
        return time.monotonic() - self._origin

    # -- the loop -------------------------------------------------------------------------
    def run(self, duration: float | None = None) -> None:
        sel = selectors.SelectSelector()  # select() waits to the microsecond; epoll to the ms
        sel.register(self._listen, selectors.EVENT_READ)
        try:
            while not self.stopping and (duration is None or self.now() < duration):
                now = self.now()
                self.board.advance(now)
                self._serve_pending(now)
                due = [now + IDLE_WAKE_S]
                if (tick := self.board.next_tick()) is not None:
                    due.append(tick)
                if self.board.wd_timeout is not None and not self.board.expired:
                    due.append(self.board.wd_deadline)
                for key, _ in sel.select(max(0.0, min(due) - self.now())):
                    if key.fileobj is self._listen:
                        conn, _ = self._listen.accept()
                        self._conns[conn] = _Conn(conn)
                        sel.register(conn, selectors.EVENT_READ)
                    else:
                        self._readable(sel, key.fileobj)  # type: ignore[arg-type]
        finally:
            for conn in list(self._conns):
                self._drop(sel, conn)
            self._listen.close()
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()

    def _readable(self, sel: selectors.BaseSelector, sock: socket.socket) -> None:
        try:
            chunk = sock.recv(65536)
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(sel, sock)
            return
        c = self._conns[sock]
        c.data += chunk
        while b"\n" in c.data:
            line, c.data = c.data.split(b"\n", 1)
            try:
                req = json.loads(line)
                reply = self._handle(sock, req, self.now())
            except Refused as exc:
                reply = {"ok": False, "code": exc.code, "message": str(exc)}
            except BoardError as exc:
                reply = {"ok": False, "code": fq.code_of(exc.code), "message": str(exc)}
            except (ValueError, KeyError, TypeError) as exc:
                reply = {"ok": False, "code": fq.QERR_INVALID_ARGUMENT, "message": str(exc)}
            if reply is not None:
                self._send(sock, reply)

    def _send(self, sock: socket.socket, reply: dict[str, Any]) -> None:
        with contextlib.suppress(OSError):
            sock.sendall((json.dumps(reply) + "\n").encode())

    def _drop(self, sel: selectors.BaseSelector, sock: socket.socket) -> None:
        """A connection ends; if it held the card (closed or killed), the card is
        released and its tasks stop. The watchdog runs on: it expires unless stopped."""
        with contextlib.suppress(KeyError, ValueError):
            sel.unregister(sock)
        self._conns.pop(sock, None)
        if sock is self._holder:
            self._release()
        sock.close()

    def _analog_input(self, channel: int, applied: tuple[float, float]) -> float:
        """What analog input `channel` reads: an amplifier's output through the voltage
        monitor where `quanser.monitor` wires one (clipped to the +-10 V input range),
        else 0 V."""
        m = self.monitor
        if m is None or channel not in m.channels:
            return 0.0
        volts = applied[m.channels.index(channel)] * m.gain
        return max(-10.0, min(10.0, volts))

    def _release(self) -> None:
        self._holder, self._pending = None, None
        self._tasks.clear()
        self.board.task_stop()

    # -- requests ---------------------------------------------------------------------------
    def _handle(self, sock: socket.socket, req: dict[str, Any], now: float) -> Reply | None:
        op = req.get("op")
        if op == "inspect":
            return {"ok": True, **self.inspect(now)}
        if op == "fault":
            try:
                self.board.hw.faults.add(parse_fault(req.get("fault", {})), now)
            except FaultError as exc:
                raise Refused(fq.QERR_INVALID_ARGUMENT, str(exc)) from None
            return {"ok": True}
        if op == "stop":
            self.stopping = True
            return {"ok": True}
        if op == "open":
            if self._holder is not None:
                raise Refused(fq.QERR_BOARD_IN_USE, f"board {self.name} is in use")
            self._holder = sock
            self.opens += 1
            return {"ok": True, "encoders": self.n_enc, "analog_outputs": self.n_ao}
        if sock is not self._holder:
            raise Refused(fq.QERR_INVALID_BOARD_HANDLE, "the card is not open")
        return self._card(sock, op, req, now)

    def _card(self, sock: socket.socket, op: Any, req: dict[str, Any], now: float) -> Reply | None:
        b = self.board
        if op == "close":
            self._release()
            return {"ok": True}
        if op == "read_encoder":
            counts = self._by_channel(b.read_encoder(now), self.n_enc)
            return {"ok": True, "counts": [counts[c] for c in req["channels"]]}
        if op == "read_analog":
            applied = b.read_monitor(now)
            return {"ok": True, "volts": [self._analog_input(c, applied) for c in req["channels"]]}
        if op == "write_analog":
            b.write_analog(now, self._outputs(req["channels"], req["volts"]))
            return {"ok": True}
        if op == "set_encoder_counts":
            if any(int(v) != 0 for v in req["counts"]) or sorted(req["channels"]) != [0, 1]:
                raise Refused(
                    fq.QERR_FUNCTION_NOT_SUPPORTED,
                    "the fake sets encoder counts only to 0, on channels 0 and 1",
                )
            b.zero_encoders(now)
            return {"ok": True}
        if op == "task_create_encoder_reader":
            n = int(req["samples_in_buffer"])
            if n < 1:
                raise Refused(
                    fq.QERR_INVALID_NUMBER_OF_SAMPLES_IN_BUFFER,
                    "samples_in_buffer must be at least 1",
                )
            task = self._next_task
            self._next_task += 1
            self._tasks[task] = _Task(list(req["channels"]), n)
            return {"ok": True, "task": task}
        if op == "task_stop_all":
            for t in self._tasks.values():
                t.started = False
            b.task_stop()
            return {"ok": True}
        if str(op).startswith("watchdog_"):
            return self._watchdog(op, req, now)
        task = self._task(req)
        if op == "task_start":
            if any(t.started for t in self._tasks.values()):
                raise Refused(145, "the hardware clock is in use by another task")
            b.task_start(now, float(req["frequency"]), task.samples_in_buffer)
            task.started = True
            return {"ok": True}
        if op == "task_read_encoder":
            if not task.started:
                raise Refused(fq.QERR_TASK_NOT_STARTED, "the task was not started")
            self._pending = (sock, int(req["task"]))
            self._serve_pending(now)
            return None  # answered when the board's clock has produced the sample
        if op == "task_stop":
            if task.started:
                b.task_stop()
            task.started = False
            return {"ok": True}
        if op == "task_delete":
            if task.started:
                b.task_stop()
            del self._tasks[int(req["task"])]
            return {"ok": True}
        raise Refused(fq.QERR_FUNCTION_NOT_SUPPORTED, f"unknown call {op!r}")

    def _watchdog(self, op: Any, req: dict[str, Any], now: float) -> dict[str, Any]:
        b = self.board
        if op == "watchdog_set_analog_expiration_state":
            try:
                b.watchdog_set_expiration_state(self._outputs(req["channels"], req["volts"]))
            except BoardError as exc:
                raise Refused(fq.QERR_FUNCTION_NOT_SUPPORTED, str(exc)) from None
            return {"ok": True}
        if op == "watchdog_start":
            b.watchdog_start(now, float(req["timeout"]))
            return {"ok": True}
        if op == "watchdog_reload":
            return {"ok": True, "reloaded": b.watchdog_reload(now)}
        if op == "watchdog_is_expired":
            b.advance(now)
            return {"ok": True, "expired": b.expired}
        if op == "watchdog_stop":
            b.watchdog_stop(now)
            return {"ok": True}
        if op == "watchdog_clear":
            b.watchdog_clear(now)
            return {"ok": True}
        raise Refused(fq.QERR_FUNCTION_NOT_SUPPORTED, f"unknown call {op!r}")

    def _task(self, req: dict[str, Any]) -> _Task:
        task = self._tasks.get(int(req.get("task", -1)))
        if task is None:
            raise Refused(fq.QERR_INVALID_TASK_HANDLE, f"no task {req.get('task')}")
        return task

    def _serve_pending(self, now: float) -> None:
        if self._pending is None:
            return
        sock, handle = self._pending
        task = self._tasks.get(handle)
        try:
            got = self.board.task_take(now) if task is not None and task.started else None
        except BoardError as exc:
            self._pending = None
            self._send(sock, {"ok": False, "code": fq.code_of(exc.code), "message": str(exc)})
            return
        if got is None:
            return
        assert task is not None
        self._pending = None
        self.served += 1
        counts = self._by_channel(got[1:], self.n_enc)
        self._send(sock, {"ok": True, "counts": [counts[c] for c in task.channels]})

    @staticmethod
    def _by_channel(pitch_yaw: tuple[int, ...], n: int) -> list[int]:
        return [int(pitch_yaw[0]), int(pitch_yaw[1])] + [0] * (n - 2)

    def _outputs(self, channels: list[int], volts: list[float]) -> tuple[float, float]:
        out = list(self.board.outputs)
        for c, v in zip(channels, volts, strict=True):
            if c < 2:
                out[c] = float(v)
            elif not abs(v) <= self.board.dac_range_v:
                raise Refused(fq.QERR_INVALID_ANALOG_OUTPUT_RANGE, f"{v} V is out of range")
        return out[0], out[1]

    def inspect(self, now: float) -> dict[str, Any]:
        """The board as a test or a user sees it from outside."""
        b = self.board
        b.advance(now)
        th, ps, dth, dps = b.hw.plant.state
        return {
            "time_s": now,
            "card_open": self._holder is not None,
            "opens": self.opens,
            "samples_served": self.served,
            "tasks": len(self._tasks),
            "task_running": b.next_tick() is not None,
            "outputs_v": list(b.outputs),
            "motor_v": list(b.applied(now)),
            "watchdog_running": b.wd_timeout is not None,
            "watchdog_timeout_s": b.wd_timeout,
            "watchdog_expired": b.expired,
            "watchdog_expired_at_s": b.expired_at,
            "last_reload_s": b.last_reload,
            "expiration_state": None if b.expiration_state is None else list(b.expiration_state),
            "expiration_state_supported": b.expiration_state_supported,
            "overflowed": b.overflowed,
            "state_rad": [th, ps, dth, dps],
        }


def request(board: str, req: dict[str, Any], timeout: float = 5.0) -> dict[str, Any]:
    """One request to a running fake board ('q2_usb:0'), e.g. {'op': 'inspect'}: the
    heli-devsim control socket's wire format (one JSON line each way)."""
    kind, _, ident = board.partition(":")
    return control_request(fq.socket_path(kind, ident or "0"), req, timeout)
