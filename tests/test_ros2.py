"""The ROS 2 topics (docs/ros2.md) without ROS: rmw_zenoh's key expressions and tokens
rebuilt from ros2/rmw_zenoh docs/design.md's own examples, the RIHS01 hashes, the URDF
against the joint states and the transforms, the config's unhappy paths; then one real-time
flight (heli-hil --ros2, sim backend) seen by a plain Zenoh subscriber on the domain's keys
and on @ros2_lv/**, with every message decoded by rosbags, and a `--profile ros2` recording
read back by rosbags' AnyReader and by mcap-ros2-support."""

import json
import math
import re
import subprocess
import sys
import threading
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import zenoh
import zenoh.ext
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from heli_hil import cli
from heli_hil.commandline import config_from
from heli_hil.ros2 import messages, model, wire
from heli_hil.ros2.messages import TOPICS
from heli_hil.tools import telemetry_cli
from heli_hil.tools.devclient import die_with_parent
from tests.harness import free_port, heli_hil, wait_until

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
KILTED = get_typestore(Stores.ROS2_KILTED)  # an independent store of the types


# -- design.md's examples, byte for byte ---------------------------------------------------
def test_data_key_expressions_are_design_md_examples():
    string = "std_msgs/msg/String"
    assert wire.topic_keyexpr(0, wire.fully_qualified("/", "chatter"), string,
                              messages.type_hash(string)) == (
        "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db128"
        "8021743503259e948f6b1a18"
    )  # fmt: skip
    assert wire.topic_keyexpr(0, wire.fully_qualified("/robot1", "chatter"), string,
                              messages.type_hash(string)) == (
        "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd5"
        "9db1288021743503259e948f6b1a18"
    )  # fmt: skip
    srv_hash = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
    assert wire.topic_keyexpr(2, "/add_two_ints", "example_interfaces/srv/AddTwoInts",
                              srv_hash) == (
        "2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/" + srv_hash
    )  # fmt: skip


def test_liveliness_tokens_are_design_md_examples():
    listener = wire.Node(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener")
    assert listener.token() == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    talker = wire.Node(2, "8b20917502ee955ac4476e0266340d5c", 0, "/", "talker")
    token = talker.publisher_token(10, "/chatter", "std_msgs/msg/String", STRING_HASH,
                                   wire.Qos(7))  # fmt: skip
    assert token == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        "std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503"
        "259e948f6b1a18/::,7:,:,:,,"
    )
    # the QoS this node offers: TRANSIENT_LOCAL (1), depth 1; BEST_EFFORT (2) where asked
    assert TOPICS["robot_description"].qos.keyexpr() == ":1:,1:,:,:,,"
    assert wire.Qos(5, wire.Reliability.BEST_EFFORT).keyexpr() == "2::,5:,:,:,,"


def test_rihs01_hashes_are_rosbags_and_string_is_design_md_golden():
    for topic in TOPICS.values():
        assert messages.type_hash(topic.msgtype) == KILTED.hash_rihs01(topic.msgtype)
    assert messages.type_hash("std_msgs/msg/String") == STRING_HASH


def test_attachment_is_33_bytes_and_refuses_another_size():
    g = wire.gid("@ros2_lv/0/x/0/0/NN/%/%/n")
    data = wire.attachment(7, 1_700_000_000_123_456_789, g)
    assert len(data) == 33 and data[:8] == (7).to_bytes(8, "little") and data[16] == 16
    assert wire.parse_attachment(data) == (7, 1_700_000_000_123_456_789, g)
    with pytest.raises(ValueError, match="32 bytes"):
        wire.parse_attachment(data[:-1])


# -- the model ------------------------------------------------------------------------------
def _matrix(xyz, q) -> np.ndarray:
    x, y, z, w = q
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = xyz
    return m


