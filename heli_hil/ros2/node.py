"""The service as a ROS 2 node on rmw_zenoh's conventions (docs/ros2.md), on the
telemetry's own Zenoh session: a node token, a publisher and its token per topic, the
attachment on every sample, CDR payloads.

The messages are built and put in the loop's telemetry stage, after the command is written
(heli_hil.loop), and only for the topics a ROS subscriber takes (Zenoh's matching listeners
keep the flags): three messages a state sample, 30-40 us here with rosbags' serializer,
in the cycle's slack, not between the read and the write. A publisher thread was measured
and refused: under load the OS preempts it while it holds the GIL, and the SCHED_FIFO
loop then waits for the GIL (wake-up lateness p99 5-14 ms against 4 us without it,
docs/benchmarks-log.md). robot_description and /tf_static are TRANSIENT_LOCAL, which
rmw_zenoh maps onto a Zenoh advanced publisher with a cache of `depth` samples, publisher
detection and, when RELIABLE, sample-miss detection by a sporadic heartbeat every 500 ms
(rmw_publisher_data.cpp): the same here, so that a late subscriber (RViz,
robot_state_publisher) gets the model."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import zenoh
import zenoh.ext

from heli_hil.ros2 import messages, model, wire
from heli_hil.ros2.messages import STATE_TOPICS, TOPICS
from heli_hil.ros2.wire import Durability, Reliability

NODE_NAME = "heli_hil"
HEARTBEAT_S = 0.5  # rmw_zenoh's SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD


@dataclass
class _Publisher:
    """One topic's publisher, its token's GID and its sequence numbers."""

    pub: Any  # zenoh.Publisher or zenoh.ext.AdvancedPublisher
    token: zenoh.LivelinessToken
    gid: bytes
    seq: int = 0
    matched: bool = False

    def put(self, payload: bytes, session: zenoh.Session | None = None) -> None:
        """Put one sample, numbered; through `session` with CongestionControl.BLOCK (the
        first status and the last, as the JSON stream's: heli_hil.telemetry)."""
        self.seq += 1
        att = wire.attachment(self.seq, time.time_ns(), self.gid)
        if session is None:
            self.pub.put(payload, attachment=att)
        else:
            session.put(self.pub.key_expr, payload, attachment=att,
                        congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip


class Ros2Node:
    """Publishes the telemetry under `namespace` on `domain_id` as rmw_zenoh does."""

    def __init__(self, session: zenoh.Session, domain_id: int, namespace: str, rig: str,
                 pitch_stops: tuple[float, float]):  # fmt: skip
        self._session = session
        self.node = wire.Node(domain_id, str(session.zid()), 0, namespace, NODE_NAME)
        self._node_token = session.liveliness().declare_token(self.node.token())
        self._msgs = messages.Messages(rig)
        self._pubs: dict[str, _Publisher] = {}
        self._listeners: list[Any] = []
        for eid, (name, topic) in enumerate(TOPICS.items(), start=1):
            self._pubs[name] = self._declare(session, eid, topic)
        now = time.time_ns()
        self._pubs["robot_description"].put(messages.robot_description(model.urdf(pitch_stops)))
        self._pubs["tf_static"].put(messages.tf_static(now))

    def _declare(self, session: zenoh.Session, eid: int, topic: messages.Topic) -> _Publisher:
        """The topic's publisher (`eid` its entity id in the node) and its token."""
        fq = wire.fully_qualified(self.node.namespace, topic.name)
        h = messages.type_hash(topic.msgtype)
        key = wire.topic_keyexpr(self.node.domain_id, fq, topic.msgtype, h)
        token_key = self.node.publisher_token(eid, fq, topic.msgtype, h, topic.qos)
        qos = topic.qos
        opts: dict[str, Any] = {
            "congestion_control": zenoh.CongestionControl.DROP,  # RELIABLE + KEEP_LAST
            "reliability": zenoh.Reliability.RELIABLE
            if qos.reliability == Reliability.RELIABLE
            else zenoh.Reliability.BEST_EFFORT,
        }
        if qos.durability == Durability.TRANSIENT_LOCAL:
            pub = zenoh.ext.declare_advanced_publisher(
                session, key, **opts, cache=zenoh.ext.CacheConfig(qos.depth),
                publisher_detection=True,
                sample_miss_detection=zenoh.ext.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=HEARTBEAT_S
                ) if qos.reliability == Reliability.RELIABLE else None,
            )  # fmt: skip
            entry = _Publisher(pub, session.liveliness().declare_token(token_key),
                               wire.gid(token_key), matched=True)  # fmt: skip
        else:
            pub = session.declare_publisher(key, **opts)
            entry = _Publisher(pub, session.liveliness().declare_token(token_key),
                               wire.gid(token_key))  # fmt: skip

            def on_matching(status: zenoh.MatchingStatus, e: _Publisher = entry) -> None:
                e.matched = status.matching

            self._listeners.append(pub.declare_matching_listener(on_matching))
            entry.matched = pub.matching_status.matching
        return entry

    def wants_state(self) -> bool:
        """Whether a ROS subscriber takes any topic made from a state sample."""
        p = self._pubs
        return p["joint_states"].matched or p["reference"].matched or p["tf"].matched

    def put(self, stream: str, payload: dict[str, Any], *, reliable: bool = False) -> None:
        """Publish the ROS topics made from one telemetry payload that anyone takes;
        `reliable` (a status outside the loop) waits for room rather than dropping."""
        wall_ns = time.time_ns()
        if stream == "state":
            pubs = [self._pubs[t] for t in STATE_TOPICS]
            if any(p.matched for p in pubs):
                built = self._msgs.state(payload, wall_ns)
                for name, p in zip(STATE_TOPICS, pubs, strict=True):
                    if p.matched:
                        p.put(built[name])
        elif self._pubs["diagnostics"].matched:
            self._pubs["diagnostics"].put(
                self._msgs.diagnostics(stream, payload, wall_ns),
                self._session if reliable else None,
            )

    def close(self) -> None:
        """Withdraw the publishers and the tokens."""
        for listener in self._listeners:
            listener.undeclare()
        for p in self._pubs.values():
            p.token.undeclare()
            p.pub.undeclare()
        self._node_token.undeclare()
