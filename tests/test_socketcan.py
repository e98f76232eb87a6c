"""The chain on a real kernel CAN bus (SocketCAN, vcan0 at the CAN FD MTU). They run
where vcan0 exists; on a machine without AF_CAN, `./run.sh test` runs them inside a
qemu guest with a stock Debian kernel (tools/kernel_vm.py, HELI_KERNEL_VM=1), and they
skip elsewhere. Nothing here checks timing: in an emulated guest it means nothing."""

import os
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from heli_hil import cli
from heli_hil import protocol as P
from heli_hil.bus import BusError, open_bus
from heli_hil.config import load_config
from heli_hil.device_sim.runner import control_request
from heli_hil.metrics import j_iae
from heli_hil.protocol.codec import DBC_PATH
from heli_hil.tools.devclient import READY_TIMEOUT_S
from heli_hil.tools.simulate import simulate
from tests.harness import Client, DeviceProcess, hil, wait_until

pytestmark = pytest.mark.kernel_can
SLOW_S = READY_TIMEOUT_S  # a bound for the device's answers: an emulated guest is slow
EMULATED = str(Path(__file__).parent / "data" / "emulated.yaml")  # host-clock limits of seconds
ERROR_FRAMES = {"target": "bus", "kind": "error_frames", "rate_hz": 50.0}


def plain_bus(channel: str = "vcan0") -> can.BusABC:
    """A python-can socketcan bus as any user opens it: nothing of heli_hil's."""
    return can.Bus(interface="socketcan", channel=channel, fd=True)


@pytest.fixture(scope="class")
def device(tmp_path_factory):
    """One real-time heli-devsim on vcan0 for the tests that only listen to it (gone
    before the next test: one device per bus)."""
    dev = DeviceProcess("vcan0", tmp_path_factory.mktemp("dev"))
    yield dev
    dev.stop()


class TestARealTimeDevice:
    def test_serves_encoder_frames(self, device):
        client = Client("vcan0")
        try:
            frames = client.frames(P.ENC, 50)
            assert np.all(np.diff([f["sample_counter"] for f in frames]) >= 1)
        finally:
            client.close()

    def test_bus_fault_error_frames_are_error_frames_to_a_plain_listener(self, device):
        error_frames_reach_a_plain_listener(device)


def error_frames_reach_a_plain_listener(device: DeviceProcess) -> None:
    listener = plain_bus()
    try:
        answer = control_request(device.control, {"op": "fault", "fault": ERROR_FRAMES}, SLOW_S)
        assert answer["ok"], answer

        def error_frame():  # all that waits, not a frame per poll: the device's own
            # frames outpace the polls and a full socket queue drops what comes next
            msg = listener.recv(timeout=1.0)
            while msg is not None and not msg.is_error_frame:
                msg = listener.recv(timeout=0.0)
            return msg is not None

        wait_until(error_frame, "an error frame on vcan0", timeout=120)
    finally:
        control_request(device.control, {"op": "clear_faults"}, SLOW_S)
        listener.shutdown()


def test_kernel_receive_timestamps_and_the_protocol_filters():
    """A frame read late keeps the kernel's receive time (what the device's clock maps
    commands with); the service's bus hears the protocol's ids and error frames only,
    filtered in the kernel."""
    service = open_bus("vcan0", P.DEVICE_TX | P.SERVICE_TX)
    sender = plain_bus()
    try:
        assert service._is_filtered  # python-can left the filtering to the kernel
        sender.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
        signals = {"pitch_counts": 1, "yaw_counts": 2, "sample_counter": 3, "device_time_us": 4,
                   "pitch_index_counts": 0, "yaw_index_counts": 0, "pitch_index_events": 0,
                   "yaw_index_events": 0}  # fmt: skip
        enc = P.encode(P.ENC, signals)
        sent = time.time()
        sender.send(enc)
        time.sleep(0.5)  # the frame waits in the socket's queue: read it late on purpose
        got = service.recv(timeout=10.0)
        assert got is not None and got.arbitration_id == P.ENC  # 0x7FF never arrived
        assert abs(got.timestamp - sent) < 0.4 < time.time() - got.timestamp
        assert service.recv(timeout=0.5) is None
    finally:
        service.shutdown()
        sender.shutdown()


@pytest.fixture
def vcan_mtu16():
    name = "vcan9"
    subprocess.run(["ip", "link", "add", "dev", name, "type", "vcan"], check=True)
    subprocess.run(["ip", "link", "set", name, "mtu", "16", "up"], check=True)  # classic CAN
    yield name
    subprocess.run(["ip", "link", "del", name], check=False)


def test_a_vcan_at_the_classic_mtu_is_refused_in_one_line(vcan_mtu16, capsys):
    with pytest.raises(BusError, match=f"its MTU is 16, CAN FD needs 72.*{vcan_mtu16} mtu 72"):
        open_bus(vcan_mtu16)
    assert cli.main(["--bus", vcan_mtu16, "--controller", "ipd", "--no-telemetry"]) == 2
    err = capsys.readouterr().err
    assert "MTU is 16" in err and len(err.splitlines()) == 1


def test_lockstep_chain_over_vcan0_matches_offline_and_logs_with_python_can(tmp_path):
    """heli-devsim and heli-hil in lockstep over vcan0, as the udp_multicast lockstep
    test does, with python-can's own logger on the bus; cantools decodes its log."""
    seconds = 4.0
    dev = DeviceProcess("vcan0", tmp_path, "--lockstep", "--scenario", "uncertain",
                        "--config", EMULATED)  # fmt: skip
    asc = tmp_path / "chain.asc"
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "socketcan", "-c", "vcan0", "--fd",
         "-f", str(asc)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_until(lambda: asc.exists() or logger.poll() is not None, "can.logger's log file",
                   timeout=600)  # fmt: skip
        log = tmp_path / "run.csv"
        proc = hil("vcan0", "--controller", "ipd_mfdc", "--lockstep", "--duration", str(seconds),
                   "--no-telemetry", "--log", str(log), "--config", EMULATED)  # fmt: skip
        out, err = proc.communicate(timeout=1200)
        assert proc.returncode == 0, out + err
        assert "SAFE" in out
    finally:
        logger.send_signal(2)  # Ctrl-C: can.logger closes its file
        logger.communicate(timeout=120)
        dev.stop()
    t = np.genfromtxt(log, delimiter=",", names=True)
    j_hil = j_iae(t["t"], t["theta"] - t["theta_ref"], t["psi"] - t["psi_ref"])
    run = simulate(load_config(), "ipd_mfdc", "circle", "uncertain", duration=seconds)
    d = run.data
    j_sim = j_iae(run.t, d["theta"] - d["theta_ref"], d["psi"] - d["psi_ref"])
    assert j_hil == pytest.approx(j_sim, rel=0.02)

    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    counts: dict[str, int] = {}
    with can.LogReader(str(asc)) as reader:
        for msg in reader:
            frame = db.get_message_by_frame_id(msg.arbitration_id)
            assert msg.is_fd == frame.is_fd, frame.name  # the log kept the FD flag
            name = frame.name
            db.decode_message(msg.arbitration_id, msg.data)
            counts[name] = counts.get(name, 0) + 1
    cycles = len(t["t"])
    assert counts["HELI_ENC"] >= cycles and counts["HELI_CMD"] >= cycles, counts
    assert os.path.getsize(asc) > 0
