"""MFDDC learned on the rig (issue 11): collect with `heli-hil --probe` against the
device simulator in lockstep over a real bus, train on the service's own data file,
fly the learned compensator, and refuse what must not be trained on."""

import signal
import subprocess
import sys

import pytest

from heli_hil import cli
from heli_hil.tools.mfdc_data import load_training_data
from tests.harness import TOLERANT, DeviceProcess, fresh_bus_spec, hil, wait_until

REFS = ("circle", "square", "harmonic")


def fly(netns, tmp_path, *args: str) -> tuple[int, str]:
    """One lockstep run of heli-hil against a fresh device (uncertain scenario): device
    time stands still between sessions, so every run gets its own device."""
    bus = fresh_bus_spec()
    dev = DeviceProcess(bus, tmp_path, "--lockstep", "--scenario", "uncertain")
    try:
        proc = hil(bus, "--lockstep", "--no-telemetry", *args)
        out, err = proc.communicate(timeout=300)
    finally:
        dev.stop()
    return proc.returncode, out + err


def jiae_deg(text: str) -> float:
    return float(text.split("J_IAE (eq. 63, measured angles): ")[1].split()[0])


def train(data, out) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "heli_hil.tools.train_mfdc", "--data", str(data), "--out", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip


def test_collect_train_and_fly_on_the_rig(netns, tmp_path):
    """The issue's end-to-end bar: probe data from the HIL service, trained, flown:
    stable and better than iPD on circle, square and harmonic (uncertain scenario)."""
    data = tmp_path / "probe.csv"
    code, text = fly(netns, tmp_path, "--probe", "--log", str(data))
    assert code == 0, text
    assert "mfdc_probe on hover: SAFE" in text  # a collection: what it collected, no J_IAE
    assert f"collected 4001 samples, t 0.000 to 20.000 s of 20 s, every cycle, into {data}" in text
    assert "the envelope held" in text and "J_IAE" not in text
    loaded = load_training_data(data)
    assert len(loaded.t) == 4001 and not loaded.gaps  # 20 s at 5 ms, every cycle

    weights = tmp_path / "learned.yaml"
    trained = train(data, weights)
    assert trained.returncode == 0, trained.stdout + trained.stderr
    assert "checks passed" in trained.stdout

    # 20 s: one lap of the circle and the square (period_s 20). J_IAE(MFDDC)/J_IAE(iPD)
    # was 0.27-0.31 over the first 10, 20 and 40 s alike (2026-12-22): a longer flight
    # compares the same thing, at twice the cost
    flown = {}
    for ref in REFS:
        for ctrl in ("ipd", "ipd_mfdc"):
            extra = ["--weights", str(weights)] if ctrl == "ipd_mfdc" else []
            log = tmp_path / f"{ctrl}_{ref}.csv"
            args = ("--controller", ctrl, "--reference", ref, "--duration", "20", "--log",
                    str(log), *extra)  # fmt: skip
            code, text = fly(netns, tmp_path, *args)
            assert code == 0, text  # SAFE: stable, no check tripped
            flown[ctrl, ref] = jiae_deg(text)
    for ref in REFS:
        assert flown["ipd_mfdc", ref] < flown["ipd", ref], (ref, flown)

    # a flight of the learned compensator is closed-loop data: it must not train
    refused = train(tmp_path / "ipd_mfdc_circle.csv", tmp_path / "again.yaml")
    assert refused.returncode == 2
    assert "closed-loop-only data" in refused.stderr and len(refused.stderr.splitlines()) == 1
    assert not (tmp_path / "again.yaml").exists()
    # and an iPD flight has no behaviour input at all
    refused = train(tmp_path / "ipd_circle.csv", tmp_path / "again.yaml")
    assert refused.returncode == 2 and "zero in the training window" in refused.stderr


def test_collection_ends_safely_at_the_envelope(netns, tmp_path):
    """A probe too strong for the rig: the envelope check ends the run near a stop
    or at a clamp (FAULT, 0 V, disarmed), and the data up to then is kept."""
    data = tmp_path / "strong.csv"
    code, text = fly(netns, tmp_path, "--probe", "0.2", "--log", str(data))
    assert code == 1, text
    assert "FAULT (envelope: " in text and "the envelope ended it at t = " in text
    rows = data.read_text().splitlines()
    assert rows[0].startswith("t,k,theta,psi") and len(rows) > 100


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--probe",), "give --log"),
        (("--probe", "--controller", "ipd", "--log", "x.csv"), "drop --controller"),
        (("--probe", "--reference", "square", "--log", "x.csv"), "drop --reference"),
        (("--probe", "-1", "--log", "x.csv"), "must be a number in (0, 10)"),
        (("--probe", "lots", "--log", "x.csv"), "--probe lots"),
        ((), "give --controller"),
    ],
)
def test_probe_mistakes_are_one_line_and_fly_nothing(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["--bus", "virtual", "--no-telemetry", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.realtime
@pytest.mark.device_args("--config", TOLERANT)  # a 50 ms stall tripped the device's watchdog on CI
def test_a_collection_stopped_by_sigterm_keeps_its_data_and_cannot_train(device, tmp_path):
    """Ctrl-C / SIGTERM mid-collection (real time): 0 V and disarmed, the cycles flown
    are in the file, and the trainer says the window is not covered."""
    dev, _ = device
    data = tmp_path / "cut.csv"
    # at the tolerant freshness and watchdog limits: VM stalls before the signal ended this
    # run early on fresh-clone CI runs; the signal, not the timing, is under test
    svc = hil(dev.bus, "--probe", "--log", str(data), "--no-telemetry", "--config", TOLERANT)
    # 3 s of commands: lifted off the stop (before that the pitch error is rightly constant)
    wait_until(lambda: svc.poll() is not None or ((s := dev.ask("status"))["enabled"]
               and s["rx_count"] > 600), "no flight")  # fmt: skip
    if svc.poll() is not None:
        pytest.fail(f"the collection ended before the signal: {svc.communicate()}")
    svc.send_signal(signal.SIGTERM)
    out, err = svc.communicate(timeout=60)
    assert svc.returncode in (0, 1), err  # SAFE, or a FAULT of the loaded VM: both honest
    assert ("mfdc_probe on hover: SAFE" in out) == (svc.returncode == 0), out
    st = wait_until(lambda: (s := dev.ask("status")) and not s["enabled"] and s, "still enabled")
    assert st["motor_v"] == [0.0, 0.0]
    loaded = load_training_data(data)
    assert 50 <= len(loaded.t) < 4001
    out_w = tmp_path / "w.yaml"
    refused = train(data, out_w)
    assert refused.returncode == 2 and "training window [8, 20] s is not inside" in refused.stderr
    assert not out_w.exists()
