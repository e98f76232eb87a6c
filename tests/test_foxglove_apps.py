"""The Foxglove apps' own code against a live flight (docs/telemetry.md, issue bars):
`@foxglove/ws-protocol`'s client subscribes to `heli-telemetry foxglove`, a recorder
writes MCAP beside it, and the open-source app's JSON Schema reader (parseJsonSchema,
from the published @foxglove/studio-base bundle) parses every advertised and every
recorded channel schema, in which every message path of the saved layout resolves.
Real processes throughout: heli-hil (sim backend, real time), the bridge, the recorder,
node. tests/node/setup.sh (run by ./run.sh test) fetches the node packages."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from heli_hil.telemetry import STREAMS, sample_internals, stream_schema
from heli_hil.tools.devclient import die_with_parent
from tests.harness import free_port, heli_hil

NODE_DIR = Path(__file__).parent / "node"
LAYOUT = Path(__file__).parents[1] / "configs" / "foxglove" / "heli_hil.json"
RIG = "sim"  # the layout's topics; each test's Zenoh endpoints are its own


@pytest.fixture(scope="module")
def node() -> str:
    exe = shutil.which("node")
    if exe is None:
        pytest.skip("needs node (the Foxglove apps' code runs under it)")
    if not (NODE_DIR / "vendor" / "parseJsonSchema.cjs").is_file():
        pytest.fail("tests/node is not set up: run tests/node/setup.sh (./run.sh test does)")
    return exe


def layout_paths() -> list[str]:
    panels = json.loads(LAYOUT.read_text())["configById"].values()
    return [p["value"] for c in panels for p in c.get("paths", [])]


def parse_in_app(node: str, channels: list[dict]) -> dict:
    """The app's reader over `channels` ({topic, schemaName, schema}) and the layout."""
    out = subprocess.run(
        [node, str(NODE_DIR / "parse_schemas.mjs")], capture_output=True, text=True,
        input=json.dumps({"channels": channels, "paths": layout_paths()}), timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def spawn(args: list[str], **kw) -> subprocess.Popen:
    """A child process (text pipes) that dies with this one."""
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=die_with_parent, **kw)  # fmt: skip


@pytest.mark.realtime  # a real-time flight: its rate is under test
def test_the_apps_client_and_reader_take_a_live_flight(node, tmp_path):
    zport, rport, wport = free_port(), free_port(), free_port()
    procs = []

    def start(args: list[str], **kw) -> subprocess.Popen:
        procs.append(p := spawn(args, **kw))
        return p

    tel = [sys.executable, "-m", "heli_hil.tools.telemetry_cli"]
    try:
        bridge = start([*tel, "foxglove", "--listen", f"tcp/127.0.0.1:{zport}", "--port",
                        str(wport), "--rig", RIG, "--duration", "120"])  # fmt: skip
        assert f"ws://127.0.0.1:{wport}" in bridge.stdout.readline(), bridge.stderr.read()
        mcap = tmp_path / "flight.mcap"
        recorder = start([*tel, "record", "--out", str(mcap), "--listen",
                          f"tcp/127.0.0.1:{rport}", "--duration", "120"])  # fmt: skip
        received = tmp_path / "received.json"
        client = start([node, str(NODE_DIR / "ws_client.mjs"), f"ws://127.0.0.1:{wport}", "90",
                        str(received)], cwd=NODE_DIR)  # fmt: skip
        assert client.stdout.readline().strip() == "connected", client.stderr.read()
        flight = heli_hil(
            "--backend", "sim", "--controller", "ipd_mfdc", "--duration", "3",
            "--zenoh-connect", f"tcp/127.0.0.1:{zport}", "--zenoh-connect",
            f"tcp/127.0.0.1:{rport}", "--wait-for-subscriber", "30",
        )  # fmt: skip
        procs.append(flight)
        out, err = flight.communicate(timeout=120)
        assert flight.returncode == 0 and ": SAFE" in out.splitlines()[0], (out, err)
        client.communicate(timeout=120)
        got = json.loads(received.read_text())
        recorder.communicate(timeout=60)
        assert recorder.returncode == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.communicate(timeout=30)

    # the ws-protocol client: state at the service's rate, status through to SAFE
    assert got["reason"] == "SAFE", got["reason"]
    state = [m["payload"] for m in got["messages"][f"heli/{RIG}/state"]]
    statuses = [m["payload"]["state"] for m in got["messages"][f"heli/{RIG}/status"]]
    cycles = int(out.split("cycles ")[1].split()[0])
    assert len(state) >= 0.95 * cycles, (len(state), cycles)  # a real-time flight: 601
    span = (state[-1]["t"] - state[0]["t"]) / (len(state) - 1)
    assert span == pytest.approx(0.005, rel=0.1)  # 200 Hz: one sample a period
    assert {"INIT", "ARMED", "RUNNING", "STOPPING", "SAFE"} <= set(statuses)

    # every advertised schema and every recorded one parses in the app's reader, and
    # every path of the layout resolves in both
    advertised = [{k: c[k] for k in ("topic", "schemaName", "schema")} for c in got["channels"]]
    with mcap.open("rb") as fh:
        summary = make_reader(fh).get_summary()
        recorded = [
            {"topic": f"mcap:{ch.topic}", "schemaName": summary.schemas[ch.schema_id].name,
             "schema": summary.schemas[ch.schema_id].data.decode()}
            for ch in summary.channels.values()
        ]  # fmt: skip
    assert {c["topic"] for c in advertised} == {f"heli/{RIG}/{s}" for s in STREAMS}
    assert {c["topic"] for c in recorded} == {f"mcap:heli/{RIG}/{s}" for s in STREAMS}
    live = parse_in_app(node, advertised)
    assert all(r["ok"] for r in live["channels"].values()), live["channels"]
    assert live["paths"] and all(v == "ok" for v in live["paths"].values()), live["paths"]
    for c in recorded:
        c["topic"] = c["topic"].removeprefix("mcap:")
    files = parse_in_app(node, recorded)
    assert all(r["ok"] for r in files["channels"].values()), files["channels"]
    assert all(v == "ok" for v in files["paths"].values()), files["paths"]
    # the state schema lists the flying controller's internals (iPD-MFDDC's), as types
    internals = set(sample_internals("state", json.dumps(state[0]).encode()))
    assert {"u_mfc_theta", "u_ddc_psi", "h_hat_theta"} <= internals
    assert "heli_hil.state.internals" in live["channels"][f"heli/{RIG}/state"]["types"]
    assert internals == set(json.loads(advertised[[c["topic"] for c in advertised].index(
        f"heli/{RIG}/state")]["schema"])["properties"]["internals"]["properties"])  # fmt: skip

    # and every payload, live and recorded, still validates against its schema
    for stream in STREAMS:
        schema = stream_schema(stream, internals)
        jsonschema.Draft202012Validator.check_schema(schema)
        validator = jsonschema.Draft202012Validator(schema)
        for m in got["messages"].get(f"heli/{RIG}/{stream}", []):
            validator.validate(m["payload"])
    with mcap.open("rb") as fh:
        n = 0
        for _, channel, message in make_reader(fh).iter_messages():
            stream = channel.topic.rsplit("/", 1)[1]
            jsonschema.Draft202012Validator(stream_schema(stream, internals)).validate(
                json.loads(message.data)
            )
            n += 1
    assert n >= len(state)


