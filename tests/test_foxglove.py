"""`heli-telemetry foxglove`: a real WebSocket client (the Foxglove protocol, as the
Foxglove app speaks it) subscribes to the bridge, a process relaying a real Zenoh session,
while the service flies over the sim backend; samples arrive with their schema."""

import json
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from websockets.sync.client import connect

from heli_hil.config import load_config
from heli_hil.controllers.registry import make_controller
from heli_hil.device_sim.board_backend import SimBackend
from heli_hil.references import make_reference
from heli_hil.safety import State
from heli_hil.service import Service
from heli_hil.telemetry import Telemetry, key, open_session
from heli_hil.tools.devclient import die_with_parent
from heli_hil.tools.foxglove_bridge import FoxgloveBridge
from tests.harness import wait_until
from tests.test_telemetry import free_port

LAYOUT = Path(__file__).parents[1] / "configs" / "foxglove" / "heli_hil.json"


def fly(zenoh_port: int, rig: str, out: dict) -> None:
    tel = {"listen": [], "connect": [f"tcp/127.0.0.1:{zenoh_port}"], "wait_for_subscriber_s": 20.0}
    cfg = load_config(overrides={"telemetry": tel, "service": {"rig": rig}})
    telemetry = Telemetry(cfg.telemetry, rig)
    try:
        svc = Service(cfg, SimBackend(cfg, lockstep=True), make_controller("ipd", cfg),
                      make_reference("circle", cfg.references), telemetry,
                      duration=20.0, lockstep=True)  # fmt: skip
        # (20 s in lockstep, some 4000 samples: the state channel is advertised with the
        # first of them, and the client subscribes after that, while the bridge holds them)
        out["result"] = svc.run()
    finally:
        telemetry.close()


# CPU-heavy: a lockstep flight publishes its 4000 state samples in a second or two, and
# the publishers drop rather than block (docs/telemetry.md). Beside the parallel phase
# and the emulated kernel-CAN guest, the bridge process was starved of CPU and no state
# sample of either flight reached the client (a fresh-clone CI run); alone, it keeps up.
@pytest.mark.realtime
def test_a_websocket_client_gets_live_samples_with_their_schema():
    zport, wport, rig = free_port(), free_port(), "fox"
    bridge = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.telemetry_cli", "foxglove", "--listen",
         f"tcp/127.0.0.1:{zport}", "--port", str(wport), "--rig", rig, "--duration", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=die_with_parent,
    )  # fmt: skip
    try:
        ready = bridge.stdout.readline()
        assert f"ws://127.0.0.1:{wport}" in ready, ready + bridge.stderr.read()
        with connect(
            f"ws://127.0.0.1:{wport}",
            subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=30,
        ) as ws:  # fmt: skip
            channels = {}
            while len(channels) < 2:  # serverInfo, then status and timing advertised
                msg = json.loads(ws.recv(timeout=30))
                if msg["op"] == "advertise":
                    channels |= {c["topic"]: c for c in msg["channels"]}
            status = channels[f"heli/{rig}/status"]
            sub = {"id": 2, "channelId": status["id"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))

            # two flights: the state channel comes with the first one's first state
            # sample (its schema lists the controller's internals) and the client
            # subscribes then (the bridge holds the samples for it: test_foxglove_apps
            # checks they all come); the second flies on the channel already subscribed.
            # Its state samples are those after its first status: the first flight's last state
            # samples may still arrive after that flight's SAFE status (another
            # channel), never seconds later, after the next flight has started
            got: dict[int, list[dict]] = {1: [], 2: []}
            outs: list[dict] = []
            second: int | None = None  # where the second flight's state samples begin
            for flights in (1, 2):
                out: dict = {}
                outs.append(out)
                flight = threading.Thread(target=fly, args=(zport, rig, out))
                flight.start()
                while sum(s["state"] == "SAFE" for s in got[2]) < flights:
                    data = ws.recv(timeout=60)
                    if isinstance(data, bytes) and data[0] == 0x01:  # MessageData
                        sub_id, _ = struct.unpack_from("<IQ", data, 1)
                        sample = json.loads(data[13:])
                        if sub_id == 2 and flights == 2 and second is None:
                            second = len(got[1])
                        got[sub_id].append(sample)
                    elif isinstance(data, str) and (msg := json.loads(data))["op"] == "advertise":
                        topic = f"heli/{rig}/state"
                        state = next(c for c in msg["channels"] if c["topic"] == topic)
                        sub = {"id": 1, "channelId": state["id"]}
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
                flight.join(timeout=60)
            assert state["encoding"] == "json" and state["schemaName"] == "heli_hil.state"
            assert state["schemaEncoding"] == "jsonschema"
            schema = json.loads(state["schema"])
            required = schema["required"]
            assert set(schema["properties"]["internals"]["properties"]) == set(
                got[1][0]["internals"]
            )  # iPD's own internals, in the channel's schema
        assert all(o["result"].state is State.SAFE for o in outs)
        assert second is not None  # the second flight's first status came
        last = got[1][second:]  # the second flight's, every one on a channel subscribed
        assert last and all(set(required) <= set(s) for s in got[1])
        assert [s["seq"] for s in last] == sorted(s["seq"] for s in last)
        assert {"INIT", "RUNNING", "SAFE"} <= {s["state"] for s in got[2]}
    finally:
        bridge.terminate()
        bridge.communicate(timeout=30)
    assert bridge.returncode == 0


