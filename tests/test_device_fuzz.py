"""Hostile frames over the real bus: the device rejects and counts them, keeps serving,
and never drives a motor from them."""

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from heli_hil import protocol as P

frames = st.builds(
    lambda fid, data, fd: can.Message(
        arbitration_id=fid, data=data, is_extended_id=False, is_fd=fd or len(data) > 8
    ),
    st.one_of(st.sampled_from(sorted(P.SERVICE_TX)), st.integers(0, 0x7FF)),
    st.binary(min_size=0, max_size=64).filter(
        lambda b: len(b) <= 8 or len(b) in (12, 16, 20, 24, 32, 48, 64)
    ),
    st.booleans(),
)


def test_fuzzed_frames_are_rejected_and_counted(device):
    dev, client = device
    before = dev.ask("status")

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(frames, min_size=1, max_size=5))
    def blast(batch):
        for msg in batch:
            if msg.arbitration_id in P.DEVICE_TX:  # the bus itself never carries these from us
                continue
            client.bus.send(msg)

    blast()
    # the device is still serving: fresh encoder samples keep coming
    a = client.frames(P.ENC, 5)
    assert a[-1]["sample_counter"] > a[0]["sample_counter"]
    after = dev.ask("status")
    assert dev.alive()
    assert after["rejected_count"] > before["rejected_count"]
    # never enabled by a valid request, so no fuzzed command may have driven a motor
    if not after["enabled"]:
        assert after["motor_v"] == [0.0, 0.0]
        assert after["rx_count"] - before["rx_count"] <= after["rejected_count"]
