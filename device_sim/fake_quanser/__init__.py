"""A FAKE of Quanser's HIL SDK for tests and for trying the `quanser` backend without a
board (docs/hardware.md). It is not the vendor's code and proves nothing about a real
board beyond the documented behaviour it copies (docs/hardware.md, *The vendor facts*).

Two parts: a board process (`heli-devsim quanser`, device_sim.fake_quanser.server) that
runs a simulated Q2-USB/Q8-USB with the helicopter wired to it, on its own clock and with
its own watchdog, so that it outlives a killed service as a board does; and a package
named `quanser` (in this folder, never on the real import path) whose
`quanser.hardware.HIL` talks to that process. Put FAKE_SDK_PATH on PYTHONPATH to use it.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

FAKE_SDK_PATH = Path(__file__).resolve().parent  # holds the fake `quanser` package
# error numbers of the SDK's list (quanser_errors), where the fake raises the same error
QERR_FUNCTION_NOT_SUPPORTED = 94
QERR_INVALID_TASK_HANDLE = 105
QERR_BOARD_NOT_FOUND = 108
QERR_INVALID_ANALOG_INPUT_CHANNEL = 121
QERR_BOARD_IN_USE = 109
QERR_BUFFER_OVERFLOW = 111
QERR_INVALID_BOARD_HANDLE = 113
QERR_INVALID_ENCODER_INPUT_CHANNEL = 124
QERR_INVALID_ANALOG_OUTPUT_CHANNEL = 133
QERR_INVALID_ANALOG_OUTPUT_RANGE = 398
QERR_INVALID_NUMBER_OF_SAMPLES_IN_BUFFER = 320
# not found in the stored SDK sources: the fake's own numbers
QERR_INVALID_ARGUMENT = 1  # a wrongly typed or short array
QERR_WATCHDOG_EXPIRED = 2  # I/O after the watchdog expired, until watchdog_clear
QERR_TASK_NOT_STARTED = 3  # a read from a task that was not started

BOARDS = {  # board type: (encoder inputs, analog in- and outputs, can set an expiration state)
    "q2_usb": (2, 2, True),
    "q8_usb": (8, 8, True),
}


def socket_path(board_type: str, identifier: str) -> Path:
    """Where the fake board `board_type` number `identifier` listens."""
    base = Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir())
    return base / f"heli-fake-{board_type}-{identifier}.sock"


def code_of(name: str) -> int:
    """The error number of a QERR_ name (the fake's generic one for a name it lacks)."""
    return int(globals().get(name, QERR_INVALID_ARGUMENT))
