"""The device simulator as a separate process on a real python-can bus (udp_multicast in
a network namespace of the test run's own), driven by this process as the client."""

import json
import math
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import can
import numpy as np
import pytest

from heli_hil import protocol as P
from heli_hil.config import ScenarioConfig, load_config
from heli_hil.device_sim.plant import Plant
from heli_hil.device_sim.runner import control_request
from tests.harness import TOLERANT, Client, DeviceProcess, fresh_bus_spec, wait_until

LOCKSTEP = pytest.mark.device_args("--lockstep", "--scenario", "nominal")


def enable(client: Client) -> None:
    """Open the session and enable a real-time device (both confirmed by status)."""
    client.open_session()
    client.enable()


def enable_lockstep(client: Client) -> None:
    """Open the session and enable a lockstep device, which answers with its first
    sample (the caller reads it)."""
    client.open_session()
    client.request(P.Request.ENABLE)


@LOCKSTEP
def test_encoder_counts_match_the_plant(device):
    """Lockstep, nominal: the counts are the plant's angles through Quanser's encoders."""
    _dev, client = device
    cfg = load_config()
    enable_lockstep(client)
    first = client.frames(P.ENC, 1)[0]
    assert (first["pitch_counts"], first["yaw_counts"]) == (0, 0)  # zeroed at the rest pose
    plant = Plant.from_config(cfg, ScenarioConfig())
    rig = cfg.rig.io()
    board = (3.0, 1.0)  # 15 V pitch, 3 V yaw
    for _ in range(200):
        client.command(*board)
        enc = client.frames(P.ENC, 1)[0]
        plant.advance(rig.motor_volts(board), cfg.run.period_s, 5, (0.0, 0.0))
        expected = rig.counts(plant.state[0], plant.state[1])
        assert (enc["pitch_counts"], enc["yaw_counts"]) == expected
    assert enc["pitch_counts"] < 0  # nose up counts down (Quanser's sign)
    assert enc["yaw_counts"] > 0


# the amplifier tests command from this (normal-priority) test process: a stall of it
# longer than the 50 ms watchdog would latch the device at 0 V, which is the watchdog
# test's business, not theirs
ROOMY = pytest.mark.device_args("--config", TOLERANT)


@pytest.mark.realtime
@ROOMY
def test_amplifiers_saturate_at_24_and_15_volts(device):
    _dev, client = device
    enable(client)
    # board limits: 50 V and -30 V asked of the motors
    st = client.command_until((10.0, -10.0), lambda s: s["pitch_saturated"] and s["yaw_saturated"])
    assert st["pitch_motor_v"] == pytest.approx(24.0)
    assert st["yaw_motor_v"] == pytest.approx(-15.0)
    st = client.command_until((2.0, 1.0), lambda s: not s["pitch_saturated"])  # 10 V, 3 V
    assert (st["pitch_motor_v"], st["yaw_motor_v"]) == pytest.approx((10.0, 3.0))


def reach_10_v(client: Client) -> dict:
    """Command 2 V of board volts (10 V) until the device applies them. A stall of this
    normal-priority test process longer than the 50 ms watchdog trips the device, rightly;
    then clear, enable and go again (at most three times)."""
    for _ in range(3):
        st = client.command_until(
            (2.0, 0.5),
            lambda s: s["watchdog_expired"] or s["pitch_motor_v"] == pytest.approx(10.0),
        )
        if not st["watchdog_expired"]:
            return st
        client.request_until(P.Request.CLEAR, lambda s: not s["watchdog_expired"])
        enable(client)
    raise AssertionError("the watchdog expired under three setups in a row")


@pytest.mark.realtime
def test_watchdog_trips_latches_and_clears(device):
    dev, client = device
    enable(client)
    reach_10_v(client)
    # silence: the device must expire on its own
    st = client.status_where(lambda s: s["watchdog_expired"], timeout=5.0)
    assert (st["pitch_motor_v"], st["yaw_motor_v"]) == (0.0, 0.0)
    latency = dev.ask("status")["trip_latency_s"]
    assert latency <= 0.050 + 0.002  # issue bar: within timeout + 2 ms, on the device clock
    rejected = st["rejected_count"]
    client.command(2.0, 0.5)  # refused while expired
    st = client.status_where(lambda s: s["rejected_count"] > rejected)
    assert st["watchdog_expired"] and st["pitch_motor_v"] == 0.0
    client.request_until(P.Request.CLEAR, lambda s: not s["watchdog_expired"])
    enable(client)
    st = reach_10_v(client)  # cleared: it drives again
    assert not st["watchdog_expired"] and st["pitch_motor_v"] == pytest.approx(10.0)


