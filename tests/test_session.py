"""Session integrity over a real bus: one heli-devsim process, many heli-hil runs, each
ending in its documented state and exit code (docs/service.md), arming paced at one
command per period, two devices and mismatched timing refused."""

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from heli_hil import protocol as P
from tests.harness import (
    TOLERANT,
    DeviceProcess,
    assert_device_safe,
    children_of,
    hil,
    wait_until,
)

LONG_LIMITS = str(Path(__file__).parent / "data" / "emulated.yaml")  # host-clock limits of 30 s
RUN = ("--controller", "ipd", "--no-telemetry", "--config", TOLERANT)


def flying(dev):
    """The device serves a session, enabled, and has taken commands from it."""
    st = dev.ask("status")
    return st["session"] != 0 and st["enabled"] and st["rx_count"] > 50


def finish(proc, timeout=60):
    out, err = proc.communicate(timeout=timeout)
    assert not Path(f"/proc/{proc.pid}").exists()  # reaped: no orphan of this run
    return proc.returncode, out, err


def first_line(text):
    return text.strip().splitlines()[0] if text.strip() else ""


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)
def test_ten_runs_against_one_device_each_end_as_documented(device):
    """Issue 8's lifecycle bar: normal end, SIGINT, SIGTERM, a concurrent second service,
    SIGKILL, the latched watchdog without and with --clear-watchdog, an injected fault,
    and runs after them that arm and fly."""
    dev, _ = device
    before = set(children_of(os.getpid()))
    seen = []

    def run(*extra, duration="2"):
        code, out, err = finish(hil(dev.bus, *RUN, "--duration", duration, *extra))
        seen.append((extra, code, first_line(out) or first_line(err)))
        return code, out, err

    def signalled(sig):
        proc = hil(dev.bus, *RUN, "--duration", "60")
        wait_until(lambda: flying(dev), "service never got going")
        proc.send_signal(sig)
        return finish(proc)

    # 1 a normal end
    code, out, _ = run()
    assert code == 0 and ": SAFE" in out
    assert_device_safe(dev)
    # 2, 3 SIGINT and SIGTERM
    for sig in (signal.SIGINT, signal.SIGTERM):
        code, out, err = signalled(sig)
        assert code == 0 and f": SAFE (stopped by {sig.name} at t = " in out, err
        assert "s of 60 s: the figures below are of the part flown)" in out, out
        assert_device_safe(dev)
    # 4 a second service while one flies: refused, and the first flies on to SAFE
    first = hil(dev.bus, *RUN, "--duration", "6")
    wait_until(lambda: flying(dev), "service never got going")
    code, out, err = run()  # nothing of it armed: a refusal in one line, exit 2
    assert code == 2 and "in use by another service" in err and err.count("\n") == 1, err
    code, out, err = finish(first)
    assert code == 0 and ": SAFE" in out, err
    # 5 SIGKILL: the device's watchdog zeroes the outputs and latches
    proc = hil(dev.bus, *RUN, "--duration", "60")
    wait_until(lambda: flying(dev), "service never got going")
    proc.kill()
    finish(proc)
    st = wait_until(lambda: (s := dev.ask("status"))["watchdog_expired"] and s, "no trip")
    assert st["motor_v"] == [0.0, 0.0]
    # 6 the latch is reported, not cleared: nothing is armed
    code, out, _ = run()
    assert code == 1 and "watchdog is latched" in out and "--clear-watchdog" in out
    assert "cycles" not in out
    st = dev.ask("status")
    assert st["watchdog_expired"] and not st["enabled"] and st["session"] == 0
    # 7 cleared on request, said so, and flown
    code, out, _ = run("--clear-watchdog")
    assert code == 0 and ": SAFE" in out and "cleared the device's latched watchdog" in out
    # 8 an injected fault: every frame lost for 0.8 s from 1 s into the run
    gap = {"target": "bus", "kind": "drop", "probability": 1.0, "at_s": 1.0, "for_s": 0.8}
    proc = hil(dev.bus, *RUN, "--duration", "60")
    wait_until(lambda: flying(dev), "service never got going")
    assert dev.ask("fault", fault=gap)["ok"]
    code, out, _ = finish(proc)
    assert code == 1 and ": FAULT" in out
    assert_device_safe(dev)
    # 9, 10 after it: the latch (its watchdog saw the gap too) cleared, then a plain run
    code, out, _ = run("--clear-watchdog")
    assert code == 0 and ": SAFE" in out
    code, out, _ = run()
    assert code == 0 and ": SAFE" in out
    assert_device_safe(dev)
    assert set(children_of(os.getpid())) == before  # only the device is left
    assert len(seen) == 6


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)
def test_arming_sends_at_most_one_command_per_period(device):
    """udp_multicast echoes every frame back to its sender: the old arm loop answered
    each echo with another 0 V command (thousands per second)."""
    dev, client = device
    proc = hil(dev.bus, *RUN, "--duration", "1")
    stamps, ctrl = [], 0
    while proc.poll() is None:  # the device's own frames keep coming: stop with the run
        msg = client.bus.recv(timeout=0.2)
        if msg is None or msg.is_error_frame:
            continue
        if msg.arbitration_id == P.CMD:
            stamps.append(msg.timestamp)
        elif msg.arbitration_id == P.CTRL:
            ctrl += 1
    code, out, err = finish(proc)
    assert code == 0, out + err
    t = np.array(stamps)
    assert len(t) > 150  # it flew: 1 s at 5 ms, plus arming
    # stamped where they are received: a stall of this process bunches them up, so the
    # bound is generous (1.5 x 20 periods per 100 ms); the bug sent thousands per second
    window = 0.1
    counts = np.searchsorted(t, t + window) - np.arange(len(t))
    assert counts.max() <= 30, counts.max()
    assert ctrl <= 20  # OPEN, ENABLE, DISABLE, CLOSE and their few retries


