"""The `sim` backend: the simulated rig in the service's own process (no bus, no root,
no network namespace), in lockstep and in real time, through the service's whole loop."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from heli_hil.config import load_config
from heli_hil.controllers.registry import make_controller
from heli_hil.device_sim.board_backend import SimBackend
from heli_hil.device_sim.faults import parse_fault
from heli_hil.metrics import j_iae
from heli_hil.references import make_reference
from heli_hil.safety import State
from heli_hil.service import Service
from heli_hil.telemetry import NoTelemetry
from heli_hil.tools.simulate import simulate
from tests.harness import TOLERANT


def fly(cfg, backend, controller, seconds, lockstep):
    svc = Service(cfg, backend, make_controller(controller, cfg),
                  make_reference("circle", cfg.references), NoTelemetry(),
                  duration=seconds, lockstep=lockstep)  # fmt: skip
    return svc.run()


def test_lockstep_through_the_service_is_the_offline_simulation():
    """The service's loop, clamp, guard and health checks over the sim backend give the
    offline closed loop's J_IAE: the same plant, noise and disturbance draws."""
    cfg = load_config()
    res = fly(cfg, SimBackend(cfg, lockstep=True, scenario="uncertain"), "ipd", 20.0, True)
    assert res.state is State.SAFE, res.fault
    run = simulate(cfg, "ipd", "circle", "uncertain", duration=20.0)
    d = run.data
    j_off = j_iae(run.t, d["theta"] - d["theta_ref"], d["psi"] - d["psi_ref"])
    assert res.j_iae() == pytest.approx(j_off, rel=1e-6)


@pytest.mark.parametrize("cls", ["Raises", "WrongShape", "BlocksForever"])
def test_a_bad_controller_ends_fault_with_the_board_at_0_v(cls):
    """The contract on the in-process backend (docs/controllers.md): FAULT naming the
    controller, the simulated board at 0 V. (The step timeout cut to 0.2 s: the blocked
    step sleeps an hour, and the alarm interrupts it on this, the main, thread.)"""
    cfg = load_config(overrides={"service": {"controller_timeout_s": 0.2}})
    b = SimBackend(cfg, lockstep=True)
    bad = Path(__file__).parent / "data" / "bad_controllers.py"
    res = fly(cfg, b, f"{bad}:{cls}", 3.0, True)
    assert res.state is State.FAULT and res.fault.startswith("controller '"), res.fault
    assert b.board.outputs == (0.0, 0.0)


def test_an_amplifier_fault_is_detected_in_process():
    """Fault injection without a bus: a dead pitch amplifier under the loop is caught by
    the supervision's actuator check and ends at 0 V."""
    cfg = load_config()
    b = SimBackend(cfg, lockstep=True)
    b.board.hw.faults.add(
        parse_fault({"target": "amplifier.pitch", "kind": "dead", "at_s": 3.0}), 0.0
    )
    res = fly(cfg, b, "ipd", 10.0, True)
    assert res.state is State.FAULT and res.detection is not None
    assert res.detection.check == "actuator", res.fault
    assert 2.99 <= res.log["t"][-1] < 3.2  # caught within a few cycles of 3.0 s
    assert b.board.outputs == (0.0, 0.0)


