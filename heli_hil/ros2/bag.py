"""Recordings in ROS 2's MCAP profile (rosbag2's layout): one channel per topic, named as
the live topics are, each with its type's `ros2msg` schema (the message definition
rosbags' typestore generates, dependencies included), CDR messages, and the channel
metadata rosbag2 writes (`offered_qos_profiles`, `topic_type_hash`), so that
`ros2 bag info/play`, rosbags and Foxglove open it as ROS data (docs/ros2.md)."""

from __future__ import annotations

from typing import Any

import yaml
from mcap.writer import Writer

from heli_hil.ros2 import messages, model, wire
from heli_hil.ros2.messages import TOPICS, TYPESTORE

_INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE


def qos_profiles(qos: wire.Qos) -> str:
    """The offered QoS as rosbag2 (format 9) writes it in a channel's metadata."""
    return yaml.safe_dump([{
        "history": qos.history.name.lower(), "depth": qos.depth,
        "reliability": qos.reliability.name.lower(), "durability": qos.durability.name.lower(),
        "deadline": _INFINITE, "lifespan": _INFINITE, "liveliness": "automatic",
        "liveliness_lease_duration": _INFINITE, "avoid_ros_namespace_conventions": False,
    }], sort_keys=False)  # fmt: skip


class Ros2Bag:
    """Writes a run's telemetry payloads (heli_hil.telemetry's dicts) into `writer` as the
    ROS 2 topics the live service publishes under `namespace`."""

    def __init__(self, writer: Writer, rig: str, namespace: str,
                 pitch_stops: tuple[float, float]):  # fmt: skip
        self._w = writer
        self._ns = namespace
        self._msgs = messages.Messages(rig)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._urdf = model.urdf(pitch_stops)
        self._seq: dict[str, int] = {}
        self.topics = {name: wire.fully_qualified(namespace, t.name) for name, t in TOPICS.items()}

    def _channel(self, name: str) -> int:
        if name not in self._channels:
            topic = TOPICS[name]
            if topic.msgtype not in self._schemas:
                msgdef, _ = TYPESTORE.generate_msgdef(topic.msgtype, ros_version=2)
                self._schemas[topic.msgtype] = self._w.register_schema(
                    name=topic.msgtype, encoding="ros2msg", data=msgdef.encode()
                )
            self._channels[name] = self._w.register_channel(
                topic=self.topics[name], message_encoding="cdr",
                schema_id=self._schemas[topic.msgtype],
                metadata={"offered_qos_profiles": qos_profiles(topic.qos),
                          "topic_type_hash": messages.type_hash(topic.msgtype)},
            )  # fmt: skip
        return self._channels[name]

    def _write(self, name: str, data: bytes, t_ns: int) -> None:
        seq = self._seq[name] = self._seq.get(name, 0) + 1
        self._w.add_message(self._channel(name), log_time=t_ns, data=data, publish_time=t_ns,
                            sequence=seq)  # fmt: skip

    def add(self, stream: str, payload: dict[str, Any], t_ns: int) -> None:
        """One payload of `stream` received at `t_ns` (ns since the epoch): the model and
        the static transforms with the first, then the topics the service publishes."""
        if not self._seq:
            self._write("robot_description", messages.robot_description(self._urdf), t_ns)
            self._write("tf_static", messages.tf_static(t_ns), t_ns)
        if stream == "state":
            for name, data in self._msgs.state(payload, t_ns).items():
                self._write(name, data, t_ns)
        else:
            self._write("diagnostics", self._msgs.diagnostics(stream, payload, t_ns), t_ns)

    @property
    def counts(self) -> dict[str, int]:
        return {self.topics[n]: c for n, c in self._seq.items()}
