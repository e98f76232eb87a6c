"""The remote E-stop and the dead-man in flight (docs/estop.md): real heli-devsim and
heli-hil processes on udp_multicast in the test's namespace, real Zenoh sessions on
127.0.0.1 (the service's local peer, no router), the operators' certificates made by
tests/labcerts.py. What the rig did is read from the device's own command log."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import jsonschema
import pytest
import yaml

from heli_hil.lab import estop as E
from heli_hil.lab.certs import cert_path, key_path, make_lab
from heli_hil.telemetry import stream_schema
from heli_hil.tools.devclient import FakeBoardProcess, die_with_parent
from tests.harness import DeviceProcess, free_port, fresh_bus_spec, heli_hil, hil, wait_until
from tests.rigs import fresh_board_spec

PERIOD = 0.005
# from the put, Zenoh's delivery between two processes and the scheduling of a loaded
# 2-vCPU VM come on top of the 2 periods from the arrival (seen here under a load
# average of 12: 11.6 and 16.9 ms from the put)
PUT_MARGIN_S = 0.015
LAB: "LabDir"  # the module's lab (the fixture's)
REASONS = ("replayed", "wrong_rig", "bad_signature", "unknown_operator", "stale", "malformed")


@dataclass
class LabDir:
    """A lab directory as `heli-lab certs --out ROOT --operator alice --station desk1`
    writes it, and "alice" of another lab's CA (a forger)."""

    root: Path
    ca: Path
    alice: tuple[Path, Path]
    station: tuple[Path, Path]
    mallory: tuple[Path, Path]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    root, other = tmp_path_factory.mktemp("lab"), tmp_path_factory.mktemp("other")
    make_lab(root, [("operator", "alice"), ("station", "desk1")])
    make_lab(other, [("operator", "alice")])

    def pair(base, role, name):
        return cert_path(base, role, name), key_path(base, role, name)

    global LAB
    LAB = LabDir(root, root / "ca.pem", pair(root, "operator", "alice"),
                 pair(root, "station", "desk1"), pair(other, "operator", "alice"))  # fmt: skip
    return LAB


def service_config(tmp_path, lab, port, **extra):
    """A heli-hil config: estop on, trusting the lab's operators, Zenoh on `port`."""
    cfg = {
        "device": {"watchdog_timeout_s": 0.5},  # tests/data/tolerant.yaml's limits
        "service": {"stale_limit_s": 0.4, "rig": "rig1"},
        "telemetry": {"listen": [f"tcp/127.0.0.1:{port}"]},
        # the bucket lets the test's 6 bad E-stops at once through to the checks, and a
        # message signed before the service started (however slowly) is not yet stale
        "estop": {
            "enabled": True,
            "ca": str(lab.ca),
            "operators": [str(lab.root / "operators")],
            "burst": 10,
            "max_age_s": 120.0,
        },
    }
    cfg.update(extra)
    path = tmp_path / f"svc{port}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


STATION_PEER = """
import json, sys, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
s = zenoh.open(c)
out = lambda line: (sys.stdout.write(line + "\\n"), sys.stdout.flush())
s.declare_subscriber("heli/rig1/status", lambda smp: out(smp.payload.to_string()))
pub = s.declare_publisher("heli/rig1/estop")
out("ready")
for line in sys.stdin:  # a message to put, in hex: put once the intake is there
    while not pub.matching_status.matching:
        time.sleep(0.001)
    t = time.monotonic()
    pub.put(bytes.fromhex(line.strip()))
    out(f"put {t!r}")
"""


