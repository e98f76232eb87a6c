"""Encode and decode the frames of heli.dbc, and check what arrives.

cantools packs and unpacks every frame; this module adds what a DBC cannot say: that a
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

DBC_PATH = Path(__file__).with_name("heli.dbc")
DB = cantools.database.load_file(DBC_PATH)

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


class FrameError(HeliError, ValueError):
    """A frame that must be rejected (and counted), with the reason."""


def encode(frame_id: int, signals: dict[str, Any]) -> can.Message:
    """A python-can message for `frame_id`; cantools refuses out-of-range values."""
    m = DB.get_message_by_frame_id(frame_id)
    data = m.encode(signals, strict=True)
    return can.Message(
        arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=m.is_fd,
        bitrate_switch=m.is_fd,
    )  # fmt: skip


def decode(msg: can.Message, accept: frozenset[int]) -> dict[str, Any]:
    """The signals of `msg` if it is a well-formed frame with an id in `accept`;
    FrameError otherwise."""
    if msg.is_error_frame:
        raise FrameError("error frame")
    if msg.is_extended_id or msg.arbitration_id not in accept:
        raise FrameError(f"unexpected frame id 0x{msg.arbitration_id:x}")
    m = DB.get_message_by_frame_id(msg.arbitration_id)
    if len(msg.data) != m.length:
        raise FrameError(f"{m.name}: {len(msg.data)} bytes, expected {m.length}")
    try:
        values = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
    except Exception as exc:  # cantools raises several types for malformed data
        raise FrameError(f"{m.name}: undecodable ({exc})") from None
    for sig in m.signals:
        v = values[sig.name]
        lo, hi = sig.minimum, sig.maximum
        if (lo is not None and v < lo - 1e-9) or (hi is not None and v > hi + 1e-9):
            raise FrameError(f"{m.name}.{sig.name} = {v} outside [{lo}, {hi}]")
    return values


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
