"""Run a Device on a bus: in real time (the device's own clock, with configurable
latency, jitter and drift) or in lockstep (one control period per command).

A control socket (Unix stream, one JSON object per line) lets tests and users inject
faults, read the device's state and stop it while it runs: see `device_sim.cli`.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import json
import os
import queue
import socket
import stat
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import can
import numpy as np

from heli_hil.bus import Pending, is_own_echo, received_ago
from heli_hil.config import DeviceConfig, TimingConfig
from heli_hil.device_sim.device import Device
from heli_hil.device_sim.faults import FaultError, parse_fault
from heli_hil.errors import HeliError
from heli_hil.protocol import DEVICE_TX

RECV_SLICE_S = 0.02  # longest wait in one recv or sleep, so control requests are served promptly


class DeviceClock:
    """Monotonic seconds since start, running fast or slow by `drift_ppm`."""

    def __init__(self, drift_ppm: float):
        self._t0 = time.monotonic()
        self._rate = 1.0 + drift_ppm * 1e-6

    @property
    def origin(self) -> float:
        """time.monotonic() at device time 0 (the clock is shared by processes on a host)."""
        return self._t0

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self._rate

    def wall(self, device_t: float) -> float:
        """Seconds from now until device time `device_t`."""
        return (device_t - self.now()) / self._rate


class SendDelay:
    """Sample-to-send delay: a constant latency plus seeded jitter (never negative)."""

    def __init__(self, t: TimingConfig):
        self._lat, self._kind, self._scale = t.latency_s, t.jitter, t.jitter_scale_s
        self._rng = np.random.default_rng(t.seed)

    def __call__(self) -> float:
        s, r = self._scale, self._rng
        if self._kind == "none" or s == 0.0:
            j = 0.0
        elif self._kind == "normal":
            j = abs(r.normal(0.0, s))
        elif self._kind == "uniform":
            j = r.uniform(0.0, 2.0 * s)
        else:
            j = r.exponential(s)
        return self._lat + float(j)


# how long a control request waits for the device loop to answer: 5 s, or longer where
# HELI_READY_TIMEOUT_S says the machine is slow (the emulated kernel-CAN guest sets 600)
ANSWER_TIMEOUT_S = max(5.0, float(os.environ.get("HELI_READY_TIMEOUT_S", "5")))


class SocketHeld(HeliError):
    """Another device answers on the control socket's path."""


