"""The controller service end to end: real heli-devsim and heli-hil processes on a real
bus (udp_multicast in the test run's namespace), real Zenoh sessions, a real recorder."""

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from heli_hil.backends.can import CanBackend
from heli_hil.config import load_config, merge
from heli_hil.controllers.registry import make_controller
from heli_hil.references import make_reference
from heli_hil.safety import State
from heli_hil.service import Service
from heli_hil.telemetry import SCHEMA_PATH, NoTelemetry
from heli_hil.tools.mfdc_data import load_training_data
from heli_hil.tools.recording import read_stream
from tests.harness import (
    TOLERANT,
    NaNAfter,
    assert_device_safe,
    free_port,
    fresh_bus_spec,
    hil,
    jiae_against_offline,
    wait_until,
)

# the in-process service runs in this pytest process: SCHED_FIFO for its loop (undone on
# the way out), but no mlockall of the whole test process
IN_PROCESS = {"service": {"realtime": {"mlockall": False}}}


@pytest.mark.device_args("--lockstep", "--scenario", "uncertain")
def test_lockstep_service_reproduces_the_offline_simulation(device, tmp_path):
    dev, _ = device
    log = tmp_path / "run.csv"
    proc = hil(dev.bus, "--controller", "ipd", "--lockstep", "--duration", "20",
               "--no-telemetry", "--log", str(log))  # fmt: skip
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "SAFE" in out
    j_hil, j_sim, missed = jiae_against_offline(log, "ipd", "circle", "uncertain")
    assert missed == 0 and j_hil == pytest.approx(j_sim, rel=0.02)


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)
def test_three_processes_track_record_and_match_offline(device, tmp_path):
    """Issue bar: device, service and recorder as OS processes, real time, real Zenoh."""
    dev, _ = device
    port = free_port()
    rec_file = tmp_path / "run.mcap"
    rec = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.telemetry_cli", "record", "--out", str(rec_file),
         "--listen", f"tcp/127.0.0.1:{port}", "--duration", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert "recording" in rec.stdout.readline()
    log = tmp_path / "run.csv"
    svc = hil(dev.bus, "--controller", "ipd_mfdc", "--duration", "15", "--log", str(log),
              "--config", TOLERANT, "--wait-for-subscriber", "20",
              "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
              "--zenoh-connect", f"tcp/127.0.0.1:{port}")  # fmt: skip
    out, err = svc.communicate(timeout=120)
    if svc.returncode != 0:
        st = dev.ask("status")
        pytest.fail(
            f"{out}{err} device: { {k: v for k, v in st.items() if k not in ('commands',)} }"
        )
    rec_out, _ = rec.communicate(timeout=60)
    assert rec.returncode == 0
    # the device simulator runs the nominal scenario here (device fixture default), so
    # compare with the offline run of the same scenario and the same cycles
    j_hil, j_sim, _ = jiae_against_offline(log, "ipd_mfdc", "circle", "nominal")
    assert j_hil == pytest.approx(j_sim, rel=0.20)
    states = read_stream(rec_file, "state")
    seqs = [s["seq"] for s in states]
    cycles = int(out.split("cycles ")[1].split()[0])
    # publishers drop rather than block (docs/telemetry.md): a stalled Zenoh TX thread
    # may lose a few samples on this VM; the recorder keeps the order and names each loss
    lost = cycles - len(seqs)
    assert seqs == sorted(set(seqs)) and seqs[-1] <= cycles, "out of order or duplicated"
    gaps = seqs[-1] - seqs[0] + 1 - len(seqs)  # the losses between the first and the last
    assert f"state {len(seqs)} samples ({gaps} missing)" in rec_out, rec_out
    assert lost <= 0.01 * cycles, f"{lost} of {cycles} state samples lost"
    required = json.loads(SCHEMA_PATH.read_text())["$defs"]["state"]["required"]
    assert all(set(required) <= set(s) for s in states)
    statuses = read_stream(rec_file, "status")
    assert statuses[-1]["state"] == "SAFE" and statuses[-1]["device"]["enabled"] is False
    # the recording is training data for the MFDDC trainer: missed cycles are gaps on
    # the cycle index k, kept and named (refused only inside a training window)
    missed = int(out.split("missed cycles ")[1].split()[0])
    data = load_training_data(rec_file)
    assert len(data.t) == len(seqs) and data.dt == pytest.approx(0.005)
    assert sum(round((b - a) / data.dt) - 1 for a, b in data.gaps) == missed + lost
    plot = subprocess.run(
        [sys.executable, "-m", "heli_hil.tools.telemetry_cli", "plot", str(rec_file), "--out",
         str(tmp_path / "plot")], capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "plot" / "tracking.png").stat().st_size > 10_000
    assert "J_IAE" in (tmp_path / "plot" / "report.md").read_text()


