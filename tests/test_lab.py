"""The lab network (docs/lab.md): a real `heli-lab router` process (eclipse-zenoh's router
mode, mutual TLS, access control) on 127.0.0.1, certificates made by `heli-lab certs`,
real heli-hil services and heli-telemetry stations as its TLS clients."""

import contextlib
import itertools
import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
import zenoh

from heli_hil import cli
from heli_hil.config import load_config
from heli_hil.lab import cli as lab_cli
from heli_hil.lab.acl import AclError, load_acl
from heli_hil.lab.client import RIG_DIRS, STATION_DIRS, lab_client
from heli_hil.lab.estop import parse
from heli_hil.tools import telemetry_cli
from heli_hil.tools.devclient import die_with_parent
from heli_hil.tools.recording import RecordingError, read_stream
from tests.harness import TOLERANT, DeviceProcess, free_port, fresh_bus_spec, hil, wait_until

RIGS = ("rig-a", "rig-b", "rig-c")  # rig-c flies nowhere: the control of the drops

# one worker takes this module (./run.sh test: --dist loadgroup): its module
# fixtures (the lab's certificates and router) are made once, not once a worker
pytestmark = pytest.mark.xdist_group("lab")


def child(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=die_with_parent,
    )  # fmt: skip


class Router:
    """`heli-lab router --config lab.yaml` as a child process, on one port for life."""

    def __init__(self, config: Path):
        self.config = config
        self.start()

    def start(self) -> None:
        self.proc = child("-m", "heli_hil.lab.cli", "router", "--config", str(self.config))
        line = self.proc.stdout.readline()
        assert "router listening on tls/127.0.0.1:" in line, line + self.proc.stderr.read()

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def lab(tmp_path_factory, netns):
    """A lab directory, its config (TOLERANT's limits too) and the router, inside this
    worker's network namespace (the udp_multicast buses of the flights are there)."""
    root = tmp_path_factory.mktemp("lab")
    args = ["certs", "--out", str(root / "lab"), "--station", "s1", "--station", "s2",
            "--operator", "op1", *[a for r in RIGS for a in ("--rig", r)]]  # fmt: skip
    assert lab_cli.main(args) == 0
    assert lab_cli.main(["certs", "--out", str(root / "other"), "--station", "s1"]) == 0
    cfg = yaml.safe_load(Path(TOLERANT).read_text())
    cfg["lab"] = {"enabled": True, "dir": str(root / "lab"), "name": "s1",  # as docs/lab.md's
                  "router": f"tls/127.0.0.1:{free_port()}"}  # fmt: skip
    cfg["estop"] = {"enabled": True, "ca": str(root / "lab" / "ca.pem"),
                    "operators": [str(root / "lab" / "operators")]}  # fmt: skip
    (root / "lab.yaml").write_text(yaml.safe_dump(cfg))
    router = Router(root / "lab.yaml")
    yield root, router
    router.stop()


def session_as(root: Path, name: str) -> zenoh.Session:
    """A Zenoh client of the lab router with `name`'s certificate (as the tools open it)."""
    cfg = load_config(root / "lab.yaml")
    c = zenoh.Config()
    lab_client(cfg, name, dirs=RIG_DIRS if name in RIGS else STATION_DIRS).apply(c)
    return zenoh.open(c)


def test_the_lab_s_keys_are_0600_never_printed_and_names_are_unique(lab, capsys):
    root, _ = lab
    keys = sorted((root / "lab").rglob("*.key"))
    assert len(keys) == 2 + 3 + len(RIGS)  # ca, router, s1, s2, op1, the rigs
    assert all(k.stat().st_mode & 0o777 == 0o600 for k in keys)
    assert lab_cli.main(["certs", "--out", str(root / "lab"), "--operator", "s1"]) == 2
    out = capsys.readouterr()
    assert "the name 's1' is taken (station)" in out.err and len(out.err.splitlines()) == 1
    assert "PRIVATE KEY" not in out.out + out.err