def test_the_urdf_parses_its_joints_are_the_joint_states_and_tf_is_its_kinematics(tmp_path):
    import yourdfpy  # 2-5 s to import (trimesh): only in the test that parses the URDF

    stops = (-0.7, 0.7)
    path = tmp_path / "heli.urdf"
    path.write_text(model.urdf(stops))
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    assert set(robot.actuated_joint_names) == set(model.JOINTS)
    assert robot.joint_map["pitch"].limit.lower == pytest.approx(stops[0])
    state = {"t": 0.01, "k": 2, "y": (0.3, -1.2), "y_ref": (0.2, -1.0), "u": (9.0, -2.0),
             "u_cmd": (9.5, -2.5)}  # fmt: skip
    built = messages.Messages("rig").state(state, 1_000_000_000)
    js = KILTED.deserialize_cdr(built["joint_states"], "sensor_msgs/msg/JointState")
    assert js.name == list(model.JOINTS) and list(js.position) == [0.3, -1.2]
    # /tf composed base -> body equals the URDF's forward kinematics at the same angles
    robot.update_cfg(dict(zip(js.name, js.position, strict=True)))
    tf = KILTED.deserialize_cdr(built["tf"], "tf2_msgs/msg/TFMessage").transforms
    chain = np.eye(4)
    for t in tf:
        r, p = t.transform.rotation, t.transform.translation
        chain = chain @ _matrix((p.x, p.y, p.z), (r.x, r.y, r.z, r.w))
    assert [t.child_frame_id for t in tf] == [model.YAW_LINK, model.BODY_LINK]
    np.testing.assert_allclose(chain, robot.get_transform(model.BODY_LINK, model.BASE_FRAME),
                               atol=1e-9)  # fmt: skip
    # a positive pitch raises the nose, where the pitch propeller is
    nose = robot.get_transform("pitch_propeller", model.BASE_FRAME)[2, 3]
    assert nose > model.PIVOT_Z + model.PITCH_Z


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("telemetry: {ros2: {enabled: true, domain_id: 300}}", "domain_id: Input should be less"),
        ("telemetry: {ros2: {enabled: true, namespace: /lab//heli}}", "not a ROS 2 namespace"),
        ("service: {rig: rig-1}\ntelemetry: {ros2: {enabled: true}}", "is not a ROS 2 name"),
        ("telemetry: {enabled: false, ros2: {enabled: true}}", "ros2.enabled needs telemetry"),
    ],
)
def test_a_bad_ros2_config_is_one_line(tmp_path, yaml_text, message, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml_text)
    argv = ["--backend", "sim", "--controller", "ipd", "--duration", "1", "--config", str(cfg)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.splitlines()) == 1, err


def test_no_telemetry_turns_the_ros2_topics_off_too(tmp_path):
    cfg = tmp_path / "ros2.yaml"
    cfg.write_text("telemetry: {ros2: {enabled: true}}")
    args = cli.parser().parse_args(["--backend", "sim", "--config", str(cfg), "--no-telemetry"])
    assert config_from(cfg, cli.flags(args)).telemetry.ros2.enabled is False


@pytest.mark.parametrize(
    ("rig", "message"),
    [("rig-1", "--profile ros2: 'rig-1' is not a ROS 2 namespace"),
     ("*", "--profile ros2 records one rig")],
)  # fmt: skip
def test_a_ros2_recording_of_no_ros_name_or_every_rig_is_refused_in_one_line(
    tmp_path, capsys, rig, message
):
    out = tmp_path / "run.mcap"
    argv = ["record", "--profile", "ros2", "--out", str(out), "--rig", rig]
    assert telemetry_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()  # refused before anything was written


# -- a real-time flight ---------------------------------------------------------------------
DOMAIN, RIG = 7, "lab"


def _parse_token(key: str) -> dict:
    """A liveliness token split as rmw_zenoh's Entity::make does."""
    parts = key.split("/")
    assert parts[0] == "@ros2_lv" and all(parts), key
    out = {"domain": int(parts[1]), "zid": parts[2], "nid": parts[3], "id": parts[4],
           "kind": parts[5], "namespace": parts[7].replace("%", "/"), "node": parts[8]}  # fmt: skip
    if out["kind"] != "NN":
        assert len(parts) == 13, key
        qos = parts[12].split(":")
        assert len(qos) == 6 and len(qos[2].split(",")) == 2, key
        out.update(topic=parts[9].replace("%", "/"), type=parts[10], hash=parts[11], qos=parts[12])
    else:
        assert len(parts) == 9, key
    return out