@pytest.mark.realtime
def test_heli_hil_backend_sim_flies_in_real_time_on_the_boards_clock():
    """At the tolerant limits: the board's clock pacing the loop is under test, not its
    50 ms watchdog against this VM's stalls (one expired it on a fresh-clone CI run)."""
    proc = subprocess.run(
        [sys.executable, "-m", "heli_hil", "--backend", "sim", "--controller", "ipd",
         "--duration", "3", "--no-telemetry", "--config", str(TOLERANT)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SAFE" in proc.stdout and "cycles" in proc.stdout


def test_the_timing_says_where_each_cycle_went():
    """Every stage of the cycle is timed: the stages up to the write make up the compute
    time (the rest of the wake-up-to-write interval is the few clock reads between
    them), and log, the watching checks and telemetry come after it."""
    cfg = load_config()
    res = fly(cfg, SimBackend(cfg, lockstep=True), "ipd_mfdc", 2.0, True)
    t = res.timing
    assert res.state is State.SAFE, res.fault
    assert list(t.stages_us) == ["read", "checks", "reference", "controller", "guard",
                                 "write", "log", "watch", "telemetry"]  # fmt: skip
    up_to_write = sum(t.stages_us[s][0] for s in list(t.stages_us)[:6])
    assert all(p50 > 0 for p50, _, _ in list(t.stages_us.values())[1:5])  # real work, timed
    assert 0.5 * t.compute_us[0] <= up_to_write <= 1.5 * t.compute_us[0] + 5
    assert all(p50 <= p99 <= top for p50, p99, top in t.stages_us.values())
    timing = t.as_dict()
    assert timing["controller_p50_us"] == t.stages_us["controller"][0]


def test_a_reader_gone_before_the_summary_loses_no_log_and_shows_no_traceback(tmp_path):
    """`heli-hil ... | head`: the summary comes after the disarm; a closed stdout then
    is no error, and the --log file is written before it."""
    from tests.harness import heli_hil

    log = tmp_path / "run.csv"
    proc = heli_hil("--backend", "sim", "--lockstep", "--controller", "ipd", "--duration", "2",
                    "--no-telemetry", "--log", str(log))  # fmt: skip
    proc.stdout.close()  # the reader goes away before the flight ends
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0 and "Traceback" not in err, err
    assert len(log.read_text().splitlines()) == 402  # header + 401 cycles


class _Writes(SimBackend):
    """The sim backend, keeping every command the service wrote to it."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.writes: list[tuple[float, float]] = []

    def write(self, motor_volts):
        self.writes.append(motor_volts)
        super().write(motor_volts)


@pytest.mark.parametrize(
    ("fault", "check", "logged"),
    [
        ({"target": "encoder.pitch", "kind": "off"}, "jump", False),  # a gate
        ({"target": "encoder.pitch", "kind": "stuck"}, "frozen", True),  # the watch
    ],
    ids=["gate", "watch"],
)
def test_a_gate_stops_the_command_it_trips_on_and_the_watch_follows_it(fault, check, logged):
    """A check one sample can trip (a gate) trips before the controller flies on that
    sample: the sample is in no row and no command answers it. A check that needs a hold
    (the watch) trips after the cycle's command is written and logged: its sample is the
    log's last row. Either way every logged row's command reached the rig, in order, and
    nothing else did but the disarm's 0 V. The logged samples, replayed through the same
    checks on the volts in force, trip on the last row exactly when it was logged."""
    from heli_hil.backends.base import BackendStatus
    from heli_hil.supervision import HealthFault, HealthMonitor

    cfg = load_config()
    b = _Writes(cfg, lockstep=True, scenario="uncertain")
    b.board.hw.faults.add(parse_fault({"at_s": 3.0, **fault}), 0.0)
    res = fly(cfg, b, "ipd_mfdc", 6.0, True)
    assert res.state is State.FAULT and res.detection is not None, res.fault
    assert res.detection.check == check, res.fault
    log = res.log
    last = log["t"][-1] if logged else log["t"][-1] + cfg.run.period_s
    assert res.tripped_t == pytest.approx(last)  # the cycle that tripped, logged or not
    rows = list(zip(log["u_theta"], log["u_psi"], strict=True))
    assert b.writes[: len(rows)] == rows and set(b.writes[len(rows) :]) <= {(0.0, 0.0)}
    replay = HealthMonitor.from_config(cfg)
    u_prev, tripped_at = (0.0, 0.0), None
    for i, (t, th, ps) in enumerate(zip(log["t"], log["theta"], log["psi"], strict=True)):
        try:
            replay.check(t, (th, ps), u_prev, BackendStatus(enabled=True))
        except HealthFault as exc:
            assert exc.check == check
            tripped_at = i
            break
        u_prev = rows[i]
    assert tripped_at == (len(rows) - 1 if logged else None)