class Station:
    """A station's Zenoh peer on the service's port, as a process of this test's
    namespace (an in-process session would use Zenoh's threads, which may live in the
    namespace outside): the status stream as it prints it, and puts on the E-stop key."""

    def __init__(self, port):
        self.proc = subprocess.Popen(
            [sys.executable, "-c", STATION_PEER, f"tcp/127.0.0.1:{port}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            preexec_fn=die_with_parent,
        )  # fmt: skip
        assert self.proc.stdout.readline().strip() == "ready"
        self.status: list[dict] = []
        self.puts: list[float] = []
        self.invalid: list[str] = []  # status samples off the schema (none, or the test fails)
        self.schema = jsonschema.Draft202012Validator(stream_schema("status"))
        self.lock = threading.Lock()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stdout:
            with self.lock:
                if line.startswith("put "):
                    self.puts.append(float(line[4:]))
                    continue
                payload = json.loads(line)
                self.status.append(payload)
                self.invalid += [e.message for e in self.schema.iter_errors(payload)]

    def last(self):
        with self.lock:
            return self.status[-1] if self.status else {}

    def put(self, message: bytes) -> float:
        """Put `message` once the intake is subscribed; when it was put (monotonic)."""
        with self.lock:
            n = len(self.puts)
        self.proc.stdin.write(message.hex() + "\n")
        self.proc.stdin.flush()
        wait_until(lambda: len(self.puts) > n, "no E-stop intake to put to")
        with self.lock:
            return self.puts[n]

    def close(self):
        self.proc.kill()
        self.proc.wait()
        self.reader.join(timeout=10)
        assert not self.invalid, self.invalid[:3]
        assert self.status  # it heard the service


def signed(key_path, rig="rig1", operator="alice", at=None):
    return E.sign(E.Estop(rig, operator, E.timestamp_now(at), 1), E.load_signing_key(key_path))


def finish(proc, timeout=60):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def commands_after(dev, t):
    """Commands the device took after host time t (its command log: seq, device, host)."""
    return [c for c in dev.ask("commands")["commands"] if c[2] > t]


def refusals(station, captured):
    """Bad E-stops are refused, counted on the status stream, and the run flies on."""
    now = time.time()
    for m in (
        captured, signed(LAB.alice[1], rig="rig2"), signed(LAB.mallory[1]),
        signed(LAB.station[1], operator="desk1"), signed(LAB.alice[1], at=now - 600),
        b"HEST\x01 not an E-stop",
    ):  # fmt: skip
        station.put(m)
    refused = wait_until(
        lambda: all((r := station.last().get("estop", {}).get("refused", {})).get(x)
                    for x in REASONS) and r, "refusals never all counted",
    )  # fmt: skip
    assert refused == {**dict.fromkeys(E.REASONS, 0), **dict.fromkeys(REASONS, 1)}
    assert station.last()["state"] == "RUNNING"  # flies on


@pytest.mark.parametrize("realtime", [False, pytest.param(True, marks=pytest.mark.realtime)])
def test_an_operators_estop_stops_and_latches_and_bad_ones_are_refused(
    netns, tmp_path, lab, realtime
):
    """In lockstep, bad E-stops (replayed, re-targeted, forged, from a station, stale,
    malformed) are refused and counted, and the run flies on. Then, in lockstep and in
    real time, the operator's E-stop puts the rig at 0 V within 2 periods of its arrival
    (the device's log), ends the run FAULT `remote E-stop by alice` with exit 1, and
    latches the device: the next run is refused (real time) until --clear-watchdog, and
    that one (lockstep) is stopped by `heli-lab estop`."""
    lock = () if realtime else ("--lockstep",)
    port = free_port()
    cfg = service_config(tmp_path, lab, port)
    dev = DeviceProcess(fresh_bus_spec(), tmp_path, *lock, "--config", str(cfg))
    station = Station(port)
    try:
        captured = signed(lab.alice[1])  # signed before the run began: a replay
        proc = hil(dev.bus, "--controller", "ipd", "--config", str(cfg), "--duration", "600",
                   *lock)  # fmt: skip
        wait_until(lambda: station.last().get("state") == "RUNNING", "never RUNNING")
        if not realtime:  # the refusals once, where no clock is at stake
            refusals(station, captured)
            assert proc.poll() is None
        t_put = station.put(signed(lab.alice[1]))
        code, out, err = finish(proc)
        assert code == 1 and "FAULT (remote E-stop by alice at t=" in out, out + err
        assert "the device latched the stop: the next run needs --clear-watchdog" in out
        if not realtime:  # the summary says what it refused, by reason
            said = next(x for x in out.splitlines() if "E-stop: refused" in x)
            assert all(f"{r} " in said for r in REASONS), said
        st = dev.ask("status")
        assert st["watchdog_expired"] and not st["enabled"] and st["motor_v"] == [0.0, 0.0]
        arrived = wait_until(lambda: station.last().get("estop", {}).get("taken_monotonic_s"),
                             "the E-stop's arrival never reported")  # fmt: skip
        assert t_put < arrived
        if realtime:  # device time to the host's monotonic clock, shared by the processes
            zero_v = st["clock_origin_monotonic"] + st["expired_at_s"]
            print(f"0 V {(zero_v - arrived) * 1e3:.1f} ms after the arrival, "
                  f"{(zero_v - t_put) * 1e3:.1f} ms after the put")  # fmt: skip
            assert zero_v - arrived <= 2 * PERIOD
            assert zero_v - t_put <= 2 * PERIOD + PUT_MARGIN_S
        # lockstep and real time: at most 2 periods of commands after it arrived (the one
        # of the cycle it arrived in, and none of the next: the gate's)
        assert len(commands_after(dev, arrived)) <= 2, commands_after(dev, arrived)
        # the latch holds for the next session, until cleared the documented way
        if realtime:
            code, out, _ = finish(hil(dev.bus, "--controller", "ipd", "--config", str(cfg)))
            assert code == 1 and "watchdog is latched" in out and "--clear-watchdog" in out
            return
        proc = hil(dev.bus, "--controller", "ipd", "--config", str(cfg), "--duration", "600",
                   "--clear-watchdog", *lock)  # fmt: skip
        wait_until(lambda: station.last().get("state") == "RUNNING", "never RUNNING again")
        cli = subprocess.run(
            [sys.executable, "-m", "heli_hil.lab.cli", "estop", "--rig", "rig1",
             "--operator-key", str(lab.alice[1]), "--cert", str(lab.alice[0]),
             "--connect", f"tcp/127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert cli.returncode == 0 and "E-stop sent to rig1 by alice" in cli.stdout, cli.stderr
        code, out, _ = finish(proc)
        assert code == 1 and "remote E-stop by alice" in out
        assert "cleared the device's latched watchdog" in out  # it was latched at the start
        assert dev.ask("status")["watchdog_expired"]
    finally:
        station.close()
        dev.stop()


STATION = """
import json, sys, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
s = zenoh.open(c)
token = s.liveliness().declare_token("lab/station/desk1")
print("ready", flush=True)
sys.stdin.read()
"""


def test_the_deadman_stops_safe_when_the_last_station_is_killed(netns, tmp_path, lab):
    port, desk_port = free_port(), free_port()
    tel = {"listen": [f"tcp/127.0.0.1:{port}"], "connect": [f"tcp/127.0.0.1:{desk_port}"]}
    cfg = service_config(tmp_path, lab, port, telemetry=tel,
                         deadman={"enabled": True, "timeout_s": 1.0})  # fmt: skip
    dev = DeviceProcess(fresh_bus_spec(), tmp_path, "--lockstep", "--config", str(cfg))
    desk = subprocess.Popen([sys.executable, "-c", STATION, f"tcp/127.0.0.1:{desk_port}"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    station = Station(port)
    try:
        assert desk.stdout.readline().strip() == "ready"  # the service connects to it
        proc = hil(dev.bus, "--controller", "ipd", "--config", str(cfg), "--duration", "600",
                   "--lockstep")  # fmt: skip
        seen = lambda: (  # noqa: E731
            station.last().get("deadman", {}).get("stations") == ["desk1"]
            and station.last()["state"] == "RUNNING"
        )
        wait_until(seen, "the station never seen flying")
        os.kill(desk.pid, signal.SIGKILL)
        code, out, err = finish(proc)
        assert code == 1 and "FAULT (dead-man: no station (lab/station/*) seen for" in out, err
        st = dev.ask("status")
        assert not st["enabled"] and st["motor_v"] == [0.0, 0.0]
        assert not st["watchdog_expired"]  # a dead-man stops; it does not latch
    finally:
        desk.kill()
        desk.wait()
        station.close()
        dev.stop()


def test_on_a_quanser_board_the_estop_latches_its_watchdog(tmp_path, lab):
    """The quanser backend (on the FAKE board): an operator's E-stop ends the run, and
    the board's own watchdog, left to expire at 0 V, latches the stop."""
    port = free_port()
    cfg = service_config(tmp_path, lab, port, quanser={"watchdog_s": 0.5, "buffer_s": 0.5})
    board = FakeBoardProcess(fresh_board_spec())
    station = Station(port)
    run = ("--backend", "quanser", "--board", board.board, "--controller", "ipd")
    try:
        proc = heli_hil(*run, "--config", str(cfg), "--duration", "600", env=board.env)
        wait_until(lambda: station.last().get("state") == "RUNNING", "never RUNNING")
        station.put(signed(lab.alice[1]))
        code, out, err = finish(proc)
        assert code == 1 and "FAULT (remote E-stop by alice at t=" in out, out + err
        assert "the board's watchdog latched the stop" in out
        st = board.ask("inspect")
        assert st["watchdog_expired"] and st["motor_v"] == [0.0, 0.0] and not st["card_open"]
        # (a latched board refuses the next run until --clear-watchdog: test_quanser.py)
    finally:
        station.close()
        board.stop()
