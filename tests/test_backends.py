"""Backend conformance: one suite every backend passes (issue 10), run against `can`
(a heli-devsim process on a real udp_multicast bus), `sim` (in this process) and
`quanser` (the FAKE Quanser board: no real board exists here). Each rig is checked
from its own side (device status, board state), not through the backend under test."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from heli_hil.backends import BackendRefused, backend_names, make_backend
from heli_hil.backends.base import BackendError
from heli_hil.config import load_config
from heli_hil.controllers.registry import make_controller
from heli_hil.references import make_reference
from heli_hil.safety import State
from heli_hil.service import Service
from heli_hil.telemetry import NoTelemetry
from tests.harness import TOLERANT, NaNAfter, wait_until
from tests.rigs import CanRig, QuanserRig, SimRig, cycles, fake_sdk

NO_MLOCK = {"service": {"realtime": {"mlockall": False}}}
REST_PITCH_DEG = -40.5


def build(kind: str, cfg, request, tmp_path):
    if kind == "can":
        request.getfixturevalue("netns")
        return CanRig(cfg, tmp_path)
    if kind == "sim":
        return SimRig(cfg)
    return QuanserRig(cfg)


@pytest.fixture(params=["can", "sim", "quanser"])
def kind(request):
    return request.param


@pytest.fixture
def sdk():
    with fake_sdk():
        yield


@pytest.fixture
def rig(kind, request, tmp_path, sdk):
    """A rig with limits that ride out this VM's stalls (the watchdog test uses the
    defaults)."""
    r = build(kind, load_config(Path(TOLERANT), NO_MLOCK), request, tmp_path)
    yield r
    r.close()


@pytest.fixture
def strict_rig(kind, request, tmp_path, sdk):
    r = build(kind, load_config(None, NO_MLOCK), request, tmp_path)
    yield r
    r.close()


def test_the_three_backends_are_registered_by_name():
    assert backend_names()[:3] == ["can", "quanser", "sim"]
    with pytest.raises(BackendRefused, match=r"unknown backend 'nope' .*can, quanser, sim"):
        make_backend("nope", load_config(), None, lockstep=False)


def test_open_without_a_rig_is_a_clear_error(rig):
    backend = rig.nowhere()
    if backend is None:
        pytest.skip(f"the {rig.name} backend is its own rig")
    with backend, pytest.raises(BackendError) as err:
        backend.open()
    msg = str(err.value)
    assert "\n" not in msg and ("no heartbeat" in msg or "found" in msg), msg


@pytest.mark.realtime
def test_arm_read_write_disarm_close_twice(rig):
    period = rig.cfg.run.period_s
    with rig.backend() as b:
        b.open()
        assert b.arm(clear_watchdog=False) == []
        s = b.read_sample()
        assert abs(math.degrees(s.angles[0]) - REST_PITCH_DEG) < 1.0  # zeroed at rest
        assert b.status().enabled
        cycles(b, (2.0, 1.0), 5, period)
        wait_until(
            lambda: (
                (cycles(b, (2.0, 1.0), 2, period), o := rig.outputs())
                and abs(o[0] - 2.0) < 0.02
                and abs(o[1] - 1.0) < 0.02
            ),
            "the rig never drove the commanded volts",
        )
        b.disarm()
        assert not b.status().enabled
        assert rig.outputs() == [0.0, 0.0]
        b.disarm()  # again: safe at any time
        b.close()
    b.close()  # a third time, after the with block's


@pytest.mark.realtime
def test_disarm_at_any_time(rig):
    b = rig.backend()
    b.disarm()  # before open
    b.open()
    b.disarm()  # before arm
    b.arm(clear_watchdog=False)
    b.disarm()
    b.disarm()
    b.close()
    assert rig.outputs() == [0.0, 0.0]


@pytest.mark.realtime
def test_watchdog_expiry_is_a_fault_latched_until_cleared(strict_rig):
    """A loop that stops feeding the rig: its watchdog sets 0 V and latches; the backend
    says so; the next run is refused until it asks to clear."""
    rig, period = strict_rig, strict_rig.cfg.run.period_s
    with rig.backend() as b:
        b.open()
        b.arm(clear_watchdog=False)
        try:
            cycles(b, (1.5, 1.0), 20, period)
        except BackendError as exc:  # a stall of this VM outlasted the 50 ms watchdog: the
            assert "watchdog" in str(exc)  # expiry came early, as it must; go on from there
        wait_until(lambda: rig.expired(), "the rig's watchdog never expired")  # a stall
        assert rig.outputs() == [0.0, 0.0]
        with pytest.raises(BackendError):
            for _ in range(50):  # the expiry surfaces within a few cycles
                b.read_sample()
                if b.status().watchdog_expired or not b.status().enabled:
                    raise BackendError("reported by status")
                b.write((1.5, 1.0))
        b.disarm()
    with rig.backend() as b:
        b.open()
        with pytest.raises(BackendError, match=r"latched.*--clear-watchdog"):
            b.arm(clear_watchdog=False)
        b.disarm()
    with rig.backend() as b:
        b.open()
        notes = b.arm(clear_watchdog=True)
        assert any("cleared" in n for n in notes)
        cycles(b, (0.0, 0.0), 5, period)
        b.disarm()
    assert not rig.expired() and rig.outputs() == [0.0, 0.0]


@pytest.mark.realtime
def test_a_fault_under_the_loop_ends_at_zero_volts_and_disarmed(rig):
    cfg = rig.cfg
    with rig.backend() as b:
        svc = Service(
            cfg, b, NaNAfter(make_controller("lqr", cfg), 200),
            make_reference("circle", cfg.references), NoTelemetry(), duration=5.0,
            lockstep=False,
        )  # fmt: skip
        res = svc.run()
    assert res.state is State.FAULT and "not finite" in res.fault
    assert len(res.log["t"]) == 200  # the NaN never reached the amplifiers
    assert rig.outputs() == [0.0, 0.0]
    assert not rig.expired()  # disarmed by the service, not by the watchdog


def test_a_stall_inside_a_drain_does_not_age_every_later_sample():
    """A frame that arrived during a stall of the service, after its drain began, is
    dated by its receive timestamp, not by the drain's start: the clock map keeps the
    smallest transit it sees, so one frame dated 10 ms early used to age every sample
    after it by 10 ms (and trip the stale-sample limit at 1 kHz)."""
    import time

    import can

    from heli_hil import protocol as P
    from heli_hil.backends.can import CanBackend

    cfg = load_config()
    be = CanBackend("virtual", cfg.rig.io(), period=0.001, lockstep=False,
                    heartbeat_timeout_s=1.0, silence_s=1.0)  # fmt: skip

    def frame(counter: int, device_s: float) -> can.Message:
        msg = P.encode(P.ENC, {"pitch_counts": 0, "yaw_counts": 0, "sample_counter": counter,
                               "device_time_us": round(device_s * 1e6), "pitch_index_counts": 0,
                               "yaw_index_counts": 0, "pitch_index_events": 0,
                               "yaw_index_events": 0})  # fmt: skip
        msg.timestamp = time.time()  # it arrives now, as the kernel stamps it
        return msg

    device_origin = time.monotonic() - 5.0  # the device started 5 s ago, on this clock
    at = time.monotonic() - device_origin
    be._take_encoder([frame(1, at)], now=time.monotonic() - 0.010)  # drain began 10 ms ago
    age_1 = time.monotonic() - be._enc_t
    at = time.monotonic() - device_origin
    be._take_encoder([frame(2, at)], now=time.monotonic())
    age_2 = time.monotonic() - be._enc_t
    assert age_1 < 0.002 and age_2 < 0.002, (age_1, age_2)  # not the stall's 10 ms


def test_warming_the_write_sends_nothing_and_moves_no_sequence_number():
    """`warm` makes a command frame (and packs it where the bus's send packs)
    without sending it: a listener on the bus hears only the real writes, whose
    sequence numbers follow each other as if no warm had been."""
    import can

    from heli_hil import protocol as P
    from heli_hil.backends.can import CanBackend

    cfg = load_config()
    be = CanBackend("virtual", cfg.rig.io(), period=0.005, lockstep=False,
                    heartbeat_timeout_s=1.0, silence_s=1.0)  # fmt: skip
    with can.Bus(interface="virtual", channel="warm", receive_own_messages=False) as bus, \
            can.Bus(interface="virtual", channel="warm") as listener:  # fmt: skip
        be.bus = bus
        be.warm()  # no session yet: nothing to make
        be.session = 7
        be.warm()
        be.write((2.0, -1.0))
        be.warm()
        be.warm()
        be.write((3.0, 0.5))
        heard = []
        while (msg := listener.recv(timeout=0.2)) is not None:
            heard.append(P.unpack(msg, P.SERVICE_TX))
    assert [m.seq for m in heard] == [1, 2]
    assert [m.pitch_board_v for m in heard] == pytest.approx(
        [cfg.rig.io().board_volts(v)[0] for v in ((2.0, -1.0), (3.0, 0.5))], abs=1e-3
    )