@pytest.mark.realtime  # a real-time flight: the rate of joint_states is under test
def test_a_flight_is_a_ros2_node_to_a_plain_zenoh_subscriber_and_a_recording(tmp_path):
    port, rport = free_port(), free_port()
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(c)
    lock = threading.Lock()
    data: dict[str, list[tuple[bytes, bytes]]] = defaultdict(list)
    tokens: list[str] = []

    def on_data(s: zenoh.Sample) -> None:
        with lock:
            data[str(s.key_expr)].append((s.payload.to_bytes(), s.attachment.to_bytes()))

    def on_token(s: zenoh.Sample) -> None:
        if s.kind == zenoh.SampleKind.PUT:
            with lock:
                tokens.append(str(s.key_expr))

    session.declare_subscriber(f"{DOMAIN}/**", on_data)
    session.liveliness().declare_subscriber(f"@ros2_lv/{DOMAIN}/**", on_token, history=True)
    cfg = tmp_path / "ros2.yaml"
    cfg.write_text(f"service: {{rig: {RIG}}}\ntelemetry: {{ros2: {{domain_id: {DOMAIN}}}}}\n")
    bag = tmp_path / "flight.mcap"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.telemetry_cli", "record", "--profile", "ros2",
         "--out", str(bag), "--rig", RIG, "--listen", f"tcp/127.0.0.1:{rport}",
         "--duration", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=die_with_parent,
    )  # fmt: skip
    # docs/ros2.md's client, run as written, connecting to the service's endpoint
    doc = (Path(__file__).parents[1] / "docs" / "ros2.md").read_text()
    code = doc.split("## Write your own client")[1].split("```python\n")[1].split("```")[0]
    (tmp_path / "client.py").write_text(code)
    cport = free_port()
    client = subprocess.Popen(
        [sys.executable, str(tmp_path / "client.py"), f"tcp/127.0.0.1:{cport}", str(DOMAIN), RIG],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=die_with_parent,
    )  # fmt: skip
    late: list[bytes] = []
    try:
        assert "recording" in recorder.stdout.readline(), recorder.stderr.read()
        flight = heli_hil(
            "--backend", "sim", "--controller", "ipd", "--duration", "2", "--ros2",
            "--config", str(cfg), "--zenoh-connect", f"tcp/127.0.0.1:{port}",
            "--zenoh-connect", f"tcp/127.0.0.1:{rport}", "--wait-for-subscriber", "30",
            "--zenoh-listen", f"tcp/127.0.0.1:{cport}",
        )  # fmt: skip
        js_key = wire.topic_keyexpr(DOMAIN, f"/{RIG}/joint_states", messages.JOINT_STATE,
                                    messages.type_hash(messages.JOINT_STATE))  # fmt: skip
        wait_until(lambda: data.get(js_key), "no joint_states during the flight", 60)
        # a TRANSIENT_LOCAL subscriber that joins late, as rmw_zenoh's: the model from the
        # publisher's cache
        desc = TOPICS["robot_description"]
        desc_key = wire.topic_keyexpr(DOMAIN, f"/{RIG}/robot_description", desc.msgtype,
                                      messages.type_hash(desc.msgtype))  # fmt: skip
        adv = zenoh.ext.declare_advanced_subscriber(
            session, desc_key, lambda s: late.append(s.payload.to_bytes()),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )  # fmt: skip
        out, err = flight.communicate(timeout=120)
        assert flight.returncode == 0 and ": SAFE" in out.splitlines()[0], (out, err)
        rec_out, rec_err = recorder.communicate(timeout=60)
        assert recorder.returncode == 0, rec_err
        doc_out, doc_err = client.communicate(timeout=60)
        assert client.returncode == 0, doc_err
        adv.undeclare()
    finally:
        for p in (recorder, client, locals().get("flight")):
            if p is not None and p.poll() is None:
                p.terminate()
                p.communicate(timeout=30)
        session.close()
    cycles = int(out.split("cycles ")[1].split()[0])

    # the tokens parse; one node, a publisher per topic, each on its data key
    parsed = [_parse_token(t) for t in tokens]
    nodes = [t for t in parsed if t["kind"] == "NN"]
    assert [(n["namespace"], n["node"]) for n in nodes] == [(f"/{RIG}", "heli_hil")]
    pubs = {
        t["topic"]: (t, key) for t, key in zip(parsed, tokens, strict=True) if t["kind"] == "MP"
    }
    for name, topic in TOPICS.items():
        fq = wire.fully_qualified(f"/{RIG}", topic.name)
        tok, _ = pubs[fq]
        assert tok["type"] == wire.dds_type_name(topic.msgtype), name
        assert tok["hash"] == KILTED.hash_rihs01(topic.msgtype), name
        assert (tok["zid"], tok["nid"], tok["domain"]) == (nodes[0]["zid"], "0", DOMAIN)
    # every sample: its attachment's GID is its publisher token's, sequences without gaps,
    # a payload rosbags decodes
    decoded: dict[str, list] = {}
    for fq, (tok, token_key) in pubs.items():
        key = f"{DOMAIN}/{fq.strip('/')}/{tok['type']}/{tok['hash']}"
        samples = data.get(key, [])
        msgtype = next(t.msgtype for t in TOPICS.values() if wire.dds_type_name(t.msgtype)
                       == tok["type"])  # fmt: skip
        atts = [wire.parse_attachment(a) for _, a in samples]
        assert all(g == wire.gid(token_key) for _, _, g in atts), fq
        seqs = [s for s, _, _ in atts]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), fq  # no gaps
        assert all(p[:4] == b"\x00\x01\x00\x00" for p, _ in samples), fq  # CDR LE header
        decoded[fq] = [KILTED.deserialize_cdr(p, msgtype) for p, _ in samples]
    js = decoded[f"/{RIG}/joint_states"]
    assert len(js) >= 0.95 * cycles, (len(js), cycles)  # 401 in a 2 s flight
    assert all(m.name == list(model.JOINTS) for m in js)
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in js]
    assert np.median(np.diff(stamps)) == pytest.approx(0.005, abs=1e-6)  # the loop's grid
    ref = decoded[f"/{RIG}/joint_states_reference"]
    assert len(ref) == len(js) and all(len(m.velocity) == 0 for m in ref)
    assert len(decoded["/tf"]) == len(js)
    diag = [m.status[0] for m in decoded["/diagnostics"]]
    service = [d.message for d in diag if d.name.endswith("service")]
    assert service[0].startswith("INIT") and service[-1] == "SAFE", service
    assert late and KILTED.deserialize_cdr(late[0], "std_msgs/msg/String").data.startswith(
        "<?xml"
    )  # the cache answered the late subscriber

    # the recording: ROS 2 MCAP that rosbags' AnyReader and mcap-ros2-support both read
    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {wire.fully_qualified(f"/{RIG}", t.name): t.msgtype
                          for t in TOPICS.values()}  # fmt: skip
        js_conn = [c for c in reader.connections if c.topic == f"/{RIG}/joint_states"]
        bag_js = [reader.deserialize(raw, c.msgtype)
                  for c, _, raw in reader.messages(connections=js_conn)]  # fmt: skip
    assert len(bag_js) >= 0.95 * cycles and bag_js[0].name == list(model.JOINTS)
    with bag.open("rb") as fh:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert r.get_header().profile == "ros2"
        schemas = {s.encoding for s in r.get_summary().schemas.values()}
        got = defaultdict(int)
        for _, channel, _, msg in r.iter_decoded_messages():
            assert channel.message_encoding == "cdr"
            got[channel.topic] += 1
            if channel.topic == f"/{RIG}/robot_description":
                assert "<robot" in msg.data
    assert schemas == {"ros2msg"}
    assert got[f"/{RIG}/joint_states"] == len(bag_js) and got["/diagnostics"] > 0
    assert "ROS 2 messages" in rec_out and not math.isnan(bag_js[-1].velocity[0])
    # the documented client saw the node's tokens, the joint states and the run's end
    assert f"NN @ros2_lv/{DOMAIN}/" in doc_out and "MP @ros2_lv" in doc_out, doc_out
    # (it connects once the service listens, Zenoh retrying: it may miss the first samples)
    assert re.search(r"^joint_states \d+: pitch [-+]\d", doc_out, re.M), doc_out
    states = [line.split()[1] for line in doc_out.splitlines() if line.startswith("service ")]
    assert states[-1] == "SAFE" and "RUNNING" in states, doc_out