@pytest.mark.realtime
def test_commands_before_enable_and_stale_sequence_are_rejected(device):
    _dev, client = device
    client.command(2.0, 0.0)  # not enabled yet
    st = client.status_where(lambda s: s["rejected_count"] >= 1)
    assert st["pitch_motor_v"] == 0.0
    enable(client)
    client.command_until((1.0, 0.0), lambda s: s["pitch_motor_v"] == pytest.approx(5.0))
    st = client.command_until((1.0, 0.0), lambda s: True)
    rejected, accepted = st["rejected_count"], client.seq
    client.seq -= 2  # a repeated counter
    client.command(3.0, 0.0)
    st = client.status_where(lambda s: s["rejected_count"] > rejected)
    assert st["last_seq"] == accepted  # the stale frame changed nothing


def test_unsupported_fault_is_refused_and_nothing_changes(device):
    dev, _ = device
    answer = dev.ask("fault", fault={"target": "encoder.pitch", "kind": "melt"})
    assert not answer["ok"] and "melt" in answer["error"]
    assert dev.ask("status")["faults"] == []


def _lockstep_stream(dev, client, steps, fault=None, board=(3.0, 1.5)):
    if fault is not None:
        assert dev.ask("fault", fault=fault)["ok"]
    enable_lockstep(client)
    out = [client.frames(P.ENC, 1)[0]]
    for _ in range(steps):
        client.command(*board)
        out.append(client.frames(P.ENC, 1)[0])
    return np.array([(f["pitch_counts"], f["yaw_counts"]) for f in out])


@pytest.fixture
def twin(netns, tmp_path):
    """Two lockstep devices with the same seed: one clean, one to fault."""
    made = []

    def make():
        spec = fresh_bus_spec()
        d = DeviceProcess(spec, tmp_path, "--lockstep", "--scenario", "uncertain", "--seed", "3")
        c = Client(spec)
        made.append((d, c))
        return d, c

    yield make
    for d, c in made:
        c.close()
        d.stop()


STEPS = 300  # 1.5 s of device time


@pytest.mark.parametrize(
    ("fault", "check"),
    [
        ({"kind": "off"}, lambda base, f: np.all(f[:, 0] == 0)),
        ({"kind": "stuck", "at_s": 0.5}, lambda base, f: len(set(f[101:, 0])) == 1),
        ({"kind": "garbage"}, lambda base, f: np.max(np.abs(f[:, 0])) > 1e6),
        ({"kind": "offset", "counts": 1000}, lambda base, f: np.all(f[:, 0] - base[:, 0] == 1000)),
        (
            {"kind": "drift", "counts_per_s": 200.0},
            lambda base, f: (
                abs((f[-1, 0] - base[-1, 0]) - 200 * 1.5) <= 2
                and np.all(np.diff(f[:, 0] - base[:, 0]) >= 0)
            ),
        ),
        (
            {"kind": "delayed", "delay_s": 0.05},
            lambda base, f: np.array_equal(f[20:, 0], base[10:-10, 0]),
        ),
        (
            {"kind": "slow", "rate_hz": 20.0},
            lambda base, f: (
                np.count_nonzero(np.diff(f[:, 0])) <= 1.5 * 20 + 1
                and np.count_nonzero(np.diff(base[:, 0])) > 100
            ),
        ),
        (
            {"kind": "intermittent", "probability": 0.5},
            lambda base, f: (
                np.mean(f[1:, 0] == f[:-1, 0]) - np.mean(base[1:, 0] == base[:-1, 0]) > 0.2
            ),
        ),
    ],
    ids=lambda v: v["kind"] if isinstance(v, dict) else "",
)
def test_encoder_faults_do_what_they_say(twin, fault, check):
    clean = _lockstep_stream(*twin(), STEPS)
    faulted = _lockstep_stream(*twin(), STEPS, {"target": "encoder.pitch", **fault})
    assert check(clean, faulted)
    assert np.array_equal(clean[:, 1], faulted[:, 1])  # the yaw channel is untouched


