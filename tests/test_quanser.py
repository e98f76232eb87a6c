"""The quanser backend end to end, as `heli-hil --backend quanser` processes against the
FAKE Quanser board process (device_sim.fake_quanser; no real board exists here): the
flight, SIGKILL, a stalled loop, a board without an expiration state, and refusals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from heli_hil.config import load_config
from heli_hil.tools.devclient import FakeBoardProcess
from tests.harness import TOLERANT, heli_hil, jiae_against_offline, wait_until
from tests.rigs import fresh_board_spec


@pytest.fixture
def board(request):
    marker = request.node.get_closest_marker("device_args")
    fb = FakeBoardProcess(fresh_board_spec(), *(marker.args if marker else ()))
    yield fb
    fb.stop()


def quanser_hil(board: FakeBoardProcess | None, *args: str, env=None) -> subprocess.Popen:
    """`heli-hil --backend quanser` on the fake board `board` (its environment)."""
    where = ("--board", board.board) if board is not None else ()
    return heli_hil("--backend", "quanser", "--no-telemetry", *args, *where,
                    env=env if env is not None else board.env)  # fmt: skip


def assert_board_left_safe(board: FakeBoardProcess) -> dict:
    st = board.ask("inspect")
    assert st["motor_v"] == [0.0, 0.0] and st["outputs_v"] == [0.0, 0.0], st
    assert not st["card_open"] and st["tasks"] == 0 and not st["task_running"], st
    assert not st["watchdog_running"], st
    return st


def flying(board: FakeBoardProcess) -> bool:
    st = board.ask("inspect")
    return st["task_running"] and st["samples_served"] > 100 and st["motor_v"] != [0.0, 0.0]


def test_without_the_sdk_it_says_what_is_missing_and_exits_2():
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = quanser_hil(None, "--controller", "ipd", "--duration", "1", env=env)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "quanser.hardware" in lines[0] and "install" in lines[0], err


MISSED_AT_MOST = 0.1  # of the cycles: a VM that stole more did not run the loop


@pytest.mark.realtime
@pytest.mark.device_args("--scenario", "uncertain")
def test_flies_the_uncertain_plant_as_the_offline_simulation_does(board, tmp_path):
    """The issue's bar: ipd_mfdc on the circle for 80 s, paced by the fake board's clock,
    J_IAE within 20 % of the offline simulation of the same cycles (a cycle this VM
    made the loop miss holds its volts offline too); the board left at 0 V, its task
    deleted, watchdog stopped and card closed. (Tolerant limits: this VM stalls up to
    260 ms.) A flight that missed more than 10 % of its cycles (a CI run here missed
    15 %, with both J_IAE twice their usual) says more of the VM than of the chain: it
    is flown once more, and that flight is judged."""
    for attempt in (1, 2):  # a fresh board each: the offline run starts from rest
        fb = board if attempt == 1 else FakeBoardProcess(fresh_board_spec(), "--scenario",
                                                         "uncertain")  # fmt: skip
        try:
            j_hil, j_sim, missed, cycles, out = _fly_80_s(fb, tmp_path / f"run{attempt}.csv")
        finally:
            if fb is not board:
                fb.stop()
        if missed <= MISSED_AT_MOST * (cycles + missed):
            break
    assert abs(j_hil - j_sim) <= 0.2 * j_sim, (j_hil, j_sim, f"flight {attempt}", out)


def _fly_80_s(board: FakeBoardProcess, log: Path) -> tuple[float, float, int, int, str]:
    """J_IAE flown and offline, cycles missed and run, and the summary, of one flight
    that ended SAFE with the board left safe."""
    proc = quanser_hil(board, "--controller", "ipd_mfdc", "--reference", "circle",
                    "--duration", "80", "--config", str(TOLERANT), "--log", str(log))  # fmt: skip
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, (out, err)
    st = assert_board_left_safe(board)
    t = np.genfromtxt(log, delimiter=",", names=True)
    cycles = len(t["t"])
    assert st["samples_served"] >= cycles  # every cycle ran on a sample of the board's clock
    assert np.all(np.diff(t["t"]) > 0) and abs(t["t"][-1] - 80.0) < 0.01
    j_hil, j_sim, missed = jiae_against_offline(log, "ipd_mfdc", "circle", "uncertain")
    return j_hil, j_sim, missed, cycles, out


def wait_flying(board: FakeBoardProcess, proc: subprocess.Popen) -> None:
    """Until the service flies on the board; its own words if it ended before that."""
    wait_until(lambda: flying(board) or proc.poll() is not None, "never flew")
    if proc.poll() is not None:
        out, err = proc.communicate()
        pytest.fail(f"the service ended before it flew: {out} {err}")


@pytest.fixture
def freshness(tmp_path) -> str:
    """A config with the tolerant freshness limit (0.2 s) and task buffer (0.5 s): for
    tests of the board's watchdog and of the ways out, which a VM stall of the service
    must not end early (both seen on fresh-clone CI runs: a stale sample, and a 0.1 s
    buffer overflowed 24 cycles in); the board's 50 ms watchdog stays at its default."""
    path = tmp_path / "freshness.yaml"
    path.write_text("service: {stale_limit_s: 0.2}\nquanser: {buffer_s: 0.5}\n")
    return str(path)