def test_a_bad_access_control_file_or_lab_directory_is_one_line(lab, tmp_path, capsys):
    root, _ = lab
    bad = tmp_path / "acl.yaml"
    bad.write_text("roles:\n  student:\n    publish: ['heli/**']\n")
    with pytest.raises(AclError, match=r"roles: unknown role 'student'"):
        load_acl(bad)
    bad.write_text("roles:\n  station:\n    puts: ['heli/**']\n")
    known = r"\(known: publish, subscribe, token, watch\)"
    with pytest.raises(AclError, match=rf"roles.station.puts: unknown key {known}"):
        load_acl(bad)
    # the router refuses to start on it, and on a lab directory holding a certificate the
    # lab CA did not sign (another lab's station copied in), naming the file
    conf = yaml.safe_load((root / "lab.yaml").read_text())
    conf["lab"]["acl"] = str(bad)
    (tmp_path / "bad-acl.yaml").write_text(yaml.safe_dump(conf))
    assert lab_cli.main(["acl", "--config", str(tmp_path / "bad-acl.yaml")]) == 2
    forged = tmp_path / "forged"
    shutil.copytree(root / "lab", forged)
    shutil.copy(root / "other" / "stations" / "s1.pem", forged / "stations" / "s1.pem")
    conf["lab"] |= {"acl": None, "dir": str(forged)}
    (tmp_path / "forged.yaml").write_text(yaml.safe_dump(conf))
    assert lab_cli.main(["router", "--config", str(tmp_path / "forged.yaml")]) == 2
    assert lab_cli.main(["certs", "--out", str(forged), "--rig", "a/b"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3, err
    assert "roles.station.puts: unknown key (known: publish, subscribe, token" in err[0]
    assert f"{forged}/stations/s1.pem: not signed by the lab CA" in err[1]
    assert "rig name 'a/b': use letters, digits, '_' and '-' only" in err[2]


def test_refused_at_the_door_without_a_lab_certificate(lab, capsys):
    """No certificate, or one from another CA: the router refuses the TLS handshake
    (the client trusts the router's certificate in both, so the refusal is the router's);
    the lab's own station certificate gets in."""
    root, _ = lab
    good = lab_client(load_config(root / "lab.yaml"), "s1")
    other = root / "other" / "stations"
    for cert, key in ((None, None), (other / "s1.pem", other / "s1.key")):
        c = zenoh.Config()
        good.apply(c)
        if cert is None:
            for k in ("connect_certificate", "connect_private_key"):
                c.insert_json5(f"transport/link/tls/{k}", "null")
        else:
            c.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(cert)))
            c.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(key)))
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(c)
    session_as(root, "s1").close()
    # the tools say so in one line: heli-telemetry with the other lab's certificate
    argv = ["echo", "--config", str(root / "lab.yaml"), "--station", "s1", "--count", "1"]
    cfg = root / "other-lab.yaml"
    data = yaml.safe_load((root / "lab.yaml").read_text())
    data["lab"] |= {"cert": str(other / "s1.pem"), "key": str(other / "s1.key")}
    cfg.write_text(yaml.safe_dump(data))
    argv[2] = str(cfg)
    assert telemetry_cli.main(argv) == 2
    # a recorder so refused writes nothing (the session comes before the file)
    rec = ["record", "--config", str(cfg), "--station", "s1", "--out", str(root / "no.mcap")]
    assert telemetry_cli.main(rec) == 2
    # and a rig whose router is not there refuses to start (nothing armed), as a recorder
    data["lab"] = {
        "enabled": True,
        "dir": str(root / "lab"),
        "router": f"tls/127.0.0.1:{free_port()}",
    }
    cfg.write_text(yaml.safe_dump(data))
    argv = ["--backend", "sim", "--controller", "ipd", "--rig", "rig-c", "--config", str(cfg)]
    assert cli.main(argv) == 2
    assert telemetry_cli.main(rec) == 2
    assert not (root / "no.mcap").exists()
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 4 and not any(".rs:" in e for e in err), err
    assert all("cannot open a Zenoh session (lab router tls/127.0.0.1:" in e for e in err)
    assert "as s1, certificate" in err[0] and "as rig-c, certificate" in err[2]
    # which of the two it is: a certificate the router refused, or no router there
    ca = root / "lab" / "ca.pem"
    for e in err[:2]:
        assert e.endswith(f"the router is up, the TLS handshake failed: a certificate not of "
                          f"the lab CA {ca}?"), e  # fmt: skip
    for e in err[2:]:
        assert "the router is not running there (tcp 127.0.0.1:" in e, e
        assert e.endswith(": Connection refused)"), e


