"""Telemetry over Zenoh (docs/telemetry.md): a state sample every control period, status
on change and at a fixed rate, timing statistics, and a liveliness token.

Payloads are JSON objects (Zenoh encoding `application/json;heli_hil.<stream>`) with a
schema version `v` and a per-stream sequence number `seq`, so a subscriber can check them
against `heli_hil/telemetry_schema.json` and count losses. Publishers drop rather than
block (CongestionControl.DROP): publishing never waits for the network. Every state of
the service's state machine is published on the status stream when it is entered.
"""

from __future__ import annotations

import copy
import json
import re
import socket
import time
from collections.abc import Iterable
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from heli_hil.config import TelemetryConfig
from heli_hil.errors import HeliError
from heli_hil.lab.client import LabClient

if TYPE_CHECKING:
    from heli_hil.ros2.node import Ros2Node

SCHEMA_VERSION = 2  # 2: every field typed, no null, no $ref (the Foxglove app's reader)
SCHEMA_PATH = Path(__file__).with_name("telemetry_schema.json")
STREAMS = ("state", "status", "timing")
TX_QUEUE_BATCHES = 16
DROP_WAIT_US = 50


class TelemetryError(HeliError, RuntimeError):
    """Zenoh could not be set up, with the reason in one line."""


def zenoh_config(cfg: TelemetryConfig, lab: LabClient | None = None) -> zenoh.Config:
    """The session config: a Zenoh file if given, else peer mode, no multicast scouting,
    and the configured endpoints (127.0.0.1 by default); in the lab, a TLS client of the
    lab router instead of the endpoints (heli_hil.lab.client)."""
    if cfg.config_file is not None and lab is None:
        try:
            return zenoh.Config.from_file(str(cfg.config_file))
        except Exception as exc:  # zenoh raises its own error type
            raise TelemetryError(f"zenoh config {cfg.config_file}: {zenoh_reason(exc)}") from None
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(cfg.mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    c.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    if lab is not None:
        lab.apply(c)
    # room for 80 ms of state samples if the TX thread is late (the default is 2
    # batches), and never more than 50 us of waiting before a sample is dropped
    for queue in ("real_time", "data"):
        c.insert_json5(f"transport/link/tx/queue/size/{queue}", str(TX_QUEUE_BATCHES))
    c.insert_json5(
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop", str(DROP_WAIT_US)
    )
    lease(c, cfg.lease_s)
    return c


def lease(c: zenoh.Config, seconds: float) -> None:
    """Announce a link lease of `seconds`: the other side closes a link silent this
    long, so a frozen process (which closes nothing) is seen gone then, and its
    liveliness tokens with it (the dead-man's stations, docs/estop.md). Keep-alives go
    out four times a lease."""
    c.insert_json5("transport/link/tx/lease", str(max(1, round(seconds * 1000))))


def zenoh_reason(exc: BaseException) -> str:
    """Zenoh's error text without its Rust wrappers and source locations."""
    text = str(exc)
    inner = re.search(r'msg: "(.*?)"', text)
    if inner:
        text = inner.group(1)
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", text).strip().rstrip(".")


def open_session(cfg: TelemetryConfig, lab: LabClient | None = None) -> zenoh.Session:
    try:
        return zenoh.open(zenoh_config(cfg, lab))
    except Exception as exc:
        reason = zenoh_reason(exc)
        if lab is None:
            where = f"listen {cfg.listen}, connect {cfg.connect}"
        else:
            where = f"lab router {lab.router} as {lab.name}, certificate {lab.cert}"
            if reason.startswith("Unable to connect"):
                reason = router_unreachable(lab)
        raise TelemetryError(f"cannot open a Zenoh session ({where}): {reason}") from None


def router_unreachable(lab: LabClient) -> str:
    """Why the lab router could not be joined: nothing takes a TCP connection on its
    port (the router is down, or another address), or something does and the TLS
    session failed (a certificate or CA that is not the lab's)."""
    host, _, port = lab.router.split("/", 1)[-1].rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=2).close()
    except (OSError, ValueError) as exc:
        why = getattr(exc, "strerror", None) or exc
        return f"the router is not running there (tcp {host}:{port}: {why})"
    return f"the router is up, the TLS handshake failed: a certificate not of the lab CA {lab.ca}?"


ALL_RIGS = "*"  # `--rig '*'`: every rig, a key-expression chunk's wildcard


def key(rig: str, stream: str) -> str:
    """The key of a rig's stream; with rig ALL_RIGS, the key expression of every rig's."""
    return f"heli/{rig}/{stream}"


def rig_of(topic: str) -> str:
    """The rig's name in a key heli/<rig>/<stream>."""
    return topic.split("/")[1] if topic.count("/") >= 2 else ""


def schema_name(stream: str) -> str:
    """The stream's schema: its `$defs` entry in telemetry_schema.json, named as in the
    MCAP recordings."""
    return f"heli_hil.{stream}"


@cache
def _defs() -> dict[str, Any]:
    return json.loads(SCHEMA_PATH.read_text())["$defs"]


def stream_schema(stream: str, internals: Iterable[str] = ()) -> dict[str, Any]:
    """The JSON Schema of one stream, self-contained: what MCAP recordings and the
    Foxglove bridge attach to the stream's channel (the one source of both). For the
    state stream, `internals` names the flying controller's internals (the keys of a
    state sample's `internals`), each a number."""
    schema = copy.deepcopy(_defs()[stream])
    if stream == "state":
        schema["properties"]["internals"]["properties"] = {n: {"type": "number"} for n in internals}
    return schema