@pytest.mark.realtime
@pytest.mark.parametrize(
    ("fault", "expected_motor_v"),
    [({"kind": "dead"}, 0.0), ({"kind": "gain", "factor": 0.5}, 7.5)],
    ids=["dead", "gain"],
)
@ROOMY
def test_amplifier_faults(device, fault, expected_motor_v):
    dev, client = device
    assert dev.ask("fault", fault={"target": "amplifier.pitch", **fault})["ok"]
    enable(client)
    st = client.command_until((3.0, 1.0), lambda s: s["rx_count"] >= 3)
    assert st["pitch_motor_v"] == pytest.approx(expected_motor_v)
    assert st["yaw_motor_v"] == pytest.approx(3.0)


@pytest.mark.realtime
@ROOMY
def test_stuck_amplifier_holds_its_first_output(device):
    dev, client = device
    enable(client)
    client.command_until((2.0, 0.0), lambda s: s["pitch_motor_v"] == pytest.approx(10.0))
    assert dev.ask("fault", fault={"target": "amplifier.pitch", "kind": "stuck"})["ok"]
    st = client.command_until((1.0, 0.0), lambda s: True)
    n = st["rx_count"]
    st = client.command_until((1.0, 0.0), lambda s: s["rx_count"] > n + 5)
    assert st["pitch_motor_v"] == pytest.approx(10.0)


def _counters(client, n):
    return [f["sample_counter"] for f in client.frames(P.ENC, n)]


@pytest.mark.realtime
def test_bus_drop_duplicate_reorder(device):
    dev, client = device
    base = _counters(client, 200)
    assert np.all(np.diff(base) == 1)
    assert dev.ask("fault", fault={"target": "bus", "kind": "drop", "probability": 0.5})["ok"]
    client.drain()
    dropped = np.diff(_counters(client, 200))
    assert np.mean(dropped > 1) > 0.2
    dev.ask("clear_faults")
    assert dev.ask("fault", fault={"target": "bus", "kind": "duplicate", "probability": 0.5})["ok"]
    client.drain()
    assert np.any(np.diff(_counters(client, 200)) == 0)
    dev.ask("clear_faults")
    assert dev.ask("fault", fault={"target": "bus", "kind": "reorder", "probability": 0.3})["ok"]
    client.drain()
    assert np.any(np.diff(_counters(client, 200)) < 0)
    assert dev.ask("status")["dropped_count"] > 0


@pytest.mark.realtime
def test_bus_error_frames_appear(device):
    dev, client = device
    assert dev.ask("fault", fault={"target": "bus", "kind": "error_frames", "rate_hz": 50.0})["ok"]
    seen = 0
    for _ in range(400):
        msg = client.bus.recv(timeout=0.2)
        seen += bool(msg is not None and msg.is_error_frame)
        if seen >= 3:
            break
    assert seen >= 3


@pytest.mark.realtime
@pytest.mark.device_args("--scenario", "nominal")
def test_bus_delay_shifts_arrival_against_device_clock(device):
    """Generous margin (10 ms on a 30 ms delay): OS scheduling, not the device, varies."""
    dev, client = device

    def offset(n):
        fr = client.frames(P.ENC, n)
        return float(np.median([f["_t"] - f["device_time_us"] * 1e-6 for f in fr]))

    before = offset(200)
    assert dev.ask("fault", fault={"target": "bus", "kind": "delay", "delay_s": 0.03})["ok"]
    client.drain()
    client.frames(P.ENC, 50)
    after = offset(200)
    assert abs((after - before) - 0.03) < 0.01


def test_lockstep_is_bit_identical_under_one_seed(twin):
    a = _lockstep_stream(*twin(), 400)
    b = _lockstep_stream(*twin(), 400)
    assert np.array_equal(a, b)
    assert np.ptp(a[:, 0]) > 10  # it did move