def test_two_rigs_one_recording_a_station_cannot_put_an_operator_stops(lab, tmp_path, capsys):
    """Two heli-hil services on two devices through one router; one station records
    both (`--rig '*'`) and the recording tells them apart. Meanwhile another station
    puts into heli/** and onto the E-stops all flight long: a subscriber that would see
    them sees none (an operator's E-stop put is seen: the control), and rig-b ends SAFE.
    Rig-a, flying until stopped, is stopped by operator op1's signed E-stop sent through
    the router with `heli-lab estop --config lab.yaml` (docs/lab.md, step 7): FAULT
    `remote E-stop by op1`, exit 1, its device latched; the station's forged E-stops
    never reached its intake (none refused: the router dropped them)."""
    root, _ = lab
    conf = str(root / "lab.yaml")
    devs = [DeviceProcess(fresh_bus_spec(), tmp_path, "--lockstep") for _ in range(2)]
    watcher = session_as(root, "s2")  # a station: telemetry, and the rigs' tokens
    svcs, rec = [], None
    try:
        for dev, rig, duration in zip(devs, RIGS, ("600", "0.5"), strict=False):
            args = ["--lockstep", "--controller", "ipd", "--duration", duration, "--rig", rig]
            svcs.append(hil(dev.bus, *args, "--config", conf, "--wait-for-subscriber", "60"))

        def tokens() -> set[str]:
            return {str(r.ok.key_expr) for r in watcher.liveliness().get("heli/*/alive") if r.ok}

        # both services up and waiting for a subscriber: the recording sees both runs whole
        wait_until(lambda: tokens() >= {"heli/rig-a/alive", "heli/rig-b/alive"}, "two rigs")
        rec_file = tmp_path / "both.mcap"
        rec = child("-m", "heli_hil.tools.telemetry_cli", "record", "--rig", "*", "--out",
                    str(rec_file), "--config", conf, "--station", "s1")  # fmt: skip
        assert "recording heli/*/" in rec.stdout.readline()
        # the recorder is station s1 while it runs: its token, as a rig's dead-man sees it
        rig_a = session_as(root, "rig-a")
        stations = {str(r.ok.key_expr) for r in rig_a.liveliness().get("lab/station/*") if r.ok}
        assert stations == {"lab/station/s1"}, stations
        seen: dict[str, list] = {"state": [], "estop-a": [], "estop-c": [], "rig-a": []}

        def on_state(s: zenoh.Sample) -> None:
            seen["state"].append(json.loads(s.payload.to_bytes()))
            if str(s.key_expr) == "heli/rig-a/state":
                seen["rig-a"].append(seen["state"][-1])

        watcher.declare_subscriber("heli/*/state", on_state)
        rig_c = session_as(root, "rig-c")
        rig_a.declare_subscriber(
            "heli/rig-a/estop", lambda s: seen["estop-a"].append(s.payload.to_bytes())
        )
        rig_c.declare_subscriber(
            "heli/rig-c/estop", lambda s: seen["estop-c"].append(s.payload.to_string())
        )
        station, operator = session_as(root, "s1"), session_as(root, "op1")
        landed = threading.Event()

        def forge() -> None:
            forged = json.dumps({"v": 2, "seq": 1, "forged": True})
            while not landed.wait(0.02):  # every 20 ms until both runs are over
                for k in ("heli/rig-a/state", "heli/rig-b/status", "heli/rig-a/estop",
                          "heli/rig-c/estop", "heli/new/state"):  # fmt: skip
                    station.put(k, forged)
                rig_a.put("heli/rig-b/state", forged)  # a rig as another
                operator.put("heli/rig-a/state", forged)  # an operator as a rig
                operator.put("heli/rig-c/estop", "operator")

        forger = threading.Thread(target=forge)
        forger.start()
        try:
            # rig-a in flight: the operator stops it through the router, as docs/lab.md says
            wait_until(lambda: len(seen["rig-a"]) > 20, "rig-a's telemetry")
            op = root / "lab" / "operators"
            argv = ["estop", "--rig", "rig-a", "--config", conf, "--operator-key",
                    str(op / "op1.key"), "--cert", str(op / "op1.pem")]  # fmt: skip
            assert lab_cli.main(argv) == 0
            outs = [s.communicate(timeout=120) for s in svcs]
        finally:
            landed.set()
            forger.join()
        assert "heli-lab: E-stop sent to rig-a by op1" in capsys.readouterr().out
        (out_a, err_a), (out_b, err_b) = outs
        assert svcs[0].returncode == 1, out_a + err_a
        assert "FAULT (remote E-stop by op1 at t=" in out_a, out_a + err_a
        assert "the device latched the stop: the next run needs --clear-watchdog" in out_a
        st = devs[0].ask("status")
        assert st["watchdog_expired"] and not st["enabled"] and st["motor_v"] == [0.0, 0.0]
        assert svcs[1].returncode == 0 and "SAFE" in out_b, out_b + err_b
        rec_out, rec_err = rec.communicate(timeout=60)
        assert rec.returncode == 0, rec_err
        for sess in (station, operator, rig_a, rig_c):
            sess.close()
    finally:
        watcher.close()
        for p in [*svcs, *([rec] if rec else [])]:
            if p.poll() is None:
                p.kill()
        for d in devs:
            d.stop()
    assert "(2 rigs: rig-a, rig-b)" in rec_out, rec_out
    assert seen["state"] and not any("forged" in d for d in seen["state"])
    # on rig-a's E-stop key: op1's one signed E-stop, none of the station's forged puts
    assert [parse(m)[0].operator for m in seen["estop-a"]] == ["op1"], seen["estop-a"]
    assert set(seen["estop-c"]) == {"operator"}
    for rig, end in (("rig-a", "FAULT"), ("rig-b", "SAFE")):
        states = read_stream(rec_file, "state", rig)
        statuses = read_stream(rec_file, "status", rig)
        seqs = [d["seq"] for d in states]
        assert len(seqs) > 10 and seqs == sorted(set(seqs)), "one rig's samples, in order"
        assert not any("forged" in d for d in states) and statuses[-1]["state"] == end
        assert not any(statuses[-1]["estop"]["refused"].values()), statuses[-1]["estop"]
    assert statuses[-1]["fault"] == ""
    fault = read_stream(rec_file, "status", "rig-a")[-1]["fault"]
    assert fault.startswith("remote E-stop by op1 at t="), fault
    with pytest.raises(RecordingError, match="holds rigs rig-a, rig-b: name one"):
        read_stream(rec_file, "state")


