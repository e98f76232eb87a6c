"""The remote E-stop's format and intake (heli_hil.lab.estop, docs/estop.md): its bytes,
the trust in operators' certificates, and every refusal counted by its reason."""

import struct

import pytest

from heli_hil.lab import estop as E
from heli_hil.tools.labcerts import Lab

NOW = 1.8e9  # a wall-clock instant (2027), Unix s


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    root = tmp_path_factory.mktemp("lab")
    lab = Lab(root)
    lab.alice = lab.issue("operator", "alice")
    lab.bob_tls = lab.issue("operator", "bob", ecdsa=True)  # a TLS cert of ECDSA ...
    lab.bob = lab.issue("operator", "bob", suffix=".sign")  # ... and bob's Ed25519 one
    lab.station = lab.issue("station", "desk1")
    lab.old = lab.issue("operator", "carol", expired=True)
    lab.other = Lab(root / "other")
    lab.mallory = lab.other.issue("operator", "alice")  # "alice" from another CA
    return lab


def message(key_path, rig="rig1", operator="alice", at: float | None = NOW, counter=1):
    key = E.load_signing_key(key_path)
    return E.sign(E.Estop(rig, operator, E.timestamp_now(at), counter), key)


def test_the_bytes_are_as_documented(lab):
    e = E.Estop("rig1", "alice", 0x0102_0304_0506, 7)
    m = E.sign(e, E.load_signing_key(lab.alice[1]))
    assert m[:4] == b"HEST" and m[4] == 1 and m[5] == 4 and m[6] == 5 and m[7] == 0
    assert m[8:14] == bytes([1, 2, 3, 4, 5, 6]) and struct.unpack(">Q", m[14:22]) == (7,)
    assert m[22:26] == b"rig1" and m[26:31] == b"alice" and len(m) == 31 + 64
    assert E.parse(m) == (e, m[:31], m[31:])
    # the timestamp: 10 us units since 2015-01-01 (MAVLink 2), good for ~89 years
    assert E.timestamp_now(E.EPOCH_2015 + 1.0) == 100_000
    for rig in ("rig 1", "rig1\n", "", "r" * 64):
        with pytest.raises(E.EstopError, match="rig name"):
            E.Estop(rig, "alice", 0, 0).body()


def test_operators_are_those_the_lab_ca_issued_with_ou_operator(lab):
    ops, notes = E.trusted_operators([lab.root / "operators"], lab.ca)
    assert set(ops) == {"alice", "bob"}  # bob's ECDSA TLS cert skipped, his .sign.pem taken
    assert any("not Ed25519" in n for n in notes) and any("not valid now" in n for n in notes)
    for bad, why in (
        (lab.station[0], "OU=station, not an operator"),
        (lab.mallory[0], "not issued by the lab CA"),
        (lab.old[0], "not valid now"),
        (lab.bob_tls[0], "not Ed25519"),
        (lab.root / "nope.pem", "cannot read"),
        (lab.alice[1], "not a PEM certificate"),
    ):
        with pytest.raises(E.EstopError, match=why):
            E.trusted_operators([bad], lab.ca)
    with pytest.raises(E.EstopError, match="no operator certificate"):
        E.trusted_operators([lab.root / "stations"], lab.ca)


def test_every_bad_estop_is_refused_and_counted_by_reason(lab):
    ops, _ = E.trusted_operators([lab.alice[0]], lab.ca)
    intake = E.Intake("rig1", ops, max_age_s=5.0, rate_hz=1000.0, burst=100, started=NOW - 1)
    good = message(lab.alice[1], at=NOW, counter=3)
    cases = {
        "malformed": [
            b"",
            b"HEST" + bytes(80),
            good[:-1],
            good + b"x",
            b"x" * 4000,
            good[:5] + b"\x09" + good[6:],
        ],
        "wrong_rig": [message(lab.alice[1], rig="rig2")],
        "unknown_operator": [message(lab.station[1], operator="desk1")],
        "bad_signature": [
            message(lab.mallory[1]),
            good[:-1] + bytes([good[-1] ^ 1]),
            good[:14] + struct.pack(">Q", 4) + good[22:],
        ],
        "stale": [message(lab.alice[1], at=NOW - 6), message(lab.alice[1], at=NOW + 6)],
        "replayed": [message(lab.alice[1], at=NOW - 1.5)],  # signed before the run began
    }
    for reason, msgs in cases.items():
        for m in msgs:
            assert not intake.offer(m, now=0.0, wall=NOW), reason
        assert intake.refused[reason] == len(msgs), (reason, intake.refused)
    assert intake.taken is None
    assert intake.offer(good, now=1.0, wall=NOW + 0.5)
    assert intake.taken == E.Taken(E.Estop("rig1", "alice", E.timestamp_now(NOW), 3), 1.0)
    assert not intake.offer(good, now=1.0, wall=NOW + 0.5)  # the same again
    older = message(lab.alice[1], at=NOW, counter=2)  # an older counter, same instant
    assert not intake.offer(older, now=1.0, wall=NOW + 0.5)
    assert intake.refused["replayed"] == 3 and intake.accepted == 1
    assert intake.offer(message(lab.alice[1], at=NOW, counter=4), now=1.0, wall=NOW)


