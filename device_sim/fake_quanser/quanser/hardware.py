"""FAKE `quanser.hardware`: the part of Quanser's HIL Python API heli_hil uses, talking
to a fake board process (device_sim.fake_quanser.server). Argument checks follow the
vendor's documented behaviour: typed arrays of the right length, channels the board has,
I/O only on an open card. Error numbers are those of the SDK's error list where known
(device_sim.fake_quanser lists them)."""

from __future__ import annotations

import array
import json
import socket
from typing import Any

import numpy as np

from heli_hil.device_sim.fake_quanser import (
    QERR_BOARD_NOT_FOUND,
    QERR_INVALID_ANALOG_INPUT_CHANNEL,
    QERR_INVALID_ANALOG_OUTPUT_CHANNEL,
    QERR_INVALID_ARGUMENT,
    QERR_INVALID_BOARD_HANDLE,
    QERR_INVALID_ENCODER_INPUT_CHANNEL,
    QERR_INVALID_TASK_HANDLE,
    socket_path,
)


class HILError(Exception):
    """As the SDK's: `error_code` (negative) and `get_error_message()`."""

    def __init__(self, error_code: int, message: str = ""):
        super().__init__(message)
        self.error_code = -abs(error_code)
        self._message = message

    def get_error_message(self) -> str:
        return self._message


class Clock:
    SYSTEM_CLOCK_1 = -1
    HARDWARE_CLOCK_0 = 0
    HARDWARE_CLOCK_1 = 1


def _ints(buf: Any, n: int, what: str) -> list[int]:
    ok = (isinstance(buf, array.array) and buf.typecode in "iIl") or (
        isinstance(buf, np.ndarray) and buf.dtype in (np.int32, np.uint32)
    )
    if not ok:
        raise HILError(QERR_INVALID_ARGUMENT, f"{what} must be an int32/uint32 array")
    if n < 0 or len(buf) < n:
        raise HILError(QERR_INVALID_ARGUMENT, f"{what} holds fewer than {n} values")
    return [int(v) for v in buf[:n]]


def _doubles(buf: Any, n: int, what: str) -> list[float]:
    ok = (isinstance(buf, array.array) and buf.typecode == "d") or (
        isinstance(buf, np.ndarray) and buf.dtype == np.float64
    )
    if not ok:
        raise HILError(QERR_INVALID_ARGUMENT, f"{what} must be a float64 array")
    if len(buf) < n:
        raise HILError(QERR_INVALID_ARGUMENT, f"{what} holds fewer than {n} values")
    return [float(v) for v in buf[:n]]


def _out_ints(buf: Any, n: int) -> None:
    ok = (isinstance(buf, array.array) and buf.typecode in "il") or (
        isinstance(buf, np.ndarray) and buf.dtype == np.int32
    )
    if not ok or len(buf) < n:
        raise HILError(QERR_INVALID_ARGUMENT, f"the buffer must be an int32 array of {n}")