def test_sigterm_stops_the_device_cleanly(netns, tmp_path):
    dev = DeviceProcess(fresh_bus_spec(), tmp_path)
    assert dev.alive()
    assert dev.stop() == 0
    assert not Path(dev.control).exists()


def test_config_rad_per_count_is_quanser(cfg):
    rig = cfg.rig.io()
    assert rig.pitch_encoder.rad_per_count == pytest.approx(2 * math.pi / 4096)
    assert rig.angles(-1, 1)[0] - rig.angles(0, 0)[0] == pytest.approx(2 * math.pi / 4096)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--fault", "{bad"], "--fault '{bad' is not JSON"),
        (["--fault", "[1]"], "--fault '[1]' must be a JSON object"),
        (["--fault", '{"target": "encoder.pitch", "kind": "melt"}'], "kind"),
    ],
)
def test_bad_device_cli_input_is_one_line(args, message):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "heli_hil.device_sim", "--bus", "virtual", *args],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_default_control_socket_follows_tmpdir(tmp_path, monkeypatch):
    import tempfile

    from heli_hil.device_sim.runner import default_control_path

    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)  # let tempfile read TMPDIR again
    net = os.stat("/proc/self/ns/net").st_ino  # one socket per network namespace
    assert default_control_path("vcan0") == tmp_path / f"heli-devsim-vcan0-net{net}.sock"


def test_own_echo_is_dropped_in_the_kernel_and_nothing_else(netns):
    """The device's bus (own=DEVICE_TX) never hears its own data frames on udp_multicast,
    but hears everything else: the service's frames, and an error frame with one of its
    ids. Loopback delivers inside each send, so the sentinel sent last arrives last."""
    from heli_hil.bus import open_bus

    spec = fresh_bus_spec()
    dev, svc = open_bus(spec, own=P.DEVICE_TX), open_bus(spec)
    try:
        frame = {"is_fd": True, "is_extended_id": False, "data": bytes(8)}
        for fid in sorted(P.DEVICE_TX | P.SERVICE_TX):
            dev.send(can.Message(arbitration_id=fid, **frame))
        dev.send(can.Message(arbitration_id=P.ENC, is_error_frame=True, is_extended_id=False))
        svc.send(can.Message(arbitration_id=P.CMD, **frame))
        svc.send(can.Message(arbitration_id=P.CTRL, data=b"end", is_fd=True, is_extended_id=False))

        def heard(bus: can.BusABC) -> list[tuple[int, bool]]:
            out = []
            while (msg := bus.recv(timeout=5.0)) is not None and msg.data != b"end":
                out.append((msg.arbitration_id, msg.is_error_frame))
            assert msg is not None, "the sentinel never came"
            return out

        ids = sorted(P.DEVICE_TX | P.SERVICE_TX)
        assert heard(dev) == [(i, False) for i in sorted(P.SERVICE_TX)] + [
            (P.ENC, True), (P.CMD, False),
        ]  # fmt: skip
        assert heard(svc) == [(i, False) for i in ids] + [(P.ENC, True), (P.CMD, False)]
    finally:
        dev.shutdown()
        svc.shutdown()


def test_echo_filter_refuses_a_packing_of_another_shape(monkeypatch):
    """A packing without python-can's keys (another python-can's) gets no kernel filter
    at all, rather than one that could drop the wrong frames."""
    import msgpack

    from heli_hil import bus

    def other(msg: can.Message) -> bytes:
        return msgpack.packb({"id": msg.arbitration_id, "error": msg.is_error_frame})

    assert bus.echo_filter(P.DEVICE_TX) is not None
    monkeypatch.setattr(bus, "pack_message", other)
    assert bus.echo_filter(P.DEVICE_TX) is None


def test_the_bus_io_floor_takes_the_services_frames_and_not_its_own(netns):
    """bench_service's bus I/O floor (docs/benchmarks.md): its device end takes the
    service end's 200 frames a second, not its own thousand (dropped in the kernel, as
    heli-devsim's are), and says what that cost it."""
    from heli_hil.tools.bench_service import io_floor

    floor = io_floor(1000.0, 0.005, 1.0)
    assert 100 <= floor["frames_in"] <= 300, floor
    assert 0.0 < floor["device_cpu_per_s"] < 1.0, floor