@pytest.mark.realtime
def test_two_devices_on_one_bus_are_a_fault(device, tmp_path):
    dev, _ = device
    (tmp_path / "second").mkdir()
    other = DeviceProcess(dev.bus, tmp_path / "second")
    try:
        code, out, _ = finish(hil(dev.bus, *RUN, "--duration", "2"))
    finally:
        other.stop()
    assert code == 1 and "two devices answer" in out
    assert not dev.ask("status")["enabled"]


@pytest.mark.device_args("--lockstep")
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ("--lockstep", "--period", "0.002"),
            "steps 5 ms per command but this run's period is 2 ms",
        ),
        ((), "runs in lockstep: add --lockstep"),
    ],
)
def test_mismatched_timing_is_refused_in_one_line(device, args, message):
    dev, _ = device
    code, out, err = finish(hil(dev.bus, *RUN, "--duration", "1", *args))
    assert code == 2 and out == ""
    assert message in err and len(err.strip().splitlines()) == 1
    st = dev.ask("status")
    assert st["session"] == 0 and st["rx_count"] == 0  # nothing was sent to it


@pytest.mark.realtime
@pytest.mark.device_args("--lockstep")
def test_lockstep_watchdog_runs_on_the_host_clock(device):
    """In lockstep device time stands still without commands: a killed service must
    still be caught, by a watchdog on the host clock (device.lockstep_watchdog_s)."""
    dev, _ = device
    proc = hil(dev.bus, "--controller", "ipd", "--no-telemetry", "--lockstep", "--duration", "600")
    wait_until(lambda: flying(dev), "service never got going")
    proc.kill()
    finish(proc)
    st = wait_until(lambda: (s := dev.ask("status"))["watchdog_expired"] and s, "no trip")
    assert st["motor_v"] == [0.0, 0.0]
    assert 1.0 <= st["trip_latency_s"] < 1.5  # host seconds; 0.5 s margin for scheduling