@pytest.mark.realtime
def test_sigkill_lets_the_board_watchdog_set_zero_volts(board, freshness):
    proc = quanser_hil(board, "--controller", "ipd", "--duration", "60", "--config", freshness)
    wait_flying(board, proc)
    killed_at = board.ask("inspect")["time_s"]  # on the board's clock, just before the kill
    proc.kill()
    proc.wait(timeout=10)
    st = wait_until(lambda: (s := board.ask("inspect"))["watchdog_expired"] and s, "no expiry")
    timeout = load_config().quanser.watchdog_s
    assert st["watchdog_expired_at_s"] - killed_at <= timeout + 0.01  # + a reload in flight
    assert st["motor_v"] == [0.0, 0.0] and not st["card_open"]
    # the next run is refused until the latch is cleared on purpose
    again = quanser_hil(board, "--controller", "ipd", "--duration", "1")
    out, err = again.communicate(timeout=60)
    assert again.returncode == 1 and "latched" in out and "--clear-watchdog" in out, (out, err)
    # (at limits that ride out a VM stall: this run is about the latch, not the timing)
    cleared = quanser_hil(board, "--controller", "ipd", "--duration", "1", "--clear-watchdog",
                       "--config", str(TOLERANT))  # fmt: skip
    out, err = cleared.communicate(timeout=60)
    assert cleared.returncode == 0 and "cleared the board's latched watchdog" in out, (out, err)


@pytest.mark.realtime
def test_a_stalled_loop_is_a_buffer_overflow_fault(board, tmp_path):
    """Stopped (SIGSTOP) past the 0.1 s task buffer, with a watchdog longer than that:
    the board's buffer overflows, and the run ends FAULT saying so, at 0 V."""
    cfg = tmp_path / "long_watchdog.yaml"
    cfg.write_text("quanser: {watchdog_s: 1.0}\nservice: {stale_limit_s: 1.0}\n")
    proc = quanser_hil(board, "--controller", "ipd", "--duration", "30", "--config", str(cfg))
    wait_flying(board, proc)
    os.kill(proc.pid, signal.SIGSTOP)
    wait_until(lambda: board.ask("inspect")["overflowed"], "the buffer never overflowed")
    os.kill(proc.pid, signal.SIGCONT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, (out, err)
    assert "FAULT" in out and "sample buffer overflowed" in out, out
    assert_board_left_safe(board)


@pytest.mark.realtime
@pytest.mark.device_args("--no-expiration-state")
@pytest.mark.parametrize("ending", ["end", "sigterm"])
def test_a_board_without_an_expiration_state_still_ends_at_zero_volts(board, ending, freshness):
    seconds = "3" if ending == "end" else "60"
    proc = quanser_hil(board, "--controller", "ipd", "--duration", seconds, "--config", freshness)
    if ending == "sigterm":
        wait_flying(board, proc)
        proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "SAFE" in out, (out, err)
    assert "cannot set a watchdog expiration state" in out
    st = assert_board_left_safe(board)
    assert not st["watchdog_expired"]


MONITOR = str(Path(__file__).parent / "data" / "monitor.yaml")


@pytest.mark.realtime
@pytest.mark.device_args("--config", MONITOR)
def test_a_voltage_monitor_lets_the_actuator_check_see_a_dead_amplifier(board):
    """With `quanser.monitor` wired, the backend reads the applied volts every cycle and
    the `actuator` check holds them against the command, as on the CAN rig."""
    proc = quanser_hil(board, "--controller", "ipd", "--duration", "60", "--config", MONITOR)
    wait_flying(board, proc)
    assert board.ask("fault", fault={"target": "amplifier.pitch", "kind": "dead"})["ok"]
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, (out, err)
    assert "FAULT (actuator: pitch amplifier applies 0.00 V for" in out, out
    assert_board_left_safe(board)


def test_a_monitor_on_a_channel_the_board_lacks_is_one_line_and_flies_nothing(board, tmp_path):
    cfg = tmp_path / "bad_monitor.yaml"
    cfg.write_text("quanser: {monitor: {channels: [0, 5], gain: 0.2}}\n")
    proc = quanser_hil(board, "--controller", "ipd", "--duration", "5", "--config", str(cfg))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode != 0, (out, err)
    assert "voltage monitor" in out + err and "channel 5 does not exist" in out + err
    st = assert_board_left_safe(board)
    assert st["samples_served"] == 0  # never flew


@pytest.mark.realtime
def test_a_moving_arm_is_not_armed(board):
    """Encoders are zeroed at the rest pose: a pitch that moves is refused, nothing armed."""
    drift = {"target": "encoder.pitch", "kind": "drift", "counts_per_s": 200.0}
    assert board.ask("fault", fault=drift)["ok"]
    proc = quanser_hil(board, "--controller", "ipd", "--duration", "1")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "the pitch is moving" in err, (out, err)
    assert len(err.strip().splitlines()) == 1
    st = board.ask("inspect")
    assert st["outputs_v"] == [0.0, 0.0] and not st["watchdog_running"] and st["tasks"] == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--lockstep"], "own clock: drop --lockstep"),
        (["--board", "q2_usb"], "must be TYPE:ID"),
        (["--bus", "vcan0"], "--bus is for the can backend"),
    ],
)
def test_bad_quanser_invocations_are_one_line_exit_2(args, message):
    cmd = [sys.executable, "-m", "heli_hil", "--backend", "quanser", "--controller", "ipd",
           "--no-telemetry", *args]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_no_board_is_a_clear_fault(board):
    board.stop()
    proc = quanser_hil(board, "--controller", "ipd", "--duration", "1")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "board" in out and "found" in out, (out, err)


