"""Multi-process test harness: the test run's own network namespace (tools.netns), the
device simulator as a process and the protocol client (tools.devclient), and the
service as a process."""

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from heli_hil.config import load_config
from heli_hil.controllers.base import Controller
from heli_hil.metrics import j_iae
from heli_hil.tools.devclient import Client, DeviceProcess, die_with_parent, fresh_bus_spec
from heli_hil.tools.netns import free_port, network_namespace
from heli_hil.tools.simulate import simulate

__all__ = [
    "TOLERANT",
    "WAIT_S",
    "Client",
    "DeviceProcess",
    "NaNAfter",
    "assert_device_safe",
    "free_port",
    "fresh_bus_spec",
    "heli_hil",
    "hil",
    "jiae_against_offline",
    "network_namespace",
    "wait_until",
]

WAIT_S = 30.0  # generous bound for conditions to appear on a loaded 2-core machine


def heli_hil(*args: str, **kw) -> subprocess.Popen:
    """`heli-hil ARGS...` as a child process (text pipes) that dies with this one."""
    return subprocess.Popen(
        [sys.executable, "-m", "heli_hil", *args], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, preexec_fn=die_with_parent, **kw,
    )  # fmt: skip


def hil(bus: str, *args: str, **kw) -> subprocess.Popen:
    """`heli-hil --bus BUS ARGS...` (the can backend)."""
    return heli_hil("--bus", bus, *args, **kw)


# limits that ride out the scheduling stalls of a shared 2-vCPU VM (see the file), for
# the tests whose subject is not the watchdogs themselves
TOLERANT = str(Path(__file__).parent / "data" / "tolerant.yaml")


class NaNAfter(Controller):
    """A controller with a bug: fine for `n` steps, then NaN."""

    name = "nan_after"

    def __init__(self, inner: Controller, n: int):
        self.inner, self.n, self.k = inner, n, 0

    def reset(self) -> None:
        self.inner.reset()

    def step(self, t, y, ref, u_prev):
        self.k += 1
        return (math.nan, 0.0) if self.k > self.n else self.inner.step(t, y, ref, u_prev)


def assert_device_safe(dev) -> dict:
    """The device took the disarm: disabled (waited for) and 0 V applied."""
    st = wait_until(lambda: (s := dev.ask("status")) and not s["enabled"] and s, "still enabled")
    assert st["motor_v"] == [0.0, 0.0], st
    return st


def children_of(pid):
    """PIDs whose parent is `pid` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def wait_until(pred, what: str, timeout: float = WAIT_S):
    """The first truthy value of pred(), polled; TimeoutError naming `what`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    raise TimeoutError(what)


def jiae_against_offline(
    log: Path, controller: str, reference: str, scenario: str, config: Path | None = None
) -> tuple[float, float, int]:
    """J_IAE of a flight's CSV log, J_IAE of the offline simulation of the same cycles,
    and how many cycles the flight missed. A cycle missing from the log's k column (the
    loop overran on this VM) holds its volts offline too, so the comparison is of the
    chain (transport, backend, service, controller), not of the machine's timing."""
    t = np.genfromtxt(log, delimiter=",", names=True)
    k = t["k"].astype(int)
    skipped = set(range(int(k[-1]) + 1)) - set(k.tolist())
    run = simulate(load_config(config), controller, reference, scenario,
                   duration=float(t["t"][-1]), skipped=skipped)  # fmt: skip
    d = run.data
    j_sim = j_iae(run.t, d["theta"] - d["theta_ref"], d["psi"] - d["psi_ref"])
    j_hil = j_iae(t["t"], t["theta"] - t["theta_ref"], t["psi"] - t["psi_ref"])
    return j_hil, j_sim, len(skipped)
