"""The live telemetry as a Foxglove WebSocket server (`heli-telemetry foxglove`): every
Zenoh sample of heli/<rig>/{state,status,timing} is relayed, as it arrives, to a
Foxglove channel of the same topic, JSON-encoded with the same JSON Schema as the MCAP
recordings (docs/telemetry.md). The saved layout `configs/foxglove/heli_hil.json` shows
the paper's plots."""

from __future__ import annotations

import threading
import time

import foxglove
import zenoh

from heli_hil.telemetry import STREAMS, key, sample_internals, schema_name, stream_schema_bytes


def _channel(topic: str, stream: str, payload: bytes) -> foxglove.Channel:
    schema = foxglove.Schema(
        name=schema_name(stream),
        encoding="jsonschema",
        data=stream_schema_bytes(stream, sample_internals(stream, payload)),
    )
    return foxglove.Channel(topic, message_encoding="json", schema=schema)


class FoxgloveBridge:
    """Zenoh subscribers feeding Foxglove channels on a WebSocket server."""

    def __init__(self, session: zenoh.Session, rig: str, host: str, port: int):
        self.server = foxglove.start_server(name=f"heli_hil {rig}", host=host, port=port)
        self.count = dict.fromkeys(STREAMS, 0)
        self._lock = threading.Lock()
        self._rig = rig
        # the state channel is advertised with the first state sample: its schema lists
        # that controller's internals
        self._channels = {s: _channel(key(rig, s), s, b"") for s in STREAMS if s != "state"}
        self._subs = [
            session.declare_subscriber(key(rig, s), lambda smp, s=s: self._relay(s, smp))
            for s in STREAMS
        ]

    @property
    def port(self) -> int:
        return self.server.port

    def _relay(self, stream: str, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with self._lock:
            channel = self._channels.get(stream)
            if channel is None:
                channel = self._channels[stream] = _channel(key(self._rig, stream), stream, payload)
            self.count[stream] += 1
        channel.log(payload, log_time=time.time_ns())

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for c in self._channels.values():
            c.close()
        self.server.stop()
