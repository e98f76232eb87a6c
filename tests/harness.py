"""Multi-process test harness: the test run's own network namespace (tools.netns), the
device simulator as a process and the protocol client (tools.devclient), and the
service as a process."""

import subprocess
import sys
import time

from heli_hil.tools.devclient import Client, DeviceProcess, die_with_parent, fresh_bus_spec
from heli_hil.tools.netns import network_namespace

__all__ = [
    "WAIT_S",
    "Client",
    "DeviceProcess",
    "fresh_bus_spec",
    "hil",
    "network_namespace",
    "wait_until",
]

WAIT_S = 30.0  # generous bound for conditions to appear on a loaded 2-core machine


def hil(bus: str, *args: str, **kw) -> subprocess.Popen:
    """`heli-hil --bus BUS ARGS...` as a child process (text pipes)."""
    cmd = [sys.executable, "-m", "heli_hil", "--bus", bus, *args]
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=die_with_parent, **kw,
    )  # fmt: skip


def wait_until(pred, what: str, timeout: float = WAIT_S):
    """The first truthy value of pred(), polled; TimeoutError naming `what`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    raise TimeoutError(what)