def _answers(path: Path) -> bool:
    """Someone listens on the Unix socket at `path`. A socket there that refuses the
    connection is a dead device's leftover; any other failure (no such file, a path
    too long, no permission) is for bind to report."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(1.0)
        try:
            s.connect(str(path))
        except (BlockingIOError, TimeoutError):
            return True  # a live device with a full backlog
        except OSError:
            return False
    return True


class ControlServer:
    """JSON-lines requests on a Unix socket, answered by the device loop's thread.
    It refuses a path another device listens on (SocketHeld), replaces a dead
    device's leftover socket, and on close removes only the socket it made."""

    def __init__(self, path: Path):
        self.path = path
        if _answers(path):
            raise SocketHeld(
                f"another device holds the control socket {path} (heli-devsim status "
                f"--control {path} shows it); stop that one, or give this one --control"
            )
        with contextlib.suppress(FileNotFoundError):
            if stat.S_ISSOCK(path.stat().st_mode):  # anything else: bind says it is there
                path.unlink()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(str(path))
        self._made = _identity(path)
        self._sock.listen(4)
        # appended by this server's thread, taken by the device loop (deque: thread-safe,
        # and free to look at when empty, as it is nearly always)
        self.requests: deque[tuple[dict[str, Any], queue.Queue[dict[str, Any]]]] = deque()
        self._thread = threading.Thread(target=self._serve, name="devsim-control", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            with conn:
                try:
                    line = conn.makefile("r").readline()
                    if not line:  # closed unasked: a device probing whether this one lives
                        continue
                    req = json.loads(line)
                    if not isinstance(req, dict):
                        raise ValueError("request must be a JSON object")
                except (ValueError, OSError) as exc:
                    refusal = json.dumps({"ok": False, "error": f"bad request: {exc}"})
                    with contextlib.suppress(OSError):  # the asker may have gone
                        conn.sendall((refusal + "\n").encode())
                    continue
                reply: queue.Queue[dict[str, Any]] = queue.Queue(maxsize=1)
                self.requests.append((req, reply))
                try:
                    answer = reply.get(timeout=ANSWER_TIMEOUT_S)
                except queue.Empty:
                    answer = {"ok": False, "error": "device did not answer"}
                with contextlib.suppress(OSError):
                    conn.sendall((json.dumps(answer) + "\n").encode())

    def close(self) -> None:
        self._sock.close()
        with contextlib.suppress(FileNotFoundError):
            if _identity(self.path) == self._made:  # not another device's, made since
                self.path.unlink()


def _identity(path: Path) -> tuple[int, int]:
    """(device, inode) of the file at `path`."""
    st = path.stat()
    return st.st_dev, st.st_ino


# what a CAN controller reports for a form error on the bus (<linux/can/error.h>):
# class CAN_ERR_PROT | CAN_ERR_BUSERROR, data[2] CAN_ERR_PROT_FORM. The kernel hands an
# error frame only to sockets that asked for one of its classes, so the class is not 0.
BUS_ERROR_FRAME = can.Message(
    is_error_frame=True, arbitration_id=0x008 | 0x080, is_extended_id=False,
    data=bytes([0, 0, 0x02, 0, 0, 0, 0, 0]),
)  # fmt: skip


def control_request(path: Path, request: dict[str, Any], timeout: float = 5.0) -> dict[str, Any]:
    """Send one request to a running device's control socket and return its answer."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(str(path))
        s.sendall((json.dumps(request) + "\n").encode())
        return json.loads(s.makefile("r").readline())


class Runner:
    """The loop around a Device: frames in and out, timing, faults on the bus, control."""

    def __init__(
        self,
        device: Device,
        bus: can.BusABC,
        cfg: DeviceConfig,
        control: ControlServer | None = None,
    ):
        self.dev, self.bus, self.cfg, self.control = device, bus, cfg, control
        self.stop = threading.Event()
        self._clock = DeviceClock(cfg.timing.clock_drift_ppm)
        self._delay = SendDelay(cfg.timing)
        self._tx: list[tuple[float, int, can.Message]] = []  # (device time to send, n, msg)
        self._rx: list[tuple[float, int, can.Message]] = []  # frames held by a 'delay' fault
        self._n = itertools.count()
        self._held: dict[str, can.Message] = {}  # per direction, held back by 'reorder'
        self._hb = 0
        self._last_status: tuple[Any, ...] | None = None
        for spec in cfg.faults:
            device.faults.add(parse_fault(spec), 0.0)

    # -- control ----------------------------------------------------------------------
    def _serve_control(self, now: float) -> None:
        if self.control is None:
            return
        requests = self.control.requests
        while requests:
            req, reply = requests.popleft()
            reply.put(self._answer(req, now))

    def _answer(self, req: dict[str, Any], now: float) -> dict[str, Any]:
        op = req.get("op")
        if op == "status":
            return {
                "ok": True,
                "clock_origin_monotonic": self._clock.origin,
                **self.dev.summary(now),
            }
        if op == "commands":  # a copy: the control thread serialises it, not this loop
            return {"ok": True, "commands": list(self.dev.command_log)}
        if op == "fault":
            try:
                self.dev.faults.add(parse_fault(req.get("fault", {})), now)
            except FaultError as exc:
                return {"ok": False, "error": str(exc)}
            return {"ok": True, "faults": self.dev.faults.describe(now)}
        if op == "clear_faults":
            self.dev.faults.clear()
            return {"ok": True}
        if op == "stop":
            self.stop.set()
            return {"ok": True}
        return {
            "ok": False,
            "error": f"unknown op {op!r} (status, commands, fault, clear_faults, stop)",
        }

    # -- bus in and out, with bus faults ---------------------------------------------
    def _through_faults(self, msg: can.Message, now: float, way: str) -> list[can.Message]:
        """The frames that get through the drop, reorder and duplicate faults in force,
        in order; `way` ('tx' or 'rx') keeps each direction's held-back frame apart."""
        f = self.dev.faults
        if f.idle and not self._held:
            return [msg]
        if (d := f.bus("drop", now)) and f.chance(d.probability):
            self.dev.dropped_count += 1
            return []
        if (d := f.bus("reorder", now)) and way not in self._held and f.chance(d.probability):
            self._held[way] = msg
            return []
        out = [msg]
        if (held := self._held.pop(way, None)) is not None:
            out.append(held)
        if (d := f.bus("duplicate", now)) and f.chance(d.probability):
            out.append(msg)
        return out

    def _send(self, msg: can.Message, now: float) -> None:
        for m in self._through_faults(msg, now, "tx"):
            with contextlib.suppress(can.CanError):
                self.bus.send(m)

    def _queue_tx(self, msg: can.Message, at: float) -> None:
        d = None if self.dev.faults.idle else self.dev.faults.bus("delay", at)
        heapq.heappush(self._tx, (at + (d.delay_s if d else 0.0), next(self._n), msg))

    def _receive(self, msg: can.Message, now: float) -> bool:
        """Apply rx bus faults, then hand the frame to the device; True for a command.
        A delay needs a clock that runs: in lockstep (stepped time) it does nothing."""
        if not self.dev.lockstep and (d := self.dev.faults.bus("delay", now)) is not None:
            heapq.heappush(self._rx, (now + d.delay_s, next(self._n), msg))
            return False
        stepped = False
        host = time.monotonic()
        for m in self._through_faults(msg, now, "rx"):
            stepped |= self.dev.handle(m, now, host)
        return stepped

    def _status_if_changed(self, now: float, force: bool = False) -> None:
        """A status frame when asked, when a session request waits for its answer, or
        when a flag, the fault state or the session changed."""
        dev = self.dev
        key = dev.status_key(now)
        if force or dev.status_due or key != self._last_status:
            self._last_status, dev.status_due = key, False
            self._send(dev.status(now), now)

    # -- real time ----------------------------------------------------------------------
    def _arrival(self, msg: can.Message) -> float:
        """The device time `msg` arrived, from its receive timestamp (kernel time on
        socketcan and udp_multicast), never before the physics already integrated. Its
        age and the device clock are read together, as the frame is taken: against the
        clock read before the drain, a stall of this process in between would date every
        frame it took that much early, and the watchdog would expire on commands that
        came in time."""
        ago = received_ago(msg)
        now = self._clock.now()
        if ago is None:  # no usable timestamp: take it as it comes
            return now
        return max(self.dev.t, now - ago)

    def _samples_until(self, t: float, k: int, enc_dt: float) -> int:
        """Take the encoder samples due up to device time t; returns the next index."""
        dev = self.dev
        while k * enc_dt <= t:
            t_k = k * enc_dt
            dev.check_watchdog(t_k)
            self._queue_tx(dev.sample(t_k), t_k + self._delay())
            k += 1
        return k

    def run_realtime(self, duration: float | None = None) -> None:
        """Sample at the encoder rate on the device clock until stopped. The loop sleeps
        to the next thing due (a sample, a delayed frame, status, heartbeat, the
        watchdog) and takes the frames that arrived meanwhile in their arrival order,
        each at its arrival time (its receive timestamp): the physics and the samples
        are those of a board that took every frame the instant it came."""
        c, dev, clock, pending = self.cfg, self.dev, self._clock, Pending(self.bus)
        enc_dt, st_dt, hb_dt = 1 / c.encoder_rate_hz, 1 / c.status_rate_hz, 1 / c.heartbeat_rate_hz
        k, next_status, next_hb, next_err = 0, 0.0, 0.0, 0.0
        while not self.stop.is_set():
            now = clock.now()
            if duration is not None and now >= duration:
                break
            frames = [
                (self._arrival(msg), msg)
                for msg in pending()  # its own frames come back on udp_multicast: no news
                if not is_own_echo(msg, DEVICE_TX)
            ]
            if frames:
                # in time order: samples and the watchdog up to each frame's arrival,
                # then the frame itself, as a board sees it (even when this process ran
                # late)
                for arrival, m in sorted(frames, key=lambda f: f[0]):
                    k = self._samples_until(arrival, k, enc_dt)
                    dev.check_watchdog(arrival)
                    dev.advance(arrival)
                    self._receive(m, arrival)
            k = self._samples_until(now, k, enc_dt)
            dev.check_watchdog(now)
            while self._rx and self._rx[0][0] <= now:
                dev.handle(heapq.heappop(self._rx)[2], now, time.monotonic())
            self._status_if_changed(now)
            if now >= next_status:
                self._status_if_changed(now, force=True)
                next_status += st_dt
            if now >= next_hb:
                self._send(dev.heartbeat(now, self._hb), now)
                self._hb += 1
                next_hb += hb_dt
            if (e := dev.faults.bus("error_frames", now)) and now >= next_err:
                self._send(BUS_ERROR_FRAME, now)
                next_err = now + 1.0 / e.rate_hz
            while self._tx and self._tx[0][0] <= now:
                self._send(heapq.heappop(self._tx)[2], now)
            self._serve_control(now)
            due = min(k * enc_dt, next_status, next_hb)
            if self._tx:
                due = min(due, self._tx[0][0])
            if self._rx:
                due = min(due, self._rx[0][0])
            if (wd := dev.watchdog_deadline()) is not None:
                due = min(due, wd)
            wait = min(clock.wall(due), RECV_SLICE_S)
            if wait > 0.0:
                time.sleep(wait)

    # -- lockstep -------------------------------------------------------------------------
    def run_lockstep(self, duration: float | None = None) -> None:
        """Advance exactly one control period per valid command and answer with the
        sample for the new time; the first sample goes out when the service enables.
        Status goes out at its rate on the device clock (deterministic, as in real time),
        and at the heartbeat's on the host clock while it is not stepping (so an idle
        device is still heard). The
        watchdog runs on the host clock (`device.lockstep_watchdog_s`)."""
        dev = self.dev
        dev.lockstep = True
        period = dev.period
        hb_dt, st_dt = 1 / self.cfg.heartbeat_rate_hz, 1 / self.cfg.status_rate_hz
        next_hb, next_status = time.monotonic(), 0.0
        idle_t = dev.t  # device time at the last heartbeat
        while not self.stop.is_set():
            if duration is not None and dev.t >= duration - 1e-9:
                break
            msg = self.bus.recv(timeout=min(hb_dt, RECV_SLICE_S))
            if msg is not None:
                was_enabled = dev.enabled
                stepped = self._receive(msg, dev.t)
                if dev.enabled and not was_enabled:
                    self._send(dev.sample(dev.t), dev.t)
                if stepped:
                    dev.advance(dev.t + period)
                    self._send(dev.sample(dev.t), dev.t)
                    if dev.t >= next_status - 1e-9:  # the status rate on the device clock
                        self._status_if_changed(dev.t, force=True)
                        next_status = dev.t + st_dt
            dev.check_watchdog(dev.t, time.monotonic())
            self._status_if_changed(dev.t)
            if time.monotonic() >= next_hb:
                self._send(dev.heartbeat(dev.t, self._hb), dev.t)
                if dev.t == idle_t:  # not stepping: status on the host clock
                    self._status_if_changed(dev.t, force=True)
                idle_t = dev.t
                self._hb += 1
                next_hb += hb_dt
            self._serve_control(dev.t)


def default_control_path(bus_spec: str) -> Path:
    """Where a device on `bus_spec` listens for control requests by default: one path
    per bus and network namespace (the inode of /proc/self/ns/net), since the same bus
    spec names a different bus in each namespace while the file system is shared."""
    safe = "".join(ch if ch.isalnum() else "_" for ch in bus_spec)
    base = Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir())  # TMPDIR too
    try:
        net = f"-net{os.stat('/proc/self/ns/net').st_ino}"
    except OSError:  # no network namespaces here (not Linux): one per bus
        net = ""
    return base / f"heli-devsim-{safe}{net}.sock"