def _running(dev):
    st = dev.ask("status")
    return st["enabled"] and st["rx_count"] > 100


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)  # the signal is under test, not VM stalls
def test_sigterm_mid_run_leaves_the_amplifier_at_zero_and_disarmed(device):
    dev, _ = device
    svc = hil(dev.bus, "--controller", "lqr", "--duration", "60", "--no-telemetry",
              "--config", TOLERANT)  # fmt: skip
    wait_until(lambda: _running(dev), "service never got going")
    svc.send_signal(signal.SIGTERM)
    out, err = svc.communicate(timeout=30)
    assert svc.returncode == 0, err
    assert "SAFE" in out
    st = dev.ask("status")
    assert not st["enabled"] and st["motor_v"] == [0.0, 0.0] and not st["watchdog_expired"]


@pytest.mark.realtime
def test_sigkill_lets_the_device_watchdog_zero_the_outputs(device):
    dev, _ = device
    svc = hil(dev.bus, "--controller", "lqr", "--duration", "60", "--no-telemetry")
    wait_until(lambda: _running(dev), "service never got going")
    svc.kill()
    svc.communicate(timeout=30)
    st = wait_until(
        lambda: (s := dev.ask("status"))["watchdog_expired"] and s, "watchdog never tripped"
    )
    assert st["motor_v"] == [0.0, 0.0]
    assert st["trip_latency_s"] <= 0.050 + 0.002


def test_no_heartbeat_no_start(netns):
    proc = hil(fresh_bus_spec(), "--controller", "ipd", "--no-telemetry")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert "FAULT (no heartbeat" in out and "Traceback" not in err


def in_process(dev, controller, overrides=None, seconds=5.0):
    cfg = load_config(overrides=merge(IN_PROCESS, overrides or {}))
    backend = CanBackend.from_config(cfg, dev.bus, lockstep=False)
    svc = Service(cfg, backend, controller, make_reference("circle", cfg.references),
                  NoTelemetry(), duration=seconds, lockstep=False)  # fmt: skip
    try:
        return svc.run()
    finally:
        backend.close()


def assert_device_safe_after_clear(dev):
    """With every frame dropped the service cannot reach the device: its watchdog must
    have zeroed the outputs instead."""
    dev.ask("clear_faults")
    try:
        st = wait_until(lambda: (s := dev.ask("status")) and s["watchdog_expired"] and s, "no trip")
    except TimeoutError:
        s = dev.ask("status")
        raise TimeoutError(f"no trip: {s}") from None
    assert st["motor_v"] == [0.0, 0.0]


# the stale limit of tolerant.yaml, where timing is not the subject
STALE_RIDDEN_OUT = {"service": {"stale_limit_s": 0.2}}


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)
def test_nan_output_faults_and_makes_safe(device):
    dev, _ = device
    res = in_process(dev, NaNAfter(make_controller("lqr", load_config()), 100), STALE_RIDDEN_OUT)
    assert res.state is State.FAULT and "not finite" in res.fault
    assert len(res.log["t"]) == 100  # the NaN never reached the amplifier
    assert_device_safe(dev)


GAP = {"target": "bus", "kind": "drop", "probability": 1.0, "at_s": 1.5}  # frames stop


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)  # only the service's own check may fire
def test_stale_samples_fault(device):
    dev, _ = device
    assert dev.ask("fault", fault=GAP)["ok"]
    res = in_process(dev, make_controller("lqr", load_config()))
    assert res.state is State.FAULT and "stale encoder sample" in res.fault
    assert 0.5 < res.log["t"][-1] < 2.0  # it flew until the frames stopped
    assert_device_safe_after_clear(dev)