def test_the_router_killed_mid_flight_the_rig_flies_on_and_telemetry_resumes(lab, tmp_path):
    """kill -9 of the router during two real-time flights (the in-process simulated
    board): the service without the dead-man flies on (ends SAFE, exit 0, on its own
    Ctrl-C), and the station's telemetry resumes when the router is back on the same
    port; the one beside it with `deadman.enabled` loses the station's token with the
    router and stops safe: FAULT by the dead-man, exit 1. The station is docs/lab.md's
    own client ("Write your own lab client"), as written, with its token."""
    root, router = lab
    deadman = yaml.safe_load((root / "lab.yaml").read_text())
    deadman["deadman"] = {"enabled": True, "timeout_s": 0.5}
    (tmp_path / "deadman.yaml").write_text(yaml.safe_dump(deadman))
    doc = (Path(__file__).parents[1] / "docs" / "lab.md").read_text()
    code = doc.split("## Write your own lab client")[1].split("```python\n")[1].split("```")[0]
    scope: dict = {"__name__": "lab_client_of_the_docs"}
    exec(code, scope)  # its lab_session, not its __main__
    lab_dir, endpoint = root / "lab", load_config(root / "lab.yaml").lab.router
    station = scope["lab_session"](endpoint, str(lab_dir / "ca.pem"),
                                   str(lab_dir / "stations" / "s2.pem"),
                                   str(lab_dir / "stations" / "s2.key"))  # fmt: skip
    token = station.liveliness().declare_token("lab/station/s2")  # as its __main__ does
    got: list[int] = []
    station.declare_subscriber(
        "heli/rig-c/state", lambda s: got.append(json.loads(s.payload.to_bytes())["seq"])
    )
    held: list[dict] = []  # the dead-man rig's status
    station.declare_subscriber(
        "heli/rig-b/status", lambda s: held.append(json.loads(s.payload.to_bytes()))
    )
    flight = ("-m", "heli_hil", "--backend", "sim", "--controller", "ipd", "--duration", "60")
    svc = child(*flight, "--rig", "rig-c", "--config", str(root / "lab.yaml"))
    dm = child(*flight, "--rig", "rig-b", "--config", str(tmp_path / "deadman.yaml"))
    try:
        wait_until(lambda: len(got) > 20, "telemetry before the kill")
        flying = lambda: (  # noqa: E731
            held and held[-1]["state"] == "RUNNING" and held[-1]["deadman"]["stations"] == ["s2"]
        )
        wait_until(flying, "the dead-man rig never saw the station")
        router.kill()
        before = got[-1]
        dm_out, dm_err = dm.communicate(timeout=60)  # the router stays down until it stops
        router.start()
        wait_until(lambda: got[-1] > before + 40, "telemetry after the router came back")
        assert svc.poll() is None, "the service stopped with the router"
        svc.send_signal(signal.SIGINT)
        out, err = svc.communicate(timeout=60)
    finally:
        token.undeclare()
        station.close()
        for p in (svc, dm):
            if p.poll() is None:
                p.kill()
    assert svc.returncode == 0 and "SAFE" in out, out + err
    assert "FAULT" not in out
    assert dm.returncode == 1, dm_out + dm_err
    assert "FAULT (dead-man: no station (lab/station/*) seen for" in dm_out, dm_out + dm_err


