"""The frame codec: what the DBC encodes, and every way a frame is refused."""

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from heli_hil import protocol as P
from heli_hil.bus import BusError, parse_spec
from heli_hil.device_sim.faults import CampaignFault, FaultSet
from heli_hil.protocol import codec
from tests.test_device_fuzz import frames as fuzz_frames


def test_command_round_trip_and_strict_range():
    v = {"pitch_board_v": 2.5, "yaw_board_v": -1.25, "seq": 9, "session": 0xBEEF}
    msg = P.encode(P.CMD, v)
    assert not msg.is_fd and len(msg.data) == 8
    assert P.decode(msg, P.SERVICE_TX) == v
    with pytest.raises(Exception, match="pitch_board_v"):
        P.encode(P.CMD, {**v, "pitch_board_v": 12.0})
    with pytest.raises(Exception, match="session"):  # 0 is no session: never sent
        P.encode(P.CMD, {**v, "session": 0})


def test_encoder_frame_is_fd_with_32_bit_counts_and_index_latches():
    v = {"pitch_counts": -(2**31), "yaw_counts": 2**31 - 1, "sample_counter": 2**32 - 1,
         "device_time_us": 5, "pitch_index_counts": 4095, "yaw_index_counts": 0,
         "pitch_index_events": 255, "yaw_index_events": 1}  # fmt: skip
    msg = P.encode(P.ENC, v)
    assert msg.is_fd and len(msg.data) == 24
    assert P.decode(msg, P.DEVICE_TX) == v


def raw(frame_id, data, **kw):
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, **kw)


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (raw(0x123, bytes(8)), "unexpected frame id"),
        (raw(P.ENC, bytes(16), is_fd=True), "unexpected frame id"),  # right id, wrong sender
        (raw(P.CMD, bytes(4)), "4 bytes, expected 8"),
        (raw(P.CMD, (20000).to_bytes(2, "little", signed=True) + bytes(6)), "outside"),
        (raw(P.CTRL, bytes([9, 1, 0]) + bytes(5)), "request = 9 outside"),
        (can.Message(is_error_frame=True), "error frame"),
        (can.Message(arbitration_id=P.CMD, data=bytes(8), is_extended_id=True), "unexpected"),
    ],
)
def test_bad_frames_are_refused_with_a_reason(msg, reason):
    with pytest.raises(P.FrameError, match=reason):
        P.decode(msg, P.SERVICE_TX)


def test_sequence_tracker_moves_forward_across_the_wrap():
    s = P.SeqTracker()
    assert s.accept(65534) and s.accept(65535) and s.accept(0) and s.accept(1)
    assert not s.accept(1)  # repeated
    assert not s.accept(65535)  # stale
    assert s.accept(100)  # a gap forward is fine (a lost frame)
    s.restart(7)  # a session OPEN: a fresh window after its own number
    assert not s.accept(7) and s.accept(8)


def test_sequence_reached_and_lag_across_the_wrap():
    assert P.seq_reached(3, 65534) and P.seq_reached(5, 5) and not P.seq_reached(65534, 3)
    assert P.seq_lag(3, 65534) == 5 and P.seq_lag(65534, 3) == 0
    big = P.COUNTER_MODULO  # the encoder's 32-bit sample counter wraps the same way
    assert P.seq_reached(2, big - 3, big) and not P.seq_reached(big - 3, 2, big)


@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=64))
def test_decode_never_crashes(frame_id, data):
    msg = raw(frame_id, data, is_fd=len(data) > 8)
    try:
        values = P.decode(msg, P.SERVICE_TX)
    except P.FrameError:
        return
    assert frame_id in P.SERVICE_TX and isinstance(values, dict)


def test_bus_specs():
    assert parse_spec("vcan0") == {"interface": "socketcan", "channel": "vcan0"}
    assert parse_spec("udp_multicast")["hop_limit"] == 0
    assert parse_spec("udp_multicast:239.1.2.3")["channel"] == "239.1.2.3"
    assert parse_spec("virtual:x") == {"interface": "virtual", "channel": "x"}
    assert parse_spec("pcan:PCAN_USBBUS1") == {"interface": "pcan", "channel": "PCAN_USBBUS1"}
    assert parse_spec("default") == {}
    for bad, why in (("", "empty"), ("nosuch:1", "unknown interface"), ("kvaser", "CHANNEL")):
        with pytest.raises(BusError, match=why):
            parse_spec(bad)


def test_random_campaign_is_seeded():
    def schedule(seed):
        f = FaultSet()
        f.add(CampaignFault(target="campaign", kind="random", seed=seed, for_s=60.0), 0.0)
        seen = [(d["target"], d["kind"]) for k in range(6000) for d in f.describe(k * 0.01)]
        return seen

    assert schedule(4) == schedule(4)
    assert schedule(4) != schedule(5)
    assert len(set(schedule(4))) > 5