def test_the_saved_layout_plots_topics_the_bridge_serves():
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    paths = [p["value"] for c in panels.values() for p in c.get("paths", [])]
    assert paths and all(p.startswith("heli/sim/") for p in paths)
    topics = {p.split(".")[0].rsplit("/", 1)[1] for p in paths}
    assert topics == {"state", "timing"}
    assert any("y_ref[0]" in p for p in paths) and any("u[1]" in p for p in paths)

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert set(leaves(layout["layout"])) == set(panels)  # every panel placed, none missing


def test_the_first_state_samples_wait_for_a_client_connected_before_them():
    """The bridge in this process on a Zenoh session of its own (no network: nothing is
    lost on the way to the bridge). A client connected before the flight gets every
    state sample from seq 1, the burst that came before it could subscribe to the
    channel the first of them created included (docs/telemetry.md, the hold)."""
    cfg = load_config(overrides={"telemetry": {"listen": [], "connect": []}})
    session = open_session(cfg.telemetry)
    bridge = FoxgloveBridge(session, "fox", "127.0.0.1", 0)
    n = 1000  # 5 s of samples at 200 Hz, within what the bridge holds (HOLD_MAX)
    try:
        with connect(f"ws://127.0.0.1:{bridge.port}", subprotocols=["foxglove.sdk.v1"],
                     open_timeout=30) as ws:  # fmt: skip
            channels = {}
            while len(channels) < 2:
                if (msg := json.loads(ws.recv(timeout=30)))["op"] == "advertise":
                    channels |= {c["topic"]: c["id"] for c in msg["channels"]}
            sub = {"id": 1, "channelId": channels["heli/fox/status"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))

            def put(seq: int) -> None:
                session.put(key("fox", "state"), json.dumps({"seq": seq, "internals": {}}))

            for seq in range(1, n + 1):  # a lockstep flight's burst, before any subscribe
                put(seq)
            while (msg := json.loads(ws.recv(timeout=30))).get("op") != "advertise":
                pass
            sub = {"id": 2, "channelId": msg["channels"][0]["id"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            wait_until(bridge._channels["heli/fox/state"].has_sinks, "the state subscription")
            put(n + 1)  # one after the subscription: the last the client waits for
            seqs = []
            while n + 1 not in seqs:
                if isinstance(data := ws.recv(timeout=30), bytes):
                    seqs.append(json.loads(data[13:])["seq"])
    finally:
        bridge.close()
        session.close()
    assert seqs == list(range(1, n + 2)), (seqs[:3], len(seqs))
