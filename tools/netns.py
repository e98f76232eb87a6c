"""A network namespace of the caller's own, for udp_multicast between processes.

udp_multicast stays on this namespace's loopback (and python-can's hop limit is 0 as
well): nothing leaves the machine. The calling process moves itself in with setns(2),
so every socket it opens afterwards, and every process it starts, lives there.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import socket
import subprocess
from collections.abc import Iterator

CLONE_NEWNET = 0x40000000


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@contextlib.contextmanager
def network_namespace() -> Iterator[str | None]:
    """Enter a fresh namespace with multicast on loopback; yields its name, or None with
    the reason printed when this machine cannot make one (not root, no iproute2)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        yield None
        return
    name = f"hh-test-{os.getpid()}"
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    if not _made(name):
        yield None
        return
    home = os.open("/proc/self/ns/net", os.O_RDONLY)
    target = os.open(f"/var/run/netns/{name}", os.O_RDONLY)
    try:
        if libc.setns(target, CLONE_NEWNET) != 0:
            yield None
            return
        yield name
    finally:
        libc.setns(home, CLONE_NEWNET)
        os.close(home)
        os.close(target)
        with contextlib.suppress(subprocess.CalledProcessError):
            _ip("netns", "del", name)


def _made(name: str) -> bool:
    """Make namespace `name` with multicast on loopback; False (and none left) if not."""
    try:
        _ip("netns", "add", name)
        _ip("-n", name, "link", "set", "lo", "up", "multicast", "on")
        _ip("-n", name, "route", "add", "224.0.0.0/4", "dev", "lo")
    except (subprocess.CalledProcessError, OSError):
        with contextlib.suppress(subprocess.CalledProcessError, OSError):
            _ip("netns", "del", name)
        return False
    return True


@contextlib.contextmanager
def another_namespace(suffix: str) -> Iterator[list[str]]:
    """A second namespace like `network_namespace`'s, not entered: yields the command
    prefix that runs a process in it (`ip netns exec NAME`), and deletes it after.
    Needs root, as `network_namespace` does (RuntimeError otherwise)."""
    name = f"hh-test-{os.getpid()}-{suffix}"
    if not _made(name):
        raise RuntimeError(f"cannot make the network namespace {name}")
    try:
        yield ["ip", "netns", "exec", name]
    finally:
        with contextlib.suppress(subprocess.CalledProcessError):
            _ip("netns", "del", name)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (for the Zenoh endpoints of tests and benchmarks)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