@pytest.mark.device_args("--lockstep", "--config", LONG_LIMITS)
def test_a_lockstep_device_stalled_within_its_watchdog_is_waited_for(device):
    """Lockstep runs on no clock: a device stopped (SIGSTOP) for 3 s, past the service's
    2 s floor but within the lockstep watchdog it reports (30 s here), is waited for,
    and the flight ends SAFE."""
    dev, _ = device
    # 10 s in lockstep is 2000 cycles: the stall comes some 50-200 cycles in (the flight
    # is seen from cycle 50), and a stall after the end fails the compute check below
    proc = hil(dev.bus, "--controller", "ipd", "--no-telemetry", "--lockstep", "--duration", "10",
               "--config", LONG_LIMITS)  # fmt: skip
    wait_until(lambda: flying(dev), "service never got going")
    os.kill(dev.proc.pid, signal.SIGSTOP)
    time.sleep(3.0)  # the stall under test
    os.kill(dev.proc.pid, signal.SIGCONT)
    code, out, err = finish(proc, timeout=120)
    assert code == 0 and "SAFE" in out, (out, err)
    compute_max_us = int(out.split("compute p50/p99/max ")[1].split()[0].split("/")[2])
    assert compute_max_us >= 2.9e6, out  # the stall came mid-flight


@pytest.mark.realtime
@pytest.mark.parametrize("lead", ["null", "0.00015"], ids=["unlocked", "locked"])
def test_a_service_stalled_past_the_device_watchdog_ends_fault_at_zero_volts(
    device, tmp_path, lead
):
    """A flying service stopped (SIGSTOP) until the device's watchdog (50 ms) has
    tripped, then let go: the device zeroed its outputs and latched on its own; the
    service, resumed, ends FAULT and exits 1 (never SAFE), the outputs stay at 0 V. With
    the phase lock on (`sample_lead_s`) or off alike."""
    dev, _ = device
    lock = tmp_path / "lock.yaml"
    lock.write_text(f"service:\n  sample_lead_s: {lead}\n")
    proc = hil(dev.bus, "--controller", "ipd", "--no-telemetry", "--duration", "60",
               "--config", str(lock))  # fmt: skip
    from heli_hil.bus import open_bus

    wait_until(lambda: flying(dev), "service never got going")
    listener = open_bus(dev.bus, P.DEVICE_TX)

    def reported() -> bool:  # the device's status frame saying so, as the service reads it
        while (msg := listener.recv(timeout=0.05)) is not None:
            if msg.arbitration_id == P.STATUS and P.decode(msg, P.DEVICE_TX)["watchdog_expired"]:
                return True
        return False

    os.kill(proc.pid, signal.SIGSTOP)
    try:
        wait_until(lambda: dev.ask("status")["watchdog_expired"], "the watchdog never tripped")
        # stopped until the device has also said so on the bus (its next status frame):
        # resumed before, the service flies a cycle more before it reads the report
        wait_until(reported, "the device never reported its watchdog on the bus")
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        listener.shutdown()
    code, out, err = finish(proc)
    assert code == 1 and ": FAULT" in out and ": SAFE" not in out, (out, err)
    st = dev.ask("status")
    assert st["watchdog_expired"] and st["motor_v"] == [0.0, 0.0], st
    gap = re.search(r"longest between two commands written: ([\d.]+) ms, .*\(the run "
                    r"faulted before the next\)", out)  # fmt: skip
    assert gap is not None and float(gap.group(1)) >= 50.0, out  # what the watchdog saw


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)
def test_a_service_stall_within_the_watchdog_is_its_longest_gap_between_commands(device):
    """A flying service stopped (SIGSTOP) for 0.25 s, within the device's 0.5 s watchdog
    here, rides it out (SAFE), and its summary names the gap the device's watchdog saw:
    the longest between two commands written is the stall. The stall's cycles are
    missed, not late, where it struck after a write; either way it is this line's."""
    dev, _ = device
    proc = hil(dev.bus, *RUN, "--duration", "60")
    wait_until(lambda: flying(dev), "service never got going")
    os.kill(proc.pid, signal.SIGSTOP)
    time.sleep(0.25)  # the stall under test
    os.kill(proc.pid, signal.SIGCONT)
    taken = dev.ask("status")["rx_count"]
    wait_until(lambda: dev.ask("status")["rx_count"] > taken + 50, "service never flew on")
    proc.send_signal(signal.SIGINT)
    code, out, err = finish(proc)
    assert code == 0 and ": SAFE" in out, (out, err)
    gap = re.search(r"longest between two commands written: ([\d.]+) ms, after the command "
                    r"of t = ([\d.]+) s\n", out)  # fmt: skip
    assert gap is not None and 250.0 <= float(gap.group(1)) < 500.0, out
    assert_device_safe(dev)


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)
def test_a_device_taking_frames_late_within_its_watchdog_is_flown_on(device):
    """A link that holds every frame back 150 ms for 0.4 s (bus delay): the device's
    last accepted seq trails what was sent by 30 frames, but its watchdog (0.5 s here)
    is fed all along; the service is no stricter and ends SAFE. On a fixed 100 ms
    limit it faulted 'the device refuses this session's frames' (a CI flake, on a
    device process starved of CPU)."""
    dev, _ = device
    proc = hil(dev.bus, *RUN, "--duration", "60")
    wait_until(lambda: flying(dev), "service never got going")
    late = {"target": "bus", "kind": "delay", "delay_s": 0.15, "at_s": 0.0, "for_s": 0.4}
    assert dev.ask("fault", fault=late)["ok"]
    after = wait_until(lambda: not (s := dev.ask("status"))["faults"] and s, "no end of delay")
    st = wait_until(  # 100 commands more, or the service gave up
        lambda: ((s := dev.ask("status"))["rx_count"] > after["rx_count"] + 100
                 or not s["enabled"]) and s, "the device went quiet after the delay")  # fmt: skip
    assert st["enabled"] and st["session"] == after["session"] != 0, finish(proc)
    proc.send_signal(signal.SIGINT)
    code, out, err = finish(proc)
    assert code == 0 and ": SAFE" in out, (out, err)
    assert_device_safe(dev)


