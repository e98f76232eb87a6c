"""The CAN protocol between the service and the device: frames defined in heli.dbc,
encoded and decoded by cantools. See docs/protocol.md."""

from heli_hil.protocol.codec import (
    CMD,
    CTRL,
    DEVICE_TX,
    ENC,
    HEARTBEAT,
    SERVICE_TX,
    STATUS,
    FrameError,
    Request,
    SeqTracker,
    decode,
    encode,
)

__all__ = [
    "CMD",
    "CTRL",
    "DEVICE_TX",
    "ENC",
    "HEARTBEAT",
    "SERVICE_TX",
    "STATUS",
    "FrameError",
    "Request",
    "SeqTracker",
    "decode",
    "encode",
]