@pytest.mark.realtime
def test_the_fake_refuses_io_after_expiry_until_cleared(board):
    """The fake's own fidelity (the vendor's documented watchdog semantics)."""
    sys.path.insert(0, str(Path(board.env["PYTHONPATH"].split(os.pathsep)[0])))
    try:
        import array

        from quanser.hardware import HIL, HILError

        kind, _, ident = board.board.partition(":")
        card = HIL(kind, ident)
        ch, volts = array.array("I", [0, 1]), array.array("d", [0.5, 0.5])
        card.watchdog_set_analog_expiration_state(ch, 2, array.array("d", [0.0, 0.0]))
        card.watchdog_start(0.02)
        card.write_analog(ch, 2, volts)
        time.sleep(0.1)  # the stall under test: no reload for 5 timeouts
        assert card.watchdog_reload() is False and card.watchdog_is_expired()
        with pytest.raises(HILError, match="expired"):
            card.write_analog(ch, 2, volts)
        assert board.ask("inspect")["outputs_v"] == [0.0, 0.0]  # the expiration state
        card.watchdog_stop()  # does not clear
        with pytest.raises(HILError):
            card.read_encoder(ch, 2, array.array("i", [0, 0]))
        card.watchdog_clear()
        card.write_analog(ch, 2, array.array("d", [0.0, 0.0]))
        with pytest.raises(HILError, match="int32"):
            card.read_encoder(ch, 2, array.array("d", [0.0, 0.0]))  # wrong buffer type
        with pytest.raises(HILError, match="does not exist"):
            card.write_analog(array.array("I", [0, 5]), 2, volts)  # no channel 5 on a Q2
        with pytest.raises(HILError, match="outside"):
            card.write_analog(ch, 2, array.array("d", [12.0, 0.0]))  # beyond the DAC
        monitor = array.array("d", [9.0, 9.0])
        card.read_analog(ch, 2, monitor)  # no monitor wired (the default): 0 V
        assert list(monitor) == [0.0, 0.0]
        with pytest.raises(HILError, match="does not exist") as exc:
            card.read_analog(array.array("I", [2]), 1, monitor)  # a Q2 has inputs 0 and 1
        assert exc.value.error_code == -121  # QERR_INVALID_ANALOG_INPUT_CHANNEL
        with pytest.raises(HILError, match="float64"):
            card.read_analog(ch, 2, array.array("i", [0, 0]))
        card.close()
        with pytest.raises(HILError, match="not open"):
            card.write_analog(ch, 2, volts)
    finally:
        sys.path.pop(0)


@pytest.mark.parametrize("cls", ["Raises", "ReturnsNaN", "Slow"])
def test_a_bad_controller_ends_fault_with_the_board_left_safe(board, freshness, cls):
    """The contract on this backend too (docs/controllers.md): FAULT naming the controller,
    exit 1, no traceback, the board at 0 V with its task, watchdog and card released."""
    bad = Path(__file__).parent / "data" / "bad_controllers.py"
    proc = quanser_hil(board, "--controller", f"{bad}:{cls}", "--duration", "3", "--config",
                       freshness)  # fmt: skip
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1 and ": FAULT (controller '" in out.splitlines()[0], (out, err)
    assert "Traceback" not in err, err
    assert_board_left_safe(board)