# the phase lock off (the default) and on: a gap must end the same way with either
LEADS = pytest.mark.parametrize("lead", [None, 0.00015], ids=["unlocked", "locked"])


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)  # the service's hold is under test
@LEADS
def test_a_25_ms_device_gap_is_ridden_through_and_counted(device, lead):
    """Nothing from the device for 25 ms (every frame lost both ways, on the device's
    clock) is held through, counted, and the run ends SAFE. The stale limit is 50 ms
    here, not the default 40: this VM adds stalls of 15 ms and more on top of the gap
    (seen: 40.2 ms on a fresh-clone CI run), and the hold, not the default's margin, is
    under test; so the device's watchdog is the tolerant 0.5 s, not 50 ms, which the gap
    and such a stall together reached once (a fresh-clone CI run). The 60 ms gap below
    faults at the defaults. With the phase lock on, the gap's samples (none) move no
    deadline, and the first one after it does not throw the lock."""
    dev, _ = device
    gap = {"target": "bus", "kind": "drop", "probability": 1.0, "at_s": 1.5, "for_s": 0.025}
    assert dev.ask("fault", fault=gap)["ok"]
    over = {"service": {"stale_limit_s": 0.05, "sample_lead_s": lead}}
    res = in_process(dev, make_controller("lqr", load_config()), over, seconds=3.0)
    assert res.state is State.SAFE, res.fault
    assert res.holds >= 3 and 0.015 <= res.max_age_s < 0.05  # the gap, seen at 5 ms steps


@pytest.mark.realtime
@LEADS
def test_a_60_ms_device_gap_faults(device, lead):
    dev, _ = device
    gap = {"target": "bus", "kind": "drop", "probability": 1.0, "at_s": 1.5, "for_s": 0.06}
    assert dev.ask("fault", fault=gap)["ok"]
    over = {"service": {"sample_lead_s": lead}}
    res = in_process(dev, make_controller("lqr", load_config()), over, seconds=3.0)
    assert res.state is State.FAULT and "stale encoder sample" in res.fault
    # the gap starts 1.5 s after the injection, on the device's clock; the service arms
    # some time after that (up to 1 s on a loaded VM), so the fault falls in (0.5, 2.0)
    assert 0.5 < res.log["t"][-1] < 2.0  # it flew until the frames stopped
    assert_device_safe(dev)


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)
def test_clamps_bound_every_applied_voltage(device):
    dev, _ = device
    # 8 V cannot lift the arm: pinned at its clamp, which supervision rightly calls a
    # fault (saturated_still); this test is about the clamp alone
    over = {"safety": {"max_motor_volts": [8.0, 3.0]}, "supervision": {"saturated_still": False},
            **STALE_RIDDEN_OUT}  # fmt: skip
    res = in_process(dev, make_controller("lqr", load_config()), over, seconds=3.0)
    assert res.state is State.SAFE
    assert np.abs(res.log["u_cmd_theta"]).max() > 8.0  # it asked for more ...
    assert np.abs(res.log["u_theta"]).max() <= 8.0  # ... and never got it
    assert np.abs(res.log["u_psi"]).max() <= 3.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--controller", "pid"], "unknown controller 'pid'"),
        (["--controller", "ipd", "--reference", "nope.csv"], "reference nope.csv"),
        (
            ["--controller", "ipd", "--duration", "-1"],
            "argument --duration: must be a positive number",
        ),
        (["--controller", "ipd", "--rig", "a/b"], "service.rig"),
        (["--controller", "ipd", "--period", "0.1"], "run.period_s"),
        (["--controller", "ipd", "--bus", "nosuch:1"], "unknown interface 'nosuch'"),
        (["--controller", "ipd", "--log", "/nonexistent/run.csv"], "--log /nonexistent/run.csv"),
    ],
)
def test_bad_cli_input_is_one_line(args, message):
    proc = subprocess.run([sys.executable, "-m", "heli_hil", "--bus", "virtual", *args],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["record", "--out", "x.txt"], "recordings are MCAP files"),
        (["plot", "missing.mcap", "--out", "o"], "missing.mcap: cannot read"),
        (["echo", "--every", "0"], "--every must be at least 1"),
        (["record", "--out", "/nonexistent/r.mcap"], "--out /nonexistent/r.mcap: cannot write"),
    ],
)
def test_bad_telemetry_cli_input_is_one_line(args, message, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "heli_hil.tools.telemetry_cli", *args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.device_args("--lockstep")
def test_a_refused_run_flies_nothing_and_keeps_the_old_log(device, tmp_path):
    """A run the device refuses (here: lockstep device, real-time service) leaves an
    existing --log file as it was, and the device never saw a session."""
    dev, _ = device
    log = tmp_path / "earlier.csv"
    log.write_text("t,theta\n0,1\n")
    proc = hil(dev.bus, "--controller", "ipd", "--no-telemetry", "--log", str(log))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "runs in lockstep" in err and out == ""
    assert log.read_text() == "t,theta\n0,1\n"
    st = dev.ask("status")
    assert st["session"] == 0 and st["rx_count"] == 0
