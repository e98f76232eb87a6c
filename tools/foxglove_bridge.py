"""The live telemetry as a Foxglove WebSocket server (`heli-telemetry foxglove`): every
Zenoh sample of heli/<rig>/{state,status,timing} is relayed, as it arrives, to a
Foxglove channel of the same topic, JSON-encoded with the same JSON Schema as the MCAP
recordings (docs/telemetry.md). The saved layout `configs/foxglove/heli_hil.json` shows
the paper's plots."""

from __future__ import annotations

import json
import threading
import time

import foxglove
import zenoh

from heli_hil.telemetry import STREAMS, key, schema_name, stream_schema


def _channel(topic: str, stream: str) -> foxglove.Channel:
    schema = foxglove.Schema(
        name=schema_name(stream),
        encoding="jsonschema",
        data=json.dumps(stream_schema(stream)).encode(),
    )
    return foxglove.Channel(topic, message_encoding="json", schema=schema)


class FoxgloveBridge:
    """Zenoh subscribers feeding Foxglove channels on a WebSocket server."""

    def __init__(self, session: zenoh.Session, rig: str, host: str, port: int):
        self.server = foxglove.start_server(name=f"heli_hil {rig}", host=host, port=port)
        self.count = dict.fromkeys(STREAMS, 0)
        self._lock = threading.Lock()
        self._channels = {s: _channel(key(rig, s), s) for s in STREAMS}
        self._subs = [
            session.declare_subscriber(key(rig, s), lambda smp, s=s: self._relay(s, smp))
            for s in STREAMS
        ]

    @property
    def port(self) -> int:
        return self.server.port

    def _relay(self, stream: str, sample: zenoh.Sample) -> None:
        self._channels[stream].log(sample.payload.to_bytes(), log_time=time.time_ns())
        with self._lock:
            self.count[stream] += 1

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for c in self._channels.values():
            c.close()
        self.server.stop()
