"""Encode and decode the frames of heli.dbc, and check what arrives.

cantools reads the DBC; the codecs that pack and unpack every frame are generated from
it at import (`structgen`: one struct call per frame, cantools' semantics, held to
cantools frame by frame in the tests). This module adds what a DBC cannot say: that a
frame must come from the right sender, with the right length and FD flag, with every
signal inside the range the DBC declares, and with a sequence counter that moves on.
"""

from __future__ import annotations

from enum import IntEnum
from pathlib import Path
from typing import Any

import can
import cantools

from heli_hil.errors import HeliError
from heli_hil.protocol.structgen import CodecError, FrameCodec, compile_message

DBC_PATH = Path(__file__).with_name("heli.dbc")
DB = cantools.database.load_file(DBC_PATH)
CODECS: dict[int, FrameCodec] = {m.frame_id: compile_message(m) for m in DB.messages}

CMD = DB.get_message_by_name("HELI_CMD").frame_id
CTRL = DB.get_message_by_name("HELI_CTRL").frame_id
ENC = DB.get_message_by_name("HELI_ENC").frame_id
STATUS = DB.get_message_by_name("HELI_STATUS").frame_id
HEARTBEAT = DB.get_message_by_name("HELI_HEARTBEAT").frame_id
SERVICE_TX = frozenset({CMD, CTRL})
DEVICE_TX = frozenset({ENC, STATUS, HEARTBEAT})
SEQ_MODULO = 1 << 16
COUNTER_MODULO = 1 << 32  # HELI_ENC.sample_counter and device_time_us


class Request(IntEnum):
    """HELI_CTRL request codes (VAL_ table of heli.dbc)."""

    CLEAR = 1
    ENABLE = 2
    DISABLE = 3
    ZERO_ENCODERS = 4
    OPEN = 5
    CLOSE = 6
    TRIP = 7  # latch as a watchdog trip does (0 V, refused until CLEAR): a remote E-stop


class FrameError(HeliError, ValueError):
    """A frame that must be rejected (and counted), with the reason."""


class EncodeError(HeliError, CodecError):
    """Signals that cannot make a frame (out of range, missing or unknown): a bug."""


def message(frame_id: int, data: bytes) -> can.Message:
    """The python-can message carrying `data` as frame `frame_id`."""
    fd = CODECS[frame_id].is_fd
    return can.Message(
        arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=fd, bitrate_switch=fd,
        check=False,
    )  # fmt: skip


def encode(frame_id: int, signals: dict[str, Any]) -> can.Message:
    """A python-can message for `frame_id` from every one of its signals, by name;
    EncodeError for a value out of its range, a missing or an unknown signal."""
    c = CODECS[frame_id]
    if set(signals) != set(c.names):
        unknown, missing = set(signals) - set(c.names), set(c.names) - set(signals)
        raise EncodeError(f"{c.name}: signals unknown {sorted(unknown)}, missing {sorted(missing)}")
    try:
        data = c.encode(**signals)
    except (ValueError, OverflowError, TypeError) as exc:
        raise EncodeError(f"{c.name}: {exc}") from None
    return message(frame_id, data)


def unpack(msg: can.Message, accept: frozenset[int]) -> Any:
    """The signals of `msg`, a named tuple in DBC order, if it is a well-formed frame
    with an id in `accept`; FrameError otherwise."""
    if msg.is_error_frame:
        raise FrameError("error frame")
    fid = msg.arbitration_id
    if msg.is_extended_id or fid not in accept:
        raise FrameError(f"unexpected frame id 0x{fid:x}")
    c = CODECS[fid]
    data = msg.data
    if len(data) != c.length:
        raise FrameError(f"{c.name}: {len(data)} bytes, expected {c.length}")
    try:
        return c.decode(data)
    except ValueError as exc:
        raise FrameError(str(exc)) from None


def decode(msg: can.Message, accept: frozenset[int]) -> dict[str, Any]:
    """`unpack` as a dict of signal names to values."""
    return unpack(msg, accept)._asdict()


def seq_reached(seq: int, target: int, modulo: int = SEQ_MODULO) -> bool:
    """True when the rolling counter `seq` is at or past `target` (modulo 2^16, or
    `modulo`: COUNTER_MODULO for the encoder's 32-bit sample counter)."""
    return (seq - target) % modulo < modulo // 2


def seq_lag(ahead: int, behind: int) -> int:
    """How many counts `behind` trails `ahead` (modulo 2^16; 0 when it does not)."""
    d = (ahead - behind) % SEQ_MODULO
    return d if d < SEQ_MODULO // 2 else 0


class SeqTracker:
    """Accepts a 16-bit rolling counter only when it moves forward (by less than half
    the modulo); stale and repeated values are refused. A session OPEN restarts it."""

    def __init__(self) -> None:
        self.last: int | None = None

    def restart(self, seq: int | None) -> None:
        """A fresh window: the next accepted value is anything after `seq`."""
        self.last = seq

    def accept(self, seq: int) -> bool:
        if self.last is not None and not 0 < (seq - self.last) % SEQ_MODULO < SEQ_MODULO // 2:
            return False
        self.last = seq
        return True
