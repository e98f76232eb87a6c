"""A user's own controller (docs/controllers.md): loaded by name, file, module or entry
point the same in every tool; held to the contract by the service over a real bus
(lockstep heli-devsim), offline and by the preflight; the example plugin installed."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from heli_hil import cli
from heli_hil.config import ConfigError, load_config
from heli_hil.contract import CheckedController, ControllerFault
from heli_hil.controllers.base import Controller
from heli_hil.controllers.registry import controller_class, make_controller
from heli_hil.references import RefSample
from heli_hil.tools import experiment
from heli_hil.tools.preflight import preflight
from heli_hil.tools.simulate import simulate
from tests.harness import assert_device_safe, heli_hil, hil, jiae_against_offline

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "pd_plugin"
EXAMPLE_FILE = f"{EXAMPLE / 'heli_pd' / 'controller.py'}:GravityPD"
EXAMPLE_CONFIG = EXAMPLE / "gravity_pd.yaml"
BAD = f"{Path(__file__).parent / 'data' / 'bad_controllers.py'}"

# (class, what the one-line FAULT says)
MISBEHAVIOURS = [
    ("Raises", "raised ZeroDivisionError: float division by zero (bad_controllers.py:"),
    ("RaisesKeyboardInterrupt", "raised KeyboardInterrupt (bad_controllers.py:"),
    ("RaisesSystemExit", "raised SystemExit: 0 (bad_controllers.py:"),
    ("ReturnsNaN", "returned volts that are not finite: (nan, 0.0)"),
    ("ReturnsInf", "returned volts that are not finite: (0.0, -inf)"),
    ("WrongShape", "returned (1.0, 2.0, 3.0), not two volts"),
    ("WrongType", "the volts must be real numbers, not str/float"),
    ("ReturnsNone", "returned None, not two volts"),
    ("Slow", "overran its budget 5 steps in a row"),
    ("BlocksPastWatchdog", "blocked in step for 1.5"),
    ("BlocksForever", "past service.controller_timeout_s (2 s): interrupted"),
    ("RenamesInternals", "changed its internals' names"),
    ("WordyInternals", "gave internals that are not all numbers"),
]
UNBUILDABLE = [
    ("FailsToBuild", "building it failed: RuntimeError: no calibration file"),
    ("ExitsWhileBuilding", "building it failed: SystemExit: no rig found"),
    ("FailsToReset", "reset failed: ValueError: reset is not implemented"),
]


def test_every_spec_form_names_a_controller(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    assert controller_class("ipd").name == "ipd"
    assert controller_class("ipd_mfddc").name == "ipd_mfdc"  # the paper's spelling
    assert controller_class("heli_hil.controllers.lqr:LQR").name == "lqr"
    assert controller_class(EXAMPLE_FILE).name == "gravity_pd"
    assert controller_class("heli_pd.controller:GravityPD").name == "gravity_pd"


@pytest.mark.parametrize(
    "spec, says",
    [
        ("pidd", "unknown controller 'pidd' (choose from lqr, oflc, ipd"),
        ("missing.py:X", "controller missing.py:X: no such file missing.py"),
        ("json:X", "json has no class 'X'"),
        ("json:JSONDecoder", "is not a subclass of heli_hil.controllers.base.Controller"),
        ("no_such_module.x:X", "no module named 'no_such_module.x'"),
    ],
)
def test_a_bad_spec_is_one_line_naming_it(spec, capsys, says):
    assert cli.main(["--backend", "sim", "--controller", spec, "--no-telemetry"]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1, err


def test_a_broken_file_and_bad_parameters_are_one_line(tmp_path, capsys):
    broken = tmp_path / "broken.py"
    broken.write_text("from heli_hil.controllers.base import Controller\nclass X(Controller:\n")
    assert cli.main(["--backend", "sim", "--controller", f"{broken}:X", "--no-telemetry"]) == 2
    err = capsys.readouterr().err
    assert "cannot load" in err and "SyntaxError" in err and "broken.py:2" in err, err
    bad = tmp_path / "bad.yaml"
    bad.write_text("controllers:\n  gravity_pd:\n    kp: [19.0, x]\n    kd: [7.5, 11.9]\n")
    for config, says in (
        (
            None,
            "controllers.gravity_pd.kp: Field required (the config has no "
            "section controllers.gravity_pd)",
        ),
        (bad, "controllers.gravity_pd.kp.1: expected a number, got 'x'"),
    ):
        with pytest.raises(ConfigError) as exc:
            make_controller(EXAMPLE_FILE, load_config(config))
        assert says in str(exc.value)
    with pytest.raises(ConfigError, match=r"controllers\.x must be a mapping of parameters"):
        load_config(overrides={"controllers": {"x": 3}})


@pytest.mark.parametrize("cls, says", MISBEHAVIOURS)
def test_the_offline_loop_holds_a_controller_to_the_contract(cls, says):
    cfg = load_config()
    ctrl = make_controller(f"{BAD}:{cls}", cfg)
    checked = CheckedController(ctrl, budget_s=cfg.service.controller_budget_s, overruns=5,
                                timeout_s=2.0, watchdog_s=1.0)  # fmt: skip
    with checked, pytest.raises(ControllerFault) as exc:
        simulate(cfg, checked, "circle", "nominal", duration=3.0)
    assert says in str(exc.value)


@pytest.mark.parametrize("cls, says", MISBEHAVIOURS)
@pytest.mark.device_args("--lockstep")
def test_the_service_survives_a_bad_controller(device, cls, says):
    """Issue bar: FAULT naming it in one line, 0 V and disabled on the device, exit 1,
    no traceback; a controller blocked past the device's watchdog is said to be."""
    dev, _ = device
    proc = hil(dev.bus, "--controller", f"{BAD}:{cls}", "--lockstep", "--duration", "3",
               "--no-telemetry")  # fmt: skip
    out, err = proc.communicate(timeout=60)
    first = out.splitlines()[0]
    assert proc.returncode == 1, (out, err)
    assert first.startswith("heli-hil: ") and ": FAULT (controller '" in first and says in first
    assert "Traceback" not in err, err
    st = assert_device_safe(dev)
    if cls == "BlocksPastWatchdog":  # the device's own watchdog made it safe first
        assert st["watchdog_expired"] and "the rig's watchdog expired in this run" in out