def test_endless_campaign_is_drawn_as_it_goes():
    """Without for_s a campaign runs for ever: the device holds only the faults near
    its clock, not an hour of them (which overloaded the simulator's loop)."""
    f = FaultSet()
    f.add(CampaignFault(target="campaign", kind="random", seed=1, mean_interval_s=0.05), 0.0)
    for k in range(20000):  # 1000 s of device time
        f.any_live(k * 0.05)
    assert len(f._faults) < 100
    assert f.describe(1000.0) == f.describe(1000.0)  # and it still goes on


# -- the generated codecs equal cantools, frame by frame ---------------------------------
def _in_range(sig):
    """Scaled values a signal may carry: its declared range, on its raw grid."""
    lo = sig.minimum if sig.minimum is not None else -(2**31)
    hi = sig.maximum if sig.maximum is not None else 2**31 - 1
    raw_lo, raw_hi = round((lo - sig.offset) / sig.scale), round((hi - sig.offset) / sig.scale)
    return st.integers(raw_lo, raw_hi).map(lambda r: sig.conversion.raw_to_scaled(r, False))


@pytest.mark.parametrize("message", codec.DB.messages, ids=lambda m: m.name)
@given(data=st.data())
def test_generated_codec_equals_cantools_on_every_payload(message, data):
    """Any payload of the frame's length (most of them out of range): decoded the same,
    to the type of each value, and refused exactly when cantools' values break a range."""
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    ref = message.decode(payload, decode_choices=False, scaling=True)
    out_of_range = [
        s.name for s in message.signals
        if (s.minimum is not None and ref[s.name] < s.minimum - 1e-9)
        or (s.maximum is not None and ref[s.name] > s.maximum + 1e-9)
    ]  # fmt: skip
    msg = raw(message.frame_id, payload, is_fd=message.is_fd)
    accept = frozenset({message.frame_id})
    if out_of_range:
        with pytest.raises(P.FrameError, match=f"{out_of_range[0]} = "):  # the first, in order
            P.decode(msg, accept)
        return
    got = P.decode(msg, accept)
    assert got == ref
    assert [type(v) for v in got.values()] == [type(ref[k]) for k in got]
    assert P.encode(message.frame_id, got).data == message.encode(ref, strict=True)


@pytest.mark.parametrize("message", codec.DB.messages, ids=lambda m: m.name)
@given(data=st.data())
def test_generated_encoder_equals_cantools_and_refuses_what_it_refuses(message, data):
    """Values in range (and some just outside): the same bytes as cantools' strict
    encode, and an EncodeError wherever cantools raises."""
    values = {}
    for s in message.signals:
        values[s.name] = data.draw(
            st.one_of(_in_range(s), st.floats(-1e6, 1e6), st.integers(-(2**33), 2**33))
        )
    try:
        want = message.encode(values, strict=True)
    except Exception:
        with pytest.raises(P.EncodeError):
            P.encode(message.frame_id, values)
        return
    assert bytes(P.encode(message.frame_id, values).data) == want


def test_encode_names_a_missing_or_unknown_signal():
    v = {"pitch_board_v": 1.0, "yaw_board_v": 0.0, "seq": 1, "session": 1}
    with pytest.raises(P.EncodeError, match="missing \\['seq'\\]"):
        P.encode(P.CMD, {k: x for k, x in v.items() if k != "seq"})
    with pytest.raises(P.EncodeError, match="unknown \\['volts'\\]"):
        P.encode(P.CMD, {**v, "volts": 3.0})


def cantools_decode(msg, accept):
    """What every frame decoded to before the codecs were generated: cantools, then the
    checks the DBC cannot say (id, sender, length, declared ranges)."""
    if msg.is_error_frame or msg.is_extended_id or msg.arbitration_id not in accept:
        raise P.FrameError("refused")
    m = codec.DB.get_message_by_frame_id(msg.arbitration_id)
    if len(msg.data) != m.length:
        raise P.FrameError("length")
    values = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
    for sig in m.signals:
        v, lo, hi = values[sig.name], sig.minimum, sig.maximum
        if (lo is not None and v < lo - 1e-9) or (hi is not None and v > hi + 1e-9):
            raise P.FrameError("range")
    return values


@given(fuzz_frames)
def test_generated_codec_equals_cantools_on_the_fuzz_tests_frames(msg):
    """The hostile frames of test_device_fuzz, on both ends' accept sets."""
    for accept in (P.SERVICE_TX, P.DEVICE_TX):
        try:
            want = cantools_decode(msg, accept)
        except P.FrameError:
            with pytest.raises(P.FrameError):
                P.decode(msg, accept)
            continue
        assert P.decode(msg, accept) == want
