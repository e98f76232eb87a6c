"""One `--bus` spec for every tool, opened as a python-can bus.

    vcan0, can0, vcanN, canN      socketcan (Linux)
    udp_multicast[:GROUP]         python-can's host-local multicast bus (hop limit 0)
    virtual[:NAME]                python-can's in-process bus
    INTERFACE:CHANNEL             any interface python-can knows
    default                       python-can's own config file and CAN_* variables

Every bus is opened for CAN FD; a SocketCAN interface must have the CAN FD MTU (72).
udp_multicast also delivers a bus's own frames back to it; `is_own_echo` recognises
them, since every frame id of the protocol has one sender. An endpoint that sends the
ids `own` passes them (`own=` ids): on udp_multicast a socket filter in the kernel then
drops those frames (not error frames) before they are queued, so the echo costs it
nothing; `is_own_echo` stays the check everywhere else. An endpoint may pass receive
filters (`receive=` ids): on SocketCAN the kernel drops other frames before they wake
the reader and error frames still arrive; elsewhere python-can drops every frame the
filters do not pass, error frames included.
"""

from __future__ import annotations

import contextlib
import ctypes
import re
import select
import socket
import struct
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message

from heli_hil.errors import HeliError

DEFAULT_GROUP = "239.74.163.2"  # python-can's IPv4 default group for udp_multicast
VCAN_HELP = (
    "create it with: sudo modprobe vcan && sudo ip link add dev {ch} type vcan && "
    "sudo ip link set {ch} mtu 72 up (or use --bus udp_multicast)"
)
CAN_FD_UP = "sudo ip link set {ch} up type can bitrate 1000000 dbitrate 5000000 fd on"
CAN_HELP = (  # a real adapter: never suggest faking it with a vcan of the same name
    "{ch} is a real CAN interface: plug in the adapter and bring it up for CAN FD, e.g. "
    + CAN_FD_UP
    + " (or use --bus vcan0 or --bus udp_multicast for the simulator)"
)


class BusError(HeliError, RuntimeError):
    """A bus that cannot be opened, with what to do about it in one line."""


def parse_spec(spec: str) -> dict[str, object]:
    """python-can keyword arguments for a --bus spec."""
    spec = spec.strip()
    if not spec:
        raise BusError("empty --bus spec (try vcan0, udp_multicast or virtual)")
    if spec == "default":
        return {}
    if re.fullmatch(r"v?can\d+", spec):
        return {"interface": "socketcan", "channel": spec}
    name, _, channel = spec.partition(":")
    if name == "udp_multicast":
        return {"interface": "udp_multicast", "channel": channel or DEFAULT_GROUP, "hop_limit": 0}
    if name == "virtual":
        return {"interface": "virtual", "channel": channel or "heli"}
    if name in can.interfaces.VALID_INTERFACES:
        if not channel:
            raise BusError(f"--bus {spec}: give the channel as {name}:CHANNEL")
        return {"interface": name, "channel": channel}
    known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
    raise BusError(f"--bus {spec}: unknown interface '{name}' (python-can knows: {known})")


def received_ago(msg: can.Message) -> float | None:
    """Seconds since `msg` was received, from its receive timestamp (the kernel's, wall
    clock, on socketcan and udp_multicast); None without a usable one (not within the
    last second)."""
    ago = time.time() - msg.timestamp
    return ago if 0.0 <= ago < 1.0 else None


def is_own_echo(msg: can.Message, own_tx: frozenset[int]) -> bool:
    """True for a frame with an id this endpoint sends itself (udp_multicast's echo)."""
    return not msg.is_error_frame and msg.arbitration_id in own_tx


class Pending:
    """Every frame waiting on a bus, without blocking: `for msg in pending():`. Where the
    bus has a file descriptor (python-can's `fileno`, as its Notifier uses it), a poll of
    it tells whether a frame waits, so that an empty bus costs one select instead of a
    pass through python-can's receive path; other buses are read until `recv` says none."""

    def __init__(self, bus: can.BusABC):
        self._recv = bus.recv
        try:
            fd = bus.fileno()
        except (NotImplementedError, OSError, AttributeError):
            fd = -1
        self._fds = [fd] if isinstance(fd, int) and fd >= 0 else None

    def __call__(self) -> Iterator[can.Message]:
        recv, fds = self._recv, self._fds
        if fds is None:
            while (msg := recv(timeout=0.0)) is not None:
                yield msg
            return
        while select.select(fds, (), (), 0.0)[0]:
            msg = recv(timeout=0.0)  # None: a frame the bus's filters dropped
            if msg is not None:
                yield msg


CANFD_MTU = 72  # sizeof(struct canfd_frame), <linux/can.h>


def _check_mtu(channel: str) -> None:
    """A SocketCAN interface with the classic MTU (16) accepts the socket but refuses
    every CAN FD frame at send: refuse it at open, saying how to fix it."""
    try:
        mtu = int(Path(f"/sys/class/net/{channel}/mtu").read_text())
    except (OSError, ValueError):
        return  # no such interface: python-can's own error says so
    if mtu < CANFD_MTU:
        fix = (
            f"sudo ip link set {channel} down && sudo ip link set {channel} mtu 72 up"
            if channel.startswith("vcan")
            else f"sudo ip link set {channel} down && " + CAN_FD_UP.format(ch=channel)
        )
        raise BusError(
            f"cannot open bus '{channel}': its MTU is {mtu}, CAN FD needs {CANFD_MTU}: {fix}"
        )