@pytest.mark.parametrize("cls", ["RaisesKeyboardInterrupt", "RaisesSystemExit"])
def test_a_controller_that_exits_or_interrupts_ends_fault_with_its_log(tmp_path, cls):
    """A KeyboardInterrupt or sys.exit(0) out of step is the controller's fault: FAULT in
    one line, exit 1 (not 130 with a traceback, nor a silent 0), and the log written up
    to the half-second where it broke."""
    log = tmp_path / "k.csv"
    proc = heli_hil("--backend", "sim", "--lockstep", "--no-telemetry", "--controller",
                    f"{BAD}:{cls}", "--duration", "2", "--log", str(log))  # fmt: skip
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, (out, err)
    assert out.startswith(f"heli-hil: {cls_name(cls)} on circle: FAULT (controller '"), out
    assert "Traceback" not in err, err
    t = np.genfromtxt(log, delimiter=",", names=True)["t"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.495), t[-1]  # the steps before it


def cls_name(cls: str) -> str:
    return controller_class(f"{BAD}:{cls}").name


class CtrlC(Controller):
    """Sends its own process a SIGINT, as a Ctrl-C in the terminal would."""

    name = "ctrl_c"

    def reset(self) -> None:
        pass

    def step(self, t, y, ref, u_prev):
        os.kill(os.getpid(), signal.SIGINT)
        return (0.0, 0.0)  # the signal's handler runs here, in the controller's code


