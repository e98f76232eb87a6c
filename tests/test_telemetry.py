"""Telemetry as a plain Zenoh subscriber sees it (docs/telemetry.md): every sample says
`application/json` with its schema, and every state of a run is published when entered.
A real Zenoh session on 127.0.0.1, the service over the in-process sim backend."""

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh

from heli_hil import cli
from heli_hil.config import load_config
from heli_hil.controllers.registry import make_controller
from heli_hil.device_sim.board_backend import SimBackend
from heli_hil.references import make_reference
from heli_hil.safety import State
from heli_hil.service import Service
from heli_hil.telemetry import NoTelemetry, Telemetry
from heli_hil.tools import telemetry_cli
from heli_hil.tools.devclient import die_with_parent
from heli_hil.tools.recording import read_stream
from tests.harness import free_port, wait_until


def subscriber(port: int) -> tuple[zenoh.Session, list[tuple[str, str, dict]], threading.Lock]:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(c)
    got: list[tuple[str, str, dict]] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        with lock:
            got.append((str(s.key_expr), str(s.encoding), json.loads(s.payload.to_bytes())))

    session.declare_subscriber("heli/**", on_sample)
    return session, got, lock


def test_a_plain_subscriber_sees_json_with_schemas_and_every_state():
    port = free_port()
    session, got, lock = subscriber(port)
    tel = {"listen": [], "connect": [f"tcp/127.0.0.1:{port}"], "wait_for_subscriber_s": 20.0}
    cfg = load_config(overrides={"telemetry": tel, "service": {"rig": "enc"}})
    telemetry = Telemetry(cfg.telemetry, "enc")
    try:
        svc = Service(cfg, SimBackend(cfg, lockstep=True), make_controller("ipd", cfg),
                      make_reference("circle", cfg.references), telemetry,
                      duration=1.0, lockstep=True)  # fmt: skip
        res = svc.run()
        assert res.state is State.SAFE, res.fault

        def states():
            with lock:
                return [p["state"] for k, _, p in got if k.endswith("/status")]

        wait_until(lambda: "SAFE" in states(), "the final SAFE status never arrived")
    finally:
        telemetry.close()
        session.close()
    seen = states()
    order = [s for i, s in enumerate(seen) if i == 0 or seen[i - 1] != s]  # entries
    assert order == ["INIT", "ARMED", "RUNNING", "STOPPING", "SAFE"], seen
    with lock:
        encodings = {k.rsplit("/", 1)[1]: e for k, e, _ in got}
        n_state = sum(k.endswith("/state") for k, _, _ in got)
    assert encodings["state"] == "application/json;heli_hil.state"
    assert encodings["status"] == "application/json;heli_hil.status"
    # lockstep publishes far faster than 200 Hz and the publishers drop rather than
    # block, so the count is bounded, not exact (docs/telemetry.md)
    assert 0 < n_state <= res.timing.cycles


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--zenoh-listen", "bogus"],
            "(listen ['bogus'], connect []): Endpoints must be of the form",
        ),
        (["--zenoh-listen", "tcp/999.1.1.1:80"], "failed to lookup address information"),
        (["--zenoh-connect", "tcp/127.0.0.1:99999"], "telemetry.connect: endpoint"),
        (["--zenoh-listen", "tcp/127.0.0.1"], "needs HOST:PORT"),
    ],
)
def test_a_bad_zenoh_endpoint_is_one_line_without_rust_paths(args, message, capsys):
    argv = ["--backend", "sim", "--controller", "ipd", "--duration", "1", *args]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.splitlines()) == 1
    assert ".rs:" not in err and "Json5Err" not in err


@pytest.mark.parametrize(
    ("bus", "hint"),
    [("vcan0", "sudo ip link add dev vcan0 type vcan"), ("can0", "can0 is a real CAN interface")],
)
def test_a_missing_kernel_can_interface_gets_the_right_hint(bus, hint, capsys):
    if Path(f"/sys/class/net/{bus}").exists():
        pytest.skip(f"{bus} exists here")
    assert cli.main(["--bus", bus, "--controller", "ipd", "--no-telemetry"]) == 2
    err = capsys.readouterr().err
    assert hint in err and len(err.splitlines()) == 1
    assert bus != "can0" or "type vcan" not in err  # never fake a real adapter with a vcan


def test_every_subcommand_of_heli_telemetry_has_a_help_line(capsys):
    with pytest.raises(SystemExit):
        telemetry_cli.parser().parse_args(["--help"])
    out = capsys.readouterr().out
    for line in ("echo ", "record ", "plot "):
        row = next(r for r in out.splitlines() if r.strip().startswith(line))
        assert len(row.split()) > 1, row