def receive_filters(ids: Iterable[int]) -> list[dict[str, int | bool]]:
    """python-can filters passing exactly these standard (11-bit) ids."""
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(ids)]


IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # Linux <linux/in.h>


def _own_group_only(bus: can.BusABC) -> None:
    """python-can binds every udp_multicast bus to ('', port): by Linux's default
    (IP_MULTICAST_ALL) it then receives every group any socket on the host joined on
    that port, so two buses on different groups would hear each other. Off: a bus hears
    its own group only."""
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if isinstance(sock, socket.socket) and sock.family == socket.AF_INET:
        sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)


SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)  # <asm-generic/socket.h>
UDP_HEADER = 8  # a UDP socket's filter sees the datagram from its UDP header on
BPF_LD_W_ABS, BPF_LD_B_ABS, BPF_JEQ_K, BPF_RET_K = 0x20, 0x30, 0x15, 0x06  # <linux/filter.h>
_ID_KEY, _ERROR_KEY = b"\xaearbitration_id", b"\xaeis_error_frame"  # msgpack fixstr 14


def echo_filter(own: Iterable[int]) -> list[tuple[int, int, int, int]] | None:
    """A classic BPF program (code, jt, jf, k) that drops udp_multicast datagrams of a
    data frame with an id in `own`, and accepts every other. Generated from python-can's
    own `pack_message`: a frame's id and the bytes after it sit at a fixed place of its
    msgpack map, and so does its error flag; None when the packing does not have that
    shape (another python-can), so that nothing is ever dropped by mistake."""
    prog: list[tuple[int, int, int, int]] = []
    at: int | None = None
    for fid in sorted(own):
        frame = pack_message(can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True))
        error = pack_message(
            can.Message(arbitration_id=fid, is_extended_id=False, is_fd=True, is_error_frame=True)
        )
        i = frame.find(_ID_KEY) + len(_ID_KEY)
        e = frame.find(_ERROR_KEY) + len(_ERROR_KEY)
        diff = [j for j, (a, b) in enumerate(zip(frame, error, strict=True)) if a != b]
        if min(i, e) < len(_ID_KEY) or (at is not None and at != i) or diff != [e]:
            return None
        at = i
        word = int.from_bytes(frame[i : i + 4], "big")  # the id, then the next key's start
        prog += [
            (BPF_JEQ_K, 0, 4, word),
            (BPF_LD_B_ABS, 0, 0, UDP_HEADER + e),
            (BPF_JEQ_K, 0, 1, frame[e]),  # not an error frame: our own echo
            (BPF_RET_K, 0, 0, 0),
            (BPF_RET_K, 0, 0, 0xFFFFFFFF),
        ]
    if at is None:
        return None
    return [(BPF_LD_W_ABS, 0, 0, UDP_HEADER + at), *prog, (BPF_RET_K, 0, 0, 0xFFFFFFFF)]


def _drop_own_echo(bus: can.BusABC, own: Iterable[int]) -> None:
    """Attach `echo_filter(own)` to a udp_multicast bus's socket where it can be (not
    without such a socket, for another packing, or on a kernel without socket filters:
    then `is_own_echo` alone skips the echo)."""
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    prog = echo_filter(own)
    if not isinstance(sock, socket.socket) or prog is None:
        return
    code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *op) for op in prog))
    fprog = struct.pack("HP", len(prog), ctypes.addressof(code))  # struct sock_fprog
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)


def rehearse_send(bus: can.BusABC, msg: can.Message) -> None:
    """What `bus.send(msg)` does before its socket call, without sending: on
    udp_multicast python-can's own packing (`pack_message`, which its send calls); on a
    bus whose send has no such step, nothing. A send rehearsed just before the real one
    finds its code and data in the caches."""
    if isinstance(bus, UdpMulticastBus):
        pack_message(msg)


def open_bus(
    spec: str, receive: Iterable[int] | None = None, own: Iterable[int] | None = None
) -> can.BusABC:
    """Open the bus `spec` for CAN FD, hearing only the ids `receive` if given (see
    the module's docstring for error frames) and, on udp_multicast, not the echo of the
    ids `own` it sends itself; a BusError says what to do when it fails."""
    kwargs = parse_spec(spec)
    if kwargs.get("interface") == "socketcan":
        _check_mtu(str(kwargs["channel"]))
    if receive is not None:
        kwargs["can_filters"] = receive_filters(receive)
    try:
        bus = can.Bus(fd=True, **kwargs)
        if kwargs.get("interface") == "udp_multicast":
            _own_group_only(bus)
            if own:
                _drop_own_echo(bus, own)
        return bus
    except (OSError, can.CanError, ValueError, ImportError, NotImplementedError) as exc:
        channel = kwargs.get("channel", spec)
        hint = ""
        if kwargs.get("interface") == "socketcan":
            help_ = VCAN_HELP if str(channel).startswith("vcan") else CAN_HELP
            hint = "; " + help_.format(ch=channel)
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise BusError(f"cannot open bus '{spec}': {detail}{hint}") from None