def stream_schema_bytes(stream: str, internals: Iterable[str] = ()) -> bytes:
    """stream_schema as a channel's schema data."""
    return json.dumps(stream_schema(stream, internals)).encode()


def sample_internals(stream: str, payload: bytes) -> list[str]:
    """The internals' names of a state sample (empty for another stream, or a sample
    that is not a JSON object with them)."""
    if stream != "state":
        return []
    try:
        internals = json.loads(payload).get("internals", {})
    except (ValueError, AttributeError):
        return []
    return list(internals) if isinstance(internals, dict) else []


def encoding(stream: str) -> zenoh.Encoding:
    """application/json with the schema name, on every sample of `stream`."""
    return zenoh.Encoding.APPLICATION_JSON.with_schema(schema_name(stream))


class Telemetry:
    """Publishes the service's streams under heli/<rig>/..."""

    def __init__(self, cfg: TelemetryConfig, rig: str, lab: LabClient | None = None, *,
                 ros2_namespace: str | None = None,
                 pitch_stops: tuple[float, float] | None = None):  # fmt: skip
        """`lab`: a client of the lab's router (docs/lab.md). `ros2_namespace`
        (Config.ros2_namespace) and the rig's `pitch_stops` (rad, the model's joint
        limits) for the ROS 2 topics when cfg.ros2 enables them."""
        self._session = open_session(cfg, lab)
        self._rig = rig

        def publisher(stream: str, **extra: Any) -> zenoh.Publisher:
            return self._session.declare_publisher(
                key(rig, stream), encoding=encoding(stream),
                congestion_control=zenoh.CongestionControl.DROP, **extra,
            )  # fmt: skip

        self._pub = {
            "state": publisher("state", priority=zenoh.Priority.REAL_TIME, express=True),
            "status": publisher("status"),
            "timing": publisher("timing"),
        }
        self._seq = dict.fromkeys(STREAMS, 0)
        self._token = self._session.liveliness().declare_token(key(rig, "alive"))
        # whether the state stream has a subscriber, kept by Zenoh's matching listener
        # (the callback only sets a flag): the loop builds no sample nobody takes
        self._state_matched = False
        state = self._pub["state"]
        self._matching = state.declare_matching_listener(self._on_matching)
        self._state_matched = state.matching_status.matching
        self._ros2: Ros2Node | None = None
        if cfg.ros2.enabled:  # the same session: what the telemetry connects to, ROS sees
            if pitch_stops is None:
                raise TelemetryError("ROS 2 telemetry needs the rig's pitch stops (its model)")
            from heli_hil.ros2.node import Ros2Node  # rosbags' typestore only when asked

            self._ros2 = Ros2Node(
                self._session, cfg.ros2.domain_id, ros2_namespace or "/" + rig, rig, pitch_stops
            )

    @property
    def session(self) -> zenoh.Session:
        """The session, for what the service takes in (heli_hil.lab: E-stop, dead-man)."""
        return self._session

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        self._state_matched = status.matching

    def wants(self, stream: str) -> bool:
        """Whether a sample on `stream` would reach anyone now (status and timing are
        always sent: they are rare, and a late subscriber's first look at the run)."""
        if stream != "state":
            return True
        return self._state_matched or (self._ros2 is not None and self._ros2.wants_state())

    def wait_for_subscriber(self, timeout: float) -> bool:
        """Wait until the state stream has a subscriber (routes set up), or with ROS 2 on a
        ROS topic of the state does, up to `timeout`."""
        deadline = time.monotonic() + timeout
        ros2 = self._ros2
        while not self._pub["state"].matching_status.matching:
            if ros2 is not None and ros2.wants_state():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        # the listener's callback may come later than the status seen here: the samples
        # of the first cycles are for this subscriber too
        self._state_matched = True
        return True

    def publish(self, stream: str, payload: dict[str, Any], *, reliable: bool = False) -> None:
        """Put one sample on `stream`, numbered. `reliable` waits for room in a full
        queue instead of dropping (CongestionControl.BLOCK, bounded by Zenoh's
        wait_before_close): only for samples outside the loop that must arrive, the
        first status and the last. With ROS 2 on, its topics made from the payload go out
        too (heli_hil.ros2.node)."""
        if stream != "state" or self._state_matched or self._ros2 is None:
            self._seq[stream] += 1
            body = json.dumps({"v": SCHEMA_VERSION, "seq": self._seq[stream], **payload},
                              separators=(",", ":"))  # fmt: skip
            if reliable:
                self._session.put(
                    key(self._rig, stream), body, encoding=encoding(stream),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )  # fmt: skip
            else:
                self._pub[stream].put(body)
        if self._ros2 is not None:  # after the JSON: its subscribers are not kept waiting
            self._ros2.put(stream, payload, reliable=reliable)

    def close(self) -> None:
        if self._ros2 is not None:
            self._ros2.close()
        self._matching.undeclare()
        self._token.undeclare()
        for p in self._pub.values():
            p.undeclare()
        self._session.close()


class NoTelemetry:
    """The same interface when telemetry is off."""

    def wait_for_subscriber(self, timeout: float) -> bool:
        return False

    def wants(self, stream: str) -> bool:
        return False

    def publish(self, stream: str, payload: dict[str, Any], *, reliable: bool = False) -> None:
        return None

    def close(self) -> None:
        return None
