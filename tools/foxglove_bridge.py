"""The live telemetry as a Foxglove WebSocket server (`heli-telemetry foxglove`): every
Zenoh sample of heli/<rig>/{state,status,timing} (of one rig, or of every rig with rig
"*") is relayed, as it arrives, to a Foxglove channel of the same topic, JSON-encoded
with the same JSON Schema as the MCAP recordings (docs/telemetry.md). The saved layout
`configs/foxglove/heli_hil.json` shows the paper's plots.

The state channel is advertised with the first state sample (its schema lists that
controller's internals), so no client can have subscribed to it yet when that sample
arrives. The bridge holds the new channel's samples until every client that subscribes
to anything has subscribed to it too, or at most HOLD_S seconds or HOLD_MAX samples,
and then logs them in order: a viewer connected before the flight gets it from seq 1."""

from __future__ import annotations

import threading
import time

import foxglove
import zenoh
from foxglove.websocket import ChannelView, Client

from heli_hil.telemetry import (
    ALL_RIGS,
    STREAMS,
    key,
    sample_internals,
    schema_name,
    stream_schema_bytes,
)

# messages queued per client before the oldest is dropped (the SDK's default is 1024):
# some 2.5 MB of state samples, 20 s at 200 Hz, a second of a lockstep flight
BACKLOG = 4096
# a client's subscribe comes within milliseconds of the advertise (here: 1-30 ms, with
# 1-100 lockstep samples held); seconds only where a loaded host stalls a process
HOLD_S = 5.0
HOLD_MAX = BACKLOG // 2  # what is held fits in a client's queue when it is let go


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
        # the clients' subscriptions (client id -> channel ids), kept by the server's
        # listener callbacks; they take only this condition's lock, never call the SDK
        self._subscribed: dict[int, set[int]] = {}
        self._changed = threading.Condition()
        self.server = foxglove.start_server(
            name=f"heli_hil {rig}", host=host, port=port, server_listener=self,
            message_backlog_size=BACKLOG,
        )  # fmt: skip
        self.count = dict.fromkeys(STREAMS, 0)
        self._lock = threading.Lock()  # the order of the logs: relays and the release
        # channels by topic. The state channel is advertised with the first state sample
        # (its schema lists that controller's internals); with every rig, each rig's
        # channels are advertised with its first samples
        self._channels: dict[str, foxglove.Channel] = (
            {} if rig == ALL_RIGS
            else {key(rig, s): _channel(key(rig, s), s, b"") for s in STREAMS if s != "state"}
        )  # fmt: skip
        self._held: dict[str, list[tuple[bytes, int]]] = {}  # a new channel's first samples
        self._releases: list[threading.Thread] = []
        self._closing = False
        self._subs = [
            session.declare_subscriber(key(rig, s), lambda smp, s=s: self._relay(s, smp))
            for s in STREAMS
        ]

    @property
    def port(self) -> int:
        return self.server.port

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        """The server's listener: a client subscribed to a channel."""
        with self._changed:
            self._subscribed.setdefault(client.id, set()).add(channel.id)
            self._changed.notify_all()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        """The server's listener: a client unsubscribed, or left."""
        with self._changed:
            subs = self._subscribed.get(client.id, set())
            subs.discard(channel.id)
            if not subs:
                self._subscribed.pop(client.id, None)
            self._changed.notify_all()

    def _relay(self, stream: str, sample: zenoh.Sample) -> None:
        payload, t_ns = sample.payload.to_bytes(), time.time_ns()
        topic = str(sample.key_expr)
        with self._lock:
            self.count[stream] += 1
            held = self._held.get(topic)
            if topic not in self._channels:
                channel = self._channels[topic] = _channel(topic, stream, payload)
                held = self._held[topic] = []
                release = threading.Thread(target=self._release, args=(topic, channel.id()))
                self._releases.append(release)
                release.start()
            if held is None:
                self._channels[topic].log(payload, log_time=t_ns)
                return
            held.append((payload, t_ns))
            full = len(held) >= HOLD_MAX
        if full:
            with self._changed:
                self._changed.notify_all()

    def _ready(self, topic: str, channel_id: int) -> bool:
        """Whether a held channel may go: every client that subscribes to anything has
        subscribed to it (and there is one), the hold is full, or the bridge closes. Under
        the condition's lock; the held list only grows until _release takes it."""
        subs = self._subscribed.values()
        full = len(self._held[topic]) >= HOLD_MAX
        return full or self._closing or (bool(subs) and all(channel_id in s for s in subs))

    def _release(self, topic: str, channel_id: int) -> None:
        """Log a new channel's held samples once the clients had the chance to subscribe
        (at most HOLD_S after it was advertised), then let the relay log directly."""
        with self._changed:
            self._changed.wait_for(lambda: self._ready(topic, channel_id), timeout=HOLD_S)
        with self._lock:
            channel = self._channels[topic]
            for payload, t_ns in self._held.pop(topic):
                channel.log(payload, log_time=t_ns)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        with self._changed:
            self._closing = True
            self._changed.notify_all()
        for r in self._releases:
            r.join()
        for c in self._channels.values():
            c.close()
        self.server.stop()