def test_a_flood_is_dropped_unread_past_the_rate_limit(lab):
    ops, _ = E.trusted_operators([lab.alice[0]], lab.ca)
    intake = E.Intake("rig1", ops, max_age_s=5.0, rate_hz=10.0, burst=5, started=NOW - 1)
    for _ in range(1000):  # in one instant: 5 are looked at, the rest dropped
        intake.offer(b"junk", now=0.0, wall=NOW)
    assert intake.refused["malformed"] == 5 and intake.refused["flood"] == 995
    assert intake.offer(message(lab.alice[1]), now=0.1, wall=NOW)  # the bucket refills
    assert intake.report()["refused"]["flood"] == 995


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rig", "rig 1"], "--rig 'rig 1'"),
        (["--cert", "{root}/nope.pem"], "nope.pem: cannot read"),
        (["--operator-key", "{root}/ca.pem"], "not an unencrypted PEM private key"),
        (["--cert", "{root}/stations/desk1.pem"], "not an operator's certificate"),
        (["--operator-key", "{root}/stations/desk1.key"], "is not the key of --cert"),
        (["--wait", "-1"], "--wait"),
    ],
)
def test_heli_lab_estop_bad_input_is_one_line(lab, args, message, capsys):
    from heli_hil.lab import cli

    given = {"--rig": "rig1", "--operator-key": str(lab.alice[1]), "--cert": str(lab.alice[0])}
    it = iter(a.format(root=lab.root) for a in args)
    given.update(zip(it, it, strict=True))
    with pytest.raises(SystemExit) as end:
        cli.script(["estop", *[x for kv in given.items() for x in kv]])
    err = capsys.readouterr().err
    assert end.value.code == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_the_gate_stops_the_loop_and_the_sim_board_latches_until_cleared(lab, cfg):
    """In process, over the sim board in lockstep: the E-stop taken by the intake (from a
    real Zenoh session's subscriber) ends the run at the next cycle, FAULT, with its
    operator; the board's watchdog latches the stop, the next run is refused until
    --clear-watchdog, and that one flies to SAFE."""
    import zenoh

    from heli_hil.controllers.registry import make_controller
    from heli_hil.device_sim.board_backend import SimBackend
    from heli_hil.references import make_reference
    from heli_hil.safety import State
    from heli_hil.service import Service
    from heli_hil.telemetry import NoTelemetry, zenoh_config

    ops, _ = E.trusted_operators([lab.alice[0]], lab.ca)
    session = zenoh.open(zenoh_config(cfg.telemetry.model_copy(update={"listen": []})))
    try:

        def run(board, clear=False, estop_after=None):
            intake = E.Intake("rig1", ops, max_age_s=5.0, rate_hz=10.0, burst=5)
            gate = E.EstopGate(intake, session)
            ctrl = make_controller("ipd", cfg)
            if estop_after is not None:  # the operator presses after n steps
                step, n = ctrl.step, [0]

                def pressing(*a):
                    n[0] += 1
                    if n[0] == estop_after:
                        intake.offer(message(lab.alice[1], at=None))
                    return step(*a)

                ctrl.step = pressing
            backend = SimBackend(cfg, lockstep=True, board=board)
            svc = Service(cfg, backend, ctrl, make_reference("circle", cfg.references),
                          NoTelemetry(), duration=2.0, lockstep=True, clear_watchdog=clear,
                          remote=[gate])  # fmt: skip
            try:
                return svc.run(), backend.board
            finally:
                gate.close()

        res, board = run(None, estop_after=50)
        assert res.state is State.FAULT and res.exit_code == 1
        # taken in step 50 (k=49), stopped at the next cycle, which wrote nothing
        assert res.fault == "remote E-stop by alice at t=0.250 s"
        assert len(res.log["t"]) == 50
        assert board.expired and board.outputs == (0.0, 0.0)
        assert any("latched the stop" in n for n in res.notes), res.notes
        res, board = run(board)
        assert res.state is State.FAULT and "watchdog is latched" in res.fault
        res, board = run(board, clear=True)
        assert res.state is State.SAFE, res.fault
    finally:
        session.close()


def test_heli_lab_estop_says_so_when_no_rig_takes_it(lab, capsys):
    """A Zenoh peer there, but no intake subscribed to heli/rig9/estop: exit 1, one line."""
    import json

    import zenoh

    from heli_hil.lab import cli
    from heli_hil.tools.netns import free_port

    port = free_port()
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    with zenoh.open(c):
        code = cli.main(["estop", "--rig", "rig9", "--operator-key", str(lab.alice[1]),
                         "--cert", str(lab.alice[0]), "--connect", f"tcp/127.0.0.1:{port}",
                         "--wait", "0.2"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 1 and out.count("\n") == 1 and "no rig named 'rig9' takes E-stops" in out


def test_the_config_refuses_a_stop_it_cannot_take(lab):
    from heli_hil.config import ConfigError, load_config

    for over, why in (
        ({"estop": {"enabled": True}}, "estop.enabled needs estop.ca and estop.operators"),
        ({"estop": {"enabled": True, "ca": str(lab.ca), "operators": [str(lab.root)]},
          "telemetry": {"enabled": False}}, "estop.enabled needs telemetry"),
        ({"deadman": {"enabled": True}, "telemetry": {"enabled": False}},
         "deadman.enabled needs telemetry"),
        ({"estop": {"rate_hz": 0}}, "estop.rate_hz"),
    ):  # fmt: skip
        with pytest.raises(ConfigError, match=why):
            load_config(overrides=over)
    assert not load_config().estop.enabled and not load_config().deadman.enabled  # opt-in


def test_relative_trust_paths_are_from_the_config_files_folder(lab):
    from heli_hil.config import load_config

    cfg_file = lab.root / "rig.yaml"
    cfg_file.write_text("estop: {enabled: true, ca: ca.pem, operators: [operators]}\n")
    e = load_config(cfg_file).estop
    assert e.ca == lab.ca and e.operators == [lab.root / "operators"]
    assert set(E.trusted_operators(e.operators, e.ca)[0]) == {"alice", "bob"}