def test_the_documented_client_follows_a_run_to_its_end(tmp_path):
    """docs/telemetry.md's "write your own client" block, run as written against a live
    service: it sees the run's states through to SAFE and exits."""
    doc = (Path(__file__).parents[1] / "docs" / "telemetry.md").read_text()
    code = doc.split("## Write your own client")[1].split("```python\n")[1].split("```")[0]
    client_py = tmp_path / "client.py"
    client_py.write_text(code)
    port = free_port()
    tel = {"listen": [f"tcp/127.0.0.1:{port}"], "connect": [], "wait_for_subscriber_s": 30.0}
    cfg = load_config(overrides={"telemetry": tel, "service": {"rig": "doc"}})
    telemetry = Telemetry(cfg.telemetry, "doc")
    client = subprocess.Popen(
        [sys.executable, str(client_py), f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, preexec_fn=die_with_parent,
    )  # fmt: skip
    try:
        svc = Service(cfg, SimBackend(cfg, lockstep=True), make_controller("ipd", cfg),
                      make_reference("circle", cfg.references), telemetry,
                      duration=2.0, lockstep=True)  # fmt: skip
        assert svc.run().state is State.SAFE
        out, err = client.communicate(timeout=60)
    finally:
        if client.poll() is None:
            client.kill()
        telemetry.close()
    assert client.returncode == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("status INIT") and lines[-1].startswith("status SAFE"), out
    assert any(line.startswith("t=") and "theta=" in line for line in lines)


def test_the_state_sample_is_wanted_as_soon_as_the_wait_sees_a_subscriber():
    """The service builds the state sample only for a subscriber (Zenoh's matching
    listener keeps the flag): once wait_for_subscriber has seen one, the first cycles'
    samples are built too, whenever the listener's callback comes (a CI recording lost
    its first samples to that race)."""
    port = free_port()
    session, _, _ = subscriber(port)
    cfg = load_config(overrides={"telemetry": {"listen": [], "connect": [f"tcp/127.0.0.1:{port}"]}})
    telemetry = Telemetry(cfg.telemetry, "enc")
    try:
        assert telemetry.wait_for_subscriber(20.0)
        assert telemetry.wants("state")
    finally:
        telemetry.close()
        session.close()
    assert not NoTelemetry().wants("state")


ENDS_WITH_A_QUEUE = """
import json, sys, threading, time, zenoh
from heli_hil.commandline import console_script

def config(**endpoints):
    c = zenoh.Config()
    c.insert_json5("scouting/multicast/enabled", "false")
    for k, v in endpoints.items():
        c.insert_json5(f"{k}/endpoints", json.dumps([v]))
    return c

def main(argv):
    pub_s = zenoh.open(config(listen=sys.argv[1]))
    pub = pub_s.declare_publisher("heli/q/state")
    sub_s = zenoh.open(config(connect=sys.argv[1]))
    got = []
    sub = sub_s.declare_subscriber("heli/q/state", lambda s: (got.append(1), time.sleep(0.001)))
    while len(got) < 20:
        pub.put(b"0" * 100)
    for _ in range(300):  # a queue the callback thread still works through at the end
        pub.put(b"0" * 100)
    sub.undeclare()
    sub_s.close()
    pub_s.close()
    return 0

console_script(main, "queue")(None)
"""


def test_a_tool_ends_without_a_warning_while_zenoh_drains_its_callback_queue(tmp_path):
    """A subscriber's callbacks run on Zenoh's own Python thread ('pyo3-closure'), which
    goes on taking the samples queued before its session closed: the tools' common end
    (heli_hil.commandline.leave) named it as a thread left running, and ended at once,
    until it waited a grace (GRACE_S) for threads that are ending anyway."""
    script = tmp_path / "queue.py"
    script.write_text(ENDS_WITH_A_QUEUE)
    proc = subprocess.run([sys.executable, str(script), f"tcp/127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "ending without waiting" not in proc.stderr, proc.stderr


def state(seq: int) -> bytes:
    """A state sample as the service publishes it (the fields a recording's reader takes)."""
    t = 0.1 * seq
    return json.dumps({"v": 2, "seq": seq, "t": t, "k": seq, "y": [0.1, 0.2], "y_ref": [0.0, 0.0],
                       "e": [0.1, 0.2], "u_cmd": [1.0, 2.0], "u": [1.0, 2.0],
                       "internals": {}}).encode()  # fmt: skip


def status(seq: int, state_: str) -> bytes:
    return json.dumps({"v": 2, "seq": seq, "state": state_, "fault": "", "controller": "ipd",
                       "device": {"enabled": False}}).encode()  # fmt: skip


def test_record_never_writes_over_a_recording(tmp_path, capsys):
    """An existing --out is refused in one line before any session, and kept as it was."""
    keep = tmp_path / "keep.mcap"
    keep.write_bytes(b"635 kB of a flight")
    assert telemetry_cli.main(["record", "--out", str(keep), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert f"--out {keep} exists, and is never written over: give another --out" in err, err
    assert len(err.splitlines()) == 1 and keep.read_bytes() == b"635 kB of a flight"


def record_a_loss(out: Path, comes_back: bool) -> tuple[int, str, str]:
    """`record --rig '*'` of a rig (this process) whose token goes after state samples 1-3;
    it comes back with 7, 8 and its end status, or the recorder gets a Ctrl-C."""
    port = free_port()
    rec = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.telemetry_cli", "record", "--rig", "*",
         "--out", str(out), "--listen", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=die_with_parent,
    )  # fmt: skip
    c = zenoh.Config()
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(c)
    try:
        assert "recording heli/*/" in rec.stdout.readline()
        token = session.liveliness().declare_token("heli/fake/alive")
        pub = session.declare_publisher("heli/fake/state")
        wait_until(lambda: pub.matching_status.matching, "the recorder's subscriber")
        for seq in (1, 2, 3):
            pub.put(state(seq))
        token.undeclare()  # gone, without its end status
        assert "fake lost at t = 0.3 s (its token went" in rec.stdout.readline()
        if comes_back:
            token = session.liveliness().declare_token("heli/fake/alive")
            for seq in (7, 8):
                pub.put(state(seq))
            session.put("heli/fake/status", status(1, "SAFE"))
        else:
            rec.send_signal(signal.SIGINT)
        stdout, stderr = rec.communicate(timeout=60)
    finally:
        session.close()
        if rec.poll() is None:
            rec.kill()
    return rec.returncode, stdout, stderr


def test_a_rig_lost_without_its_end_status_is_waited_for_and_named(tmp_path):
    """A rig whose liveliness token goes without its last status (SAFE, FAULT) is lost,
    not ended: the recorder says so, records on when it is back, and its last line names
    the loss and the state samples missing across it (exit 0: the run's end was
    recorded). Lost and not back when the recording ends (here Ctrl-C): exit 1."""
    rc, out, err = record_a_loss(tmp_path / "back.mcap", comes_back=True)
    assert rc == 0, out + err
    assert "fake back after" in out
    last = out.splitlines()[-1]
    assert "(1 rig: fake): state 5 samples (3 missing)" in last, last
    assert "; fake lost at t = 0.3 s for " in last, last
    assert last.endswith("s (no end status), 3 cycles not recorded (3 missing by seq)"), last
    assert [d["seq"] for d in read_stream(tmp_path / "back.mcap", "state")] == [1, 2, 3, 7, 8]
    rc, out, err = record_a_loss(tmp_path / "gone.mcap", comes_back=False)
    assert rc == 1, out + err
    last = out.splitlines()[-1]
    assert last.endswith("; fake lost at t = 0.3 s (no end status), not back when the "
                         "recording ended"), last  # fmt: skip


def test_plot_names_what_a_recording_holds_and_what_its_j_iae_covers(tmp_path, capsys):
    """A ROS 2 recording is named as one (plot takes the JSON streams); a rig the file
    does not hold is refused naming those it does; the report's row is the controller
    the status samples name, and its J_IAE says it covers the recorded part only, and
    the cycles in it that were not recorded."""
    from mcap.writer import Writer

    from heli_hil.tools.recording import Recorder

    ros = tmp_path / "ros.mcap"
    with ros.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        w.finish()
    lab1 = tmp_path / "lab1.mcap"
    rec = Recorder(lab1, "rig-1")
    for seq in (1, 2, 3, 4, 7, 8, 9, 10):
        rec.add("heli/rig-1/state", state(seq), seq)
    rec.add("heli/rig-1/status", status(1, "SAFE"), 11)
    rec.close()
    out = tmp_path / "plot"
    assert telemetry_cli.main(["plot", str(ros), "--out", str(out)]) == 2
    assert telemetry_cli.main(["plot", str(lab1), "--rig", "rig-9", "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert f"{ros} is a ROS 2 recording (record --profile ros2)" in err[0], err
    assert f"no rig 'rig-9' in {lab1}; it holds rig-1" in err[1], err
    assert len(err) == 2 and not out.exists()
    assert telemetry_cli.main(["plot", str(lab1), "--out", str(out)]) == 0
    span = "t = 0.10-1.00 s, 2 cycles in it not recorded, bridged by straight lines"
    assert f"over the recorded part only ({span}, 8 samples)" in capsys.readouterr().out
    report = (out / "report.md").read_text()
    assert f"over the recorded part of the flight only ({span})" in report
    assert "| controller | recorded part |" in report and "| iPD |" in report, report