@pytest.mark.realtime
def test_killed_demo_takes_its_device_with_it(netns):
    """heli-demo's heli-devsim dies with its parent (PR_SET_PDEATHSIG), even on SIGKILL."""
    demo = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.demo", "--duration", "60", "--no-telemetry"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert "starting heli-devsim" in demo.stdout.readline()
    kids = wait_until(lambda: children_of(demo.pid), "the demo started no device")
    demo.kill()
    demo.communicate(timeout=30)
    wait_until(lambda: not any(Path(f"/proc/{k}").exists() for k in kids), "orphaned device")


@pytest.mark.realtime
def test_ctrl_c_on_the_demo_ends_safe_with_the_device_confirming(netns):
    """Ctrl-C in a terminal is SIGINT to the whole foreground process group. heli-demo's
    device lives in a session of its own, so it is still there to confirm 0 V and
    disabled when heli-hil makes the rig safe; then the demo stops it."""
    from heli_hil.bus import open_bus
    from heli_hil.tools.demo import DEMO_BUS

    listener = open_bus(DEMO_BUS, P.DEVICE_TX)
    status: list[dict] = []
    reading = threading.Event()
    reading.set()

    def read() -> None:  # every frame as it comes: a socket left unread drops datagrams
        while reading.is_set():
            msg = listener.recv(timeout=0.1)
            if msg is not None and msg.arbitration_id == P.STATUS:
                status.append(P.decode(msg, P.DEVICE_TX))

    reader = threading.Thread(target=read, name="status_listener", daemon=True)
    reader.start()
    demo = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.demo", "--duration", "60", "--no-telemetry",
         "--config", TOLERANT],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        wait_until(lambda: bool(status) and status[-1]["enabled"] and status[-1]["rx_count"] > 50,
                   "the demo never flew", timeout=60)  # fmt: skip
        os.killpg(demo.pid, signal.SIGINT)  # as the terminal does
        code, out, err = finish(demo)  # the demo stops the device once the rig is safe
        seen = -1  # the frames of the way out still on their way: until they stop coming
        end = time.monotonic() + 3.0
        while len(status) != seen and time.monotonic() < end:
            seen = len(status)
            time.sleep(0.3)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
        reading.clear()
        reader.join()
        listener.shutdown()
    assert code == 0, out + err
    assert ": SAFE" in out and "unconfirmed" not in out + err, out + err
    last = status[-1]
    assert not last["enabled"] and last["pitch_motor_v"] == 0 and last["yaw_motor_v"] == 0