@pytest.mark.realtime
def test_a_device_stalled_while_taking_frames_dates_them_by_their_arrival(monkeypatch):
    """heli-devsim in real time, stalled for 0.8 s inside its drain (as a preempted
    process is, between reading its clock and taking the frames) while a client keeps
    commanding every 10 ms: the commands queued meanwhile are dated by their receive
    timestamps, so its 0.4 s watchdog does not expire. Dated against the clock read
    before the stall, every one of them came 0.8 s early, and it expired."""
    import threading
    import time

    from heli_hil.bus import Pending, open_bus
    from heli_hil.device_sim import runner as R
    from heli_hil.device_sim.device import Device

    stall, stalled = threading.Event(), threading.Event()

    class Stalling(Pending):
        def __call__(self):
            if stall.is_set():
                stall.clear()
                time.sleep(0.8)  # the stall under test, not a synchronisation
                stalled.set()
            yield from super().__call__()

    monkeypatch.setattr(R, "Pending", Stalling)
    cfg = load_config(overrides={"device": {"watchdog_timeout_s": 0.4}})
    spec = "virtual:stalled-device"
    dev, bus = Device(cfg, scenario="nominal"), open_bus(spec)
    runner = R.Runner(dev, bus, cfg.device)
    loop = threading.Thread(target=runner.run_realtime, kwargs={"duration": 30.0})
    loop.start()
    client = Client(spec)
    try:
        enable(client)
        end = None
        while end is None or time.monotonic() < end:
            client.command(1.0, 0.5)
            if client.seq == 20:
                stall.set()
            if end is None and stalled.is_set():
                end = time.monotonic() + 0.5  # commands on, past the 0.4 s watchdog
            time.sleep(0.01)
        last = client.seq
        wait_until(lambda: dev.expired or dev.command_log[-1][0] == last,
                   "the device took the last command or expired")  # fmt: skip
        assert not dev.expired and dev.enabled, dev.summary(dev.t)
        assert dev.board == (1.0, 0.5)
    finally:
        runner.stop.set()
        loop.join(timeout=10)
        client.close()
        bus.shutdown()


YAW_COUNT_RAD = 2 * math.pi / 8192


def _parked_drift(sample, period: float) -> float:
    """How far a rig parked at t = 0 yaws from 5 s on to 30 s, `sample(t)` (its yaw
    after sampling at t) called every control period. The uncertain scenario's Delta f_2
    (mean 0.31 rad/s^2) against the yaw's viscous friction alone drove a parked arm at
    0.07 rad/s, 1.7 rad in those 25 s; parked, the arm coasts to rest in a few of its
    yaw time constants (Lambda_2 / B_y <= 0.29 s) and then holds still, as a real rig
    does, so it moves less than one yaw count (0.77 mrad)."""
    t, yaw = 0.0, {}
    for mark in (5.0, 30.0):
        while t < mark - 1e-9:
            t += period
            y = sample(t)
        yaw[mark] = y
    return abs(yaw[30.0] - yaw[5.0])


def test_a_disabled_device_does_not_yaw_away_between_flights(cfg):
    """heli-devsim, uncertain: a flight of 2 s, DISABLE, and the parked arm stays."""
    from heli_hil.device_sim.device import Device

    dev, dt, seq = Device(cfg, scenario="uncertain"), cfg.run.period_s, iter(range(1, 10**6))

    def send(frame_id: int, t: float, **fields) -> None:
        dev.handle(P.encode(frame_id, {"seq": next(seq), "session": 9, **fields}), t, t)

    send(P.CTRL, 0.0, request=int(P.Request.OPEN))
    send(P.CTRL, 0.0, request=int(P.Request.ENABLE))
    for k in range(1, 401):
        send(P.CMD, (k - 1) * dt, pitch_board_v=2.0, yaw_board_v=1.0)
        dev.sample(k * dt)
    flown = dev.plant.state[1]
    t0 = dev.t
    send(P.CTRL, t0, request=int(P.Request.DISABLE))
    assert flown > 0.5 and not dev.enabled  # it flew, and is parked
    assert _parked_drift(lambda t: (dev.sample(t0 + t), dev.plant.state[1])[1], dt) < YAW_COUNT_RAD