def test_the_apps_reader_refuses_what_it_cannot_read(node):
    """The reader is the app's, and strict: the schemas of schema version 1 (a `const`
    with no type, `$ref`, a bare enum, a type list with null) are refused, as the app
    refused them."""
    bad = {
        "no type": {"type": "object", "properties": {"v": {"const": 1}}},
        "ref": {"type": "object", "properties": {"y": {"$ref": "#/$defs/pair"}}},
        "enum": {"type": "object", "properties": {"state": {"enum": ["SAFE"]}}},
        "nullable": {"type": "object", "properties": {"fault": {"type": ["string", "null"]}}},
    }
    res = parse_in_app(node, [{"topic": k, "schemaName": k, "schema": json.dumps(s)}
                              for k, s in bad.items()])  # fmt: skip
    assert not any(r["ok"] for r in res["channels"].values()), res


@pytest.mark.realtime  # CPU-heavy: a lockstep flight publishes as fast as it flies
def test_a_viewer_connected_before_a_flight_gets_every_state_sample(node, tmp_path):
    """The documented path (docs/telemetry.md, *A live view*): the bridge, then the app's
    client, then `heli-hil --wait-for-subscriber`. The state channel is advertised with
    the flight's first state sample; that sample and every later one the bridge takes
    reach the client, in order. (The state stream is best effort on Zenoh's side: a
    lockstep flight publishes as fast as it flies, and a fresh-clone CI run lost 8 of its
    2001 samples, seq 193-200, before the bridge. tests/test_foxglove.py holds the bridge
    alone to every sample, 1 to 1001.)"""
    zport, wport = free_port(), free_port()
    tel = [sys.executable, "-m", "heli_hil.tools.telemetry_cli"]
    bridge = client = flight = None
    try:
        bridge = spawn([*tel, "foxglove", "--listen", f"tcp/127.0.0.1:{zport}", "--port",
                        str(wport), "--rig", RIG, "--duration", "120"])  # fmt: skip
        assert f"ws://127.0.0.1:{wport}" in bridge.stdout.readline(), bridge.stderr.read()
        received = tmp_path / "received.json"
        client = spawn([node, str(NODE_DIR / "ws_client.mjs"), f"ws://127.0.0.1:{wport}", "90",
                        str(received)], cwd=NODE_DIR)  # fmt: skip
        assert client.stdout.readline().strip() == "connected", client.stderr.read()
        flight = heli_hil(
            "--backend", "sim", "--lockstep", "--controller", "ipd", "--duration", "10",
            "--zenoh-connect", f"tcp/127.0.0.1:{zport}", "--wait-for-subscriber", "30",
        )  # fmt: skip
        out, err = flight.communicate(timeout=120)
        assert flight.returncode == 0 and ": SAFE" in out.splitlines()[0], (out, err)
        client.communicate(timeout=120)
        got = json.loads(received.read_text())
        bridge.terminate()
        relayed, _ = bridge.communicate(timeout=30)
    finally:
        for p in (flight, client, bridge):
            if p is not None and p.poll() is None:
                p.terminate()
                p.communicate(timeout=30)
    assert got["reason"] == "SAFE", got["reason"]
    seqs = [m["payload"]["seq"] for m in got["messages"][f"heli/{RIG}/state"]]
    cycles = int(out.split("cycles ")[1].split()[0])
    missing = sorted(set(range(1, cycles + 1)) - set(seqs))
    took = int(relayed.split("relayed state ")[1].split(",")[0])  # what reached the bridge
    assert seqs[:1] == [1] and seqs == sorted(set(seqs)), (missing[:20], len(seqs), relayed)
    assert len(seqs) == took and took >= 0.95 * cycles, (missing[:20], len(seqs), cycles, relayed)
