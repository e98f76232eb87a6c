"""The CAN protocol between the service and the device: frames defined in heli.dbc,
encoded and decoded by cantools. See docs/protocol.md."""

from heli_hil.protocol.codec import (
    CMD,
    CTRL,
    DEVICE_TX,
    ENC,
    HEARTBEAT,
    SEQ_MODULO,
    SERVICE_TX,
    STATUS,
    FrameError,
    Request,
    SeqTracker,
    decode,
    encode,
    seq_lag,
    seq_reached,
)

__all__ = [
    "CMD",
    "CTRL",
    "DEVICE_TX",
    "ENC",
    "HEARTBEAT",
    "SEQ_MODULO",
    "SERVICE_TX",
    "STATUS",
    "FrameError",
    "Request",
    "SeqTracker",
    "decode",
    "encode",
    "seq_lag",
    "seq_reached",
]