def test_a_real_ctrl_c_in_a_step_is_a_stop_not_a_fault():
    """SIGINT arriving while the controller steps (where a Ctrl-C mostly lands offline)
    goes on up as the KeyboardInterrupt it always was: the contract counts only one that
    the controller raised itself."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal
    try:
        checked = CheckedController(CtrlC())
        still = RefSample((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
        with pytest.raises(KeyboardInterrupt):
            checked.step(0.0, (0.0, 0.0), still, (0.0, 0.0))
    finally:
        signal.signal(signal.SIGINT, old)


TIMEOUT_MARGIN_S = 0.2  # the alarm's delivery on this loaded VM (the old lag: up to 0.5 s)


def test_an_offline_flight_of_a_blocked_step_is_interrupted_not_hung():
    """`heli-experiment run` (simulate) holds a controller to the service's step timeout
    too: a step that blocks is a ControllerFault, not a run that never returns."""
    cfg = load_config(overrides={"service": {"controller_timeout_s": 0.3}})
    with pytest.raises(ControllerFault, match=r"controller_timeout_s \(0.3 s\): interrupted"):
        simulate(cfg, f"{BAD}:BlocksForever", "circle", "nominal", duration=1.0)
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)  # the alarm is off again


def test_a_blocked_step_is_interrupted_at_the_timeout():
    """service.controller_timeout_s (2 s) is when a blocked step is interrupted, within
    TIMEOUT_MARGIN_S, not up to a quarter of it later (the alarm's period, 0.5 s): the
    step here begins just after an alarm, which the check looking only at each alarm
    took to 2.5 s."""
    cfg = load_config()
    timeout = cfg.service.controller_timeout_s
    ctrl = make_controller(f"{BAD}:BlocksForever", cfg)
    still = RefSample((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    with (
        CheckedController(ctrl, timeout_s=timeout) as checked,
        pytest.raises(ControllerFault) as exc,
    ):
        next_alarm, _ = signal.getitimer(signal.ITIMER_REAL)
        time.sleep(next_alarm + 0.01)  # where the step begins: just after an alarm
        t0 = time.monotonic()
        checked.step(1.0, (0.0, 0.0), still, (0.0, 0.0))  # past the half-second: it blocks
    took = time.monotonic() - t0
    assert f"past service.controller_timeout_s ({timeout:g} s): interrupted" in str(exc.value)
    assert timeout <= took < timeout + TIMEOUT_MARGIN_S, took


@pytest.mark.parametrize("cls, says", UNBUILDABLE)
@pytest.mark.device_args("--lockstep")
def test_a_controller_that_cannot_be_built_is_refused_before_arming(device, cls, says):
    dev, _ = device
    proc = hil(dev.bus, "--controller", f"{BAD}:{cls}", "--lockstep", "--no-telemetry")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and says in err and len(err.strip().splitlines()) == 1, err
    st = dev.ask("status")
    assert not st["enabled"] and st["rx_count"] == 0, st  # nothing reached the device


@pytest.mark.device_args("--lockstep", "--scenario", "uncertain", "--config", str(EXAMPLE_CONFIG))
def test_a_file_controller_flies_over_the_bus_as_offline(device, tmp_path):
    """Issue bar: the example, as a file, through heli-hil over the bus (lockstep) and
    through heli-experiment run; the two agree."""
    dev, _ = device
    log = tmp_path / "run.csv"
    proc = hil(dev.bus, "--controller", EXAMPLE_FILE, "--config", str(EXAMPLE_CONFIG),
               "--lockstep", "--duration", "10", "--no-telemetry", "--log", str(log))  # fmt: skip
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, (out, err)
    assert out.startswith("heli-hil: gravity_pd on circle: SAFE")
    j_hil, j_sim, missed = jiae_against_offline(log, EXAMPLE_FILE, "circle", "uncertain",
                                                EXAMPLE_CONFIG)  # fmt: skip
    assert missed == 0 and j_hil == pytest.approx(j_sim, rel=0.02)
    assert experiment.main(["run", "--controller", EXAMPLE_FILE, "--config", str(EXAMPLE_CONFIG),
                            "--duration", "10", "--jobs", "1"]) == 0  # fmt: skip


def test_a_lockstep_flight_in_process_is_bit_equal_to_the_offline_run_from_rest(tmp_path):
    """docs/controllers.md, step 3: heli-hil --backend sim --lockstep and heli-experiment
    run --start rest on the same scenario give the same columns, bit for bit (over the
    bus the command's 1 mV steps make them differ by an encoder count now and then)."""
    log, out = tmp_path / "hil.csv", tmp_path / "off"
    config = ["--config", str(EXAMPLE_CONFIG), "--duration", "5"]
    assert cli.main(["--backend", "sim", "--lockstep", "--controller", EXAMPLE_FILE, *config,
                     "--no-telemetry", "--log", str(log)]) == 0  # fmt: skip
    rest = ["--start", "rest", "--scenario", "nominal", "--out", str(out), "--jobs", "1"]
    assert experiment.main(["run", "--controller", EXAMPLE_FILE, *config, *rest]) == 0
    hil_run = np.genfromtxt(log, delimiter=",", names=True)
    offline = np.genfromtxt(out / "nominal_circle_gravity_pd.csv", delimiter=",", names=True)
    assert len(hil_run) == len(offline) == 1001
    for name in hil_run.dtype.names:  # every column of the log; offline adds the true angles
        assert np.array_equal(hil_run[name], offline[name]), name


def test_the_example_plugin_installs_lists_and_flies(tmp_path):
    """Issue bar: pip-installed (here into a target folder on PYTHONPATH: the venv stays
    as CI made it), it is listed and flies by its name, as the file does."""
    site = tmp_path / "site"
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(site), str(EXAMPLE)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert pip.returncode == 0, pip.stderr
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
    listing = heli_hil("--list-controllers", env=env, cwd=tmp_path)
    out, err = listing.communicate(timeout=60)
    assert listing.returncode == 0, err
    assert "gravity_pd" in out and "heli_pd.controller:GravityPD from heli-pd-example" in out
    logs = {}
    for spec in ("gravity_pd", EXAMPLE_FILE):
        logs[spec] = tmp_path / f"{len(logs)}.csv"
        run = heli_hil("--backend", "sim", "--lockstep", "--controller", spec, "--config",
                       str(EXAMPLE_CONFIG), "--duration", "5", "--no-telemetry", "--log",
                       str(logs[spec]), env=env, cwd=tmp_path)  # fmt: skip
        out, err = run.communicate(timeout=120)
        assert run.returncode == 0 and "gravity_pd on circle: SAFE" in out, (out, err)
    a, b = (np.genfromtxt(p, delimiter=",", names=True) for p in logs.values())
    assert a.dtype.names == b.dtype.names and all(
        np.array_equal(a[n], b[n]) for n in a.dtype.names if n != "t"
    ) and len(a) > 900  # fmt: skip


def experiment_run(*controllers: str) -> subprocess.CompletedProcess:
    """`heli-experiment run` of `controllers` on a pool of two (a child process with a
    timeout: a pool's hang, were it back, fails the test instead of the suite)."""
    return subprocess.run(
        [sys.executable, "-m", "heli_hil.tools.experiment", "run", "--controller",
         ",".join(controllers), "--duration", "2", "--jobs", "2"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def test_experiment_run_reports_a_faulted_flight_and_flies_the_others():
    """A controller's SystemExit in a pool worker (two flights, two jobs) ended the
    worker and left the pool waiting for it for ever: now its flight is one FAULT
    line, the others are flown and tabled, exit 1."""
    proc = experiment_run(f"{BAD}:RaisesSystemExit", "ipd")
    out = proc.stdout
    assert proc.returncode == 1, (out, proc.stderr)
    faults = [line for line in out.splitlines() if line.startswith("FAULT: ")]
    assert len(faults) == 1 and "controller 'raises_system_exit' raised SystemExit: 0" in faults[0]
    assert "│ iPD " in out and "2 run(s) in" in out and "1 FAULT" in out, out
    assert "ending without waiting" not in proc.stderr, proc.stderr  # the pool's own, joined


def test_experiment_run_ends_when_a_worker_process_dies():
    """A controller that ends its process (os._exit) in a worker: one line, not a pool
    waiting for ever for the worker's result."""
    proc = experiment_run(f"{BAD}:EndsItsProcess", "ipd")
    err = proc.stderr.strip()
    assert proc.returncode == 2 and "a worker process died during the flights" in err, err
    assert len(err.splitlines()) == 1, err


@pytest.mark.parametrize(
    "command",
    [("heli_hil", "--backend", "sim", "--lockstep", "--no-telemetry", "--duration", "2"),
     ("heli_hil.tools.experiment", "preflight", "--duration", "2")],
)  # fmt: skip
def test_a_thread_left_running_is_named_and_does_not_keep_the_process(command, tmp_path):
    """A controller's thread (not a daemon, an hour long) kept heli-hil and the preflight
    alive for ever after the rig was safe, even past SIGTERM: now they end with their
    own exit code, the thread named in one line (heli_hil.commandline.leave)."""
    module, *args = command
    proc = subprocess.run(
        [sys.executable, "-m", module, *args, "--controller", f"{BAD}:StartsAThread"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    assert "SAFE" in proc.stdout or "preflight PASSED" in proc.stdout, proc.stdout
    last = proc.stderr.strip().splitlines()[-1]
    assert "ending without waiting for" in last and "'left_running'" in last, proc.stderr


def test_preflight_passes_a_shipped_controller(capsys):
    assert experiment.main(["preflight", "--controller", "ipd_mfdc", "--duration", "4"]) == 0
    out = capsys.readouterr().out
    assert "preflight PASSED" in out and "FAIL" not in out


# the four that fly all 12 flights of 3 runs, as short as their check allows (each step
# hands over to the contract's thread: on CI's loaded vCPUs 2 s flights took 66-102 s):
# any two runs of the unseeded noise or the unreset integral differ; full volts from
# the start ride the clamp the whole flight, past CLAMP_RIDE_S (1 s); every sleeping
# step is 0.7 ms or more (the preflight times 2 of its 3 runs: 1200 steps at 0.25 s)
FLIES_EVERY_FLIGHT_S = {"Unseeded": 0.5, "ForgetfulReset": 0.5, "RidesTheClamp": 1.5,
                        "SlowButWithinBudget": 0.25}  # fmt: skip


@pytest.mark.parametrize(
    "cls, check",
    [*((c, "no exception") for c, _ in MISBEHAVIOURS if c != "BlocksForever"),
     *((c, "builds from its config") for c, _ in UNBUILDABLE),
     ("Unseeded", "deterministic"), ("ForgetfulReset", "reset resets"),
     ("SlowButWithinBudget", "step p99 within 10%"), ("RidesTheClamp", "clamps not ridden")],
)  # fmt: skip
def test_preflight_catches_each_misbehaviour_before_any_flight(cls, check):
    """(BlocksForever: the same interrupt as the service's, tested there.) The 0.7 ms
    step is judged with a 10 ms budget that must be overrun 50 times in a row, and a
    1 s device watchdog (one step longer than the watchdog is a contract fault too): on
    this loaded VM (the suite, the qemu guest beside it) five 0.7 ms sleeps in a row
    outlasted even a 4 ms budget, and one stalled past the 50 ms watchdog, and then the
    contract, not the p99, failed it; half a second of stall is far beyond what the
    machine shows."""
    over = {"run": {"duration_s": FLIES_EVERY_FLIGHT_S.get(cls, 2.0)}}
    if cls == "SlowButWithinBudget":
        over["service"] = {"controller_budget_s": 0.01, "controller_overruns": 50}
        over["device"] = {"watchdog_timeout_s": 1.0}
    _, checks = preflight(load_config(overrides=over), f"{BAD}:{cls}")
    failed = [c.name for c in checks if c.passed is False]
    assert failed and failed[0].startswith(check), checks  # the first to fail is its own


@pytest.mark.parametrize("cls", ["Raises", "RaisesSystemExit", "RaisesKeyboardInterrupt"])
def test_preflight_exits_1_on_a_failure(capsys, cls):
    rc = experiment.main(["preflight", "--controller", f"{BAD}:{cls}", "--duration", "2"])
    assert rc == 1 and "preflight FAILED" in capsys.readouterr().out


def test_overruns_short_of_a_fault_are_said_with_their_share_and_the_longest(capsys):
    """A controller over its budget now and then (never 5 steps in a row) flies on, SAFE;
    the summary says in how many of the steps, and the longest step."""
    args = ["--backend", "sim", "--lockstep", "--controller", f"{BAD}:SlowSometimes",
            "--duration", "1", "--no-telemetry"]  # fmt: skip
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    note = next(x for x in out.splitlines() if "overran its budget" in x)
    said = re.search(r"in (\d+) of (\d+) step\(s\), the longest (\d+\.\d+) ms", note)
    assert said, note
    over, steps, longest = int(said[1]), int(said[2]), float(said[3])
    assert over >= 4 and steps == 201 and longest >= 3.0, note  # a VM stall may add to both
    assert "(service.controller_budget_s 1 ms)" in note