def test_a_sim_board_no_loop_flies_does_not_yaw_away(cfg):
    """The sim board (`--backend sim`, the fake Quanser board), uncertain: a loop of 2 s
    (watchdog running), then its watchdog stopped, and the parked arm stays."""
    from heli_hil.device_sim.board import SimBoard

    board, dt = SimBoard(cfg, scenario="uncertain"), cfg.run.period_s
    board.watchdog_start(0.0, 0.05)
    for k in range(1, 401):
        board.watchdog_reload(k * dt)
        board.write_analog(k * dt, (2.0, 1.0))
        board.read_encoder(k * dt)
    t0 = 400 * dt
    board.write_analog(t0, (0.0, 0.0))
    board.watchdog_stop(t0)
    assert board.hw.plant.state[1] > 0.5  # it flew

    def sample(t: float) -> float:
        board.read_encoder(t0 + t)
        return board.hw.plant.state[1]

    assert _parked_drift(sample, dt) < YAW_COUNT_RAD


def _devsim(*argv: str, prefix: Sequence[str] = (), env=None) -> tuple[subprocess.Popen, Path]:
    """heli-devsim `argv` started (after `prefix`, e.g. `ip netns exec NAME`), and the
    control socket its ready line names."""
    from heli_hil.tools.devclient import die_with_parent

    proc = subprocess.Popen([*prefix, sys.executable, "-m", "heli_hil.device_sim", *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, preexec_fn=die_with_parent)  # fmt: skip
    ready = proc.stdout.readline()  # its first line: ready, or closed when it refused
    assert "ready" in ready, (ready, proc.wait(timeout=30), proc.stderr.read())
    return proc, Path(ready.rsplit("control ", 1)[1].strip())


def _stopped(proc: subprocess.Popen) -> int:
    proc.terminate()
    code = proc.wait(timeout=30)
    proc.stdout.close()
    proc.stderr.close()
    return code


def test_devices_in_two_network_namespaces_keep_their_own_control_sockets(netns):
    """The same bus spec in two namespaces is two buses, so two devices: each gets a
    default control socket of its own, and stopping the second leaves the first's,
    which `heli-devsim status` in the first's namespace finds."""
    import tempfile

    from heli_hil.tools.netns import another_namespace

    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}
    spec = fresh_bus_spec()
    with tempfile.TemporaryDirectory(prefix="hh", dir="/tmp") as short:  # AF_UNIX: 107 bytes
        env["TMPDIR"] = short
        first, path = _devsim("--bus", spec, "--lockstep", env=env)
        try:
            with another_namespace("b") as there:
                second, other = _devsim("--bus", spec, "--lockstep", prefix=there, env=env)
                assert other != path and _stopped(second) == 0
            status = subprocess.run([sys.executable, "-m", "heli_hil.device_sim", "status",
                                     "--bus", spec], capture_output=True, text=True, env=env,
                                    timeout=60)  # fmt: skip
            assert status.returncode == 0, status.stderr
            assert json.loads(status.stdout)["lockstep"] is True
        finally:
            assert _stopped(first) == 0
        assert not path.exists()


def test_a_device_refuses_a_control_socket_another_device_holds(tmp_path):
    """A second heli-devsim on a live device's control socket refuses in one line
    (exit 2) and leaves the socket to its holder, which still answers."""
    first, path = _devsim("--bus", "virtual:first", "--control", str(tmp_path / "c.sock"))
    try:
        second = subprocess.run([sys.executable, "-m", "heli_hil.device_sim", "--bus",
                                 "virtual:second", "--control", str(path), "--duration", "1"],
                                capture_output=True, text=True, timeout=60)  # fmt: skip
        assert second.returncode == 2 and second.stdout == ""
        assert f"another device holds the control socket {path}" in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
        assert control_request(path, {"op": "status"})["ok"]
    finally:
        assert _stopped(first) == 0
    assert not path.exists()