def test_docs_lab_shows_the_shipped_access_control_as_it_is(capsys):
    assert lab_cli.main(["acl", "--table"]) == 0
    doc = (Path(__file__).parents[1] / "docs" / "lab.md").read_text()
    assert capsys.readouterr().out.strip() in doc


DEVICE = {"enabled": True, "watchdog_expired": False, "motor_volts": [0.0, 0.0]}
STATUS = {"v": 2, "seq": 1, "state": "RUNNING", "fault": "", "device": DEVICE}


def test_every_rig_at_once_in_echo_and_foxglove():
    """`--rig '*'` (peers on 127.0.0.1, no lab): echo names each line's rig, and the
    Foxglove bridge advertises a channel per rig and stream."""
    from websockets.sync.client import connect

    from heli_hil.telemetry import open_session
    from heli_hil.tools.foxglove_bridge import FoxgloveBridge

    port = free_port()
    echo = child("-m", "heli_hil.tools.telemetry_cli", "echo", "--rig", "*", "--stream",
                 "status", "--count", "4", "--listen", f"tcp/127.0.0.1:{port}")  # fmt: skip
    assert "listening on heli/*/" in echo.stdout.readline()
    cfg = load_config(overrides={"telemetry": {"listen": [], "connect": [f"tcp/127.0.0.1:{port}"]}})
    session = open_session(cfg.telemetry)
    bridge = FoxgloveBridge(session, "*", "127.0.0.1", 0)
    try:
        with connect(f"ws://127.0.0.1:{bridge.port}", subprotocols=["foxglove.sdk.v1"],
                     open_timeout=30) as ws:  # fmt: skip
            while echo.poll() is None:  # until echo has printed its 4 lines
                for rig in ("rig-x", "rig-y"):
                    session.put(f"heli/{rig}/status", json.dumps(STATUS))
                with contextlib.suppress(subprocess.TimeoutExpired):
                    echo.wait(0.05)
            topics: set[str] = set()
            while len(topics) < 2:
                if (msg := json.loads(ws.recv(timeout=30)))["op"] == "advertise":
                    topics |= {c["topic"] for c in msg["channels"]}
    finally:
        bridge.close()
        session.close()
        if echo.poll() is None:
            echo.kill()
    out, err = echo.communicate(timeout=30)
    assert echo.returncode == 0, err
    assert topics == {"heli/rig-x/status", "heli/rig-y/status"}
    lines = out.splitlines()
    assert {line.split(":")[0] for line in lines} == {"rig-x", "rig-y"}, lines
    assert all(": status #      1 RUNNING" in line for line in lines)