class HIL:
    INFINITE = -1

    def __init__(self, card_type: str | None = None, card_identifier: str = "0"):
        self._sock: socket.socket | None = None
        self._file: Any = None
        self._enc = self._ao = 0
        self._tasks: dict[int, int] = {}  # task handle: its number of channels
        if card_type is not None:
            self.open(card_type, card_identifier)

    # -- transport ------------------------------------------------------------------------
    def _call(self, op: str, **args: Any) -> dict[str, Any]:
        if self._sock is None:
            raise HILError(QERR_INVALID_BOARD_HANDLE, "the card is not open")
        try:
            self._sock.sendall((json.dumps({"op": op, **args}) + "\n").encode())
            line = self._file.readline()
        except OSError as exc:
            raise HILError(QERR_INVALID_BOARD_HANDLE, f"the board is gone ({exc})") from None
        if not line:
            raise HILError(QERR_INVALID_BOARD_HANDLE, "the board is gone")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise HILError(int(reply.get("code", 1)), str(reply.get("message", "")))
        return reply

    def _channels(self, channels: Any, n: int, limit: int, code: int) -> list[int]:
        ch = _ints(channels, n, "channels")
        for c in ch:
            if not 0 <= c < limit:
                raise HILError(code, f"channel {c} does not exist on this board")
        return ch

    # -- card -------------------------------------------------------------------------------
    def open(self, card_type: str, card_identifier: str) -> None:
        path = socket_path(card_type, card_identifier)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.connect(str(path))
        except OSError:
            sock.close()
            raise HILError(
                QERR_BOARD_NOT_FOUND, f"board {card_type} {card_identifier} was not found"
            ) from None
        self._sock, self._file = sock, sock.makefile("r")
        try:
            caps = self._call("open", card_type=card_type, card_identifier=card_identifier)
        except HILError:
            self._drop()
            raise
        self._enc, self._ao = int(caps["encoders"]), int(caps["analog_outputs"])

    def _drop(self) -> None:
        if self._sock is not None:
            self._file.close()
            self._sock.close()
        self._sock = self._file = None

    def close(self) -> None:
        if self._sock is None:
            raise HILError(QERR_INVALID_BOARD_HANDLE, "the card is not open")
        try:
            self._call("close")
        finally:
            self._drop()

    def is_valid(self) -> bool:
        return self._sock is not None

    # -- immediate I/O ----------------------------------------------------------------------
    def read_encoder(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = self._channels(channels, num_channels, self._enc, QERR_INVALID_ENCODER_INPUT_CHANNEL)
        _out_ints(buffer, num_channels)
        counts = self._call("read_encoder", channels=ch)["counts"]
        for i, v in enumerate(counts):
            buffer[i] = v

    def read_analog(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = self._channels(channels, num_channels, self._ao, QERR_INVALID_ANALOG_INPUT_CHANNEL)
        _doubles(buffer, num_channels, "buffer")  # a float64 array long enough to fill
        volts = self._call("read_analog", channels=ch)["volts"]
        for i, v in enumerate(volts):
            buffer[i] = v

    def write_analog(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = self._channels(channels, num_channels, self._ao, QERR_INVALID_ANALOG_OUTPUT_CHANNEL)
        self._call("write_analog", channels=ch, volts=_doubles(buffer, num_channels, "buffer"))

    def set_encoder_counts(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = self._channels(channels, num_channels, self._enc, QERR_INVALID_ENCODER_INPUT_CHANNEL)
        self._call("set_encoder_counts", channels=ch, counts=_ints(buffer, num_channels, "buffer"))

    # -- tasks --------------------------------------------------------------------------------
    def task_create_encoder_reader(
        self, samples_in_buffer: int, channels: Any, num_channels: int
    ) -> int:
        ch = self._channels(channels, num_channels, self._enc, QERR_INVALID_ENCODER_INPUT_CHANNEL)
        reply = self._call(
            "task_create_encoder_reader", samples_in_buffer=samples_in_buffer, channels=ch
        )
        self._tasks[int(reply["task"])] = len(ch)
        return int(reply["task"])

    def task_start(self, task: int, clock: int, frequency: float, num_samples: int) -> None:
        self._call(
            "task_start", task=task, clock=clock, frequency=frequency, num_samples=num_samples
        )

    def task_read_encoder(self, task: int, num_samples: int, buffer: Any) -> int:
        """Blocks until the board's clock has produced `num_samples` samples."""
        if task not in self._tasks:
            raise HILError(QERR_INVALID_TASK_HANDLE, f"no task {task}")
        n = self._tasks[task]
        _out_ints(buffer, n * num_samples)
        counts = self._call("task_read_encoder", task=task, num_samples=num_samples)["counts"]
        for i, v in enumerate(counts):
            buffer[i] = v
        return num_samples

    def task_stop(self, task: int) -> None:
        self._call("task_stop", task=task)

    def task_delete(self, task: int) -> None:
        self._call("task_delete", task=task)
        self._tasks.pop(task, None)

    def task_stop_all(self) -> None:
        self._call("task_stop_all")

    # -- watchdog -------------------------------------------------------------------------------
    def watchdog_set_analog_expiration_state(
        self, channels: Any, num_channels: int, buffer: Any
    ) -> None:
        ch = self._channels(channels, num_channels, self._ao, QERR_INVALID_ANALOG_OUTPUT_CHANNEL)
        self._call(
            "watchdog_set_analog_expiration_state",
            channels=ch, volts=_doubles(buffer, num_channels, "buffer"),
        )  # fmt: skip

    def watchdog_start(self, timeout: float) -> None:
        self._call("watchdog_start", timeout=timeout)

    def watchdog_reload(self) -> bool:
        return bool(self._call("watchdog_reload")["reloaded"])

    def watchdog_is_expired(self) -> bool:
        return bool(self._call("watchdog_is_expired")["expired"])

    def watchdog_stop(self) -> None:
        self._call("watchdog_stop")

    def watchdog_clear(self) -> None:
        self._call("watchdog_clear")