def test_a_frozen_router_or_station_is_seen_within_the_lease(lab, tmp_path):
    """SIGSTOP, not kill: a frozen process closes no link, so only Zenoh's lease can tell
    it is gone (telemetry.lease_s, docs/estop.md). The router frozen 100 ms mid-flight:
    the dead-man rig flies on. The one station (a `heli-telemetry echo`, whose liveliness
    token the dead-man watches) frozen: the rig stops FAULT by the dead-man within the
    lease and its timeout; Zenoh's default 10 s lease took 10-11 s here, so the bound of
    6 s (lease 1 s + timeout 0.5 s, with a margin for this VM's stalls) fails without it."""
    root, router = lab
    cfg = yaml.safe_load((root / "lab.yaml").read_text())
    cfg["deadman"] = {"enabled": True, "timeout_s": 0.5}
    (tmp_path / "deadman.yaml").write_text(yaml.safe_dump(cfg))
    station = child("-m", "heli_hil.tools.telemetry_cli", "echo", "--config",
                    str(root / "lab.yaml"), "--rig", "rig-a", "--stream", "status")  # fmt: skip
    rig = child("-m", "heli_hil", "--backend", "sim", "--controller", "ipd", "--duration", "60",
                "--rig", "rig-a", "--config", str(tmp_path / "deadman.yaml"))  # fmt: skip
    try:
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(station.stdout), daemon=True)
        reader.start()
        wait_until(lambda: any("RUNNING" in x for x in lines), "the rig's status, flying")
        router.proc.send_signal(signal.SIGSTOP)
        threading.Event().wait(0.1)  # the stall itself, not a synchronisation
        router.proc.send_signal(signal.SIGCONT)
        n = len(lines)
        wait_until(lambda: len(lines) > n + 5, "the rig's status after the router's stall")
        assert rig.poll() is None, "the dead-man rig stopped on a 100 ms router stall"
        frozen = time.monotonic()
        station.send_signal(signal.SIGSTOP)
        out, err = rig.communicate(timeout=60)
        took = time.monotonic() - frozen
    finally:
        for p in (rig, station):
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
    assert rig.returncode == 1, out + err
    assert "FAULT (dead-man: no station (lab/station/*) seen for" in out, out + err
    assert took < 6.0, f"the frozen station was seen gone after {took:.1f} s"


def test_a_router_stall_mid_flight_is_a_loss_the_recording_names(lab, tmp_path):
    """The router frozen (SIGSTOP) during a real-time flight, until the recorder has seen
    the rig's token go (its lease): the recorder does not take that for the rig's end. It
    says the rig is lost, records on when the router is back (SIGCONT; the sessions
    reconnect by themselves) to the rig's own end status, SAFE, and its last line names
    the loss and the state samples missing across it, counted from their seq."""
    root, router = lab
    conf = str(root / "lab.yaml")
    rec_file = tmp_path / "stall.mcap"
    rec = child("-m", "heli_hil.tools.telemetry_cli", "record", "--rig", "rig-c", "--out",
                str(rec_file), "--config", conf, "--duration", "60")  # fmt: skip
    watcher = session_as(root, "s2")
    got: list[int] = []
    watcher.declare_subscriber(
        "heli/rig-c/state", lambda s: got.append(json.loads(s.payload.to_bytes())["seq"])
    )
    rig = child("-m", "heli_hil", "--backend", "sim", "--controller", "ipd", "--duration", "8",
                "--rig", "rig-c", "--config", conf)  # fmt: skip
    lines: list[str] = []
    try:
        assert "recording heli/rig-c/" in rec.stdout.readline()
        reader = threading.Thread(target=lambda: lines.extend(rec.stdout), daemon=True)
        reader.start()
        wait_until(lambda: len(got) > 20, "the rig's telemetry before the stall")
        router.proc.send_signal(signal.SIGSTOP)
        try:
            wait_until(lambda: any("rig-c lost at t = " in x for x in lines), "the loss")
        finally:
            router.proc.send_signal(signal.SIGCONT)
        out, err = rig.communicate(timeout=60)
        assert rig.returncode == 0 and "SAFE" in out, out + err
        rec.wait(timeout=60)
        reader.join(timeout=30)
    finally:
        watcher.close()
        for p in (rig, rec):
            if p.poll() is None:
                p.kill()
    assert rec.returncode == 0, "".join(lines) + rec.stderr.read()
    last = lines[-1]
    assert "wrote " in last and "; rig-c lost at t = " in last, lines
    # the cycles not recorded across the stall, by the loop counter k (the rig publishes
    # no state sample while none subscribes: seq does not count those)
    cycles = int(last.split("s (no end status), ")[1].split(" cycles not recorded")[0])
    ks = [d["k"] for d in read_stream(rec_file, "state")]
    assert cycles in [b - a - 1 for a, b in itertools.pairwise(ks)], cycles
    assert read_stream(rec_file, "status")[-1]["state"] == "SAFE"
