"""The telemetry's samples as ROS 2 messages, serialized to CDR (with its 4-byte
encapsulation header) by rosbags' typestore: JointState of the measured and of the
desired angles, TFMessage of the joints, DiagnosticArray of the status and the timing,
String of the URDF. One builder for the live topics and the recordings, so both carry
the same messages."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from heli_hil.filters import DerivativeFilter
from heli_hil.ros2 import model
from heli_hil.ros2.wire import Durability, Qos

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)  # the types' definitions are Kilted's too
# the measured velocity: eq. (6)'s differentiator at the shipped derivative_filter
VELOCITY_OMEGA, VELOCITY_ZETA = 20 * math.pi, 0.85
_T = TYPESTORE.types


@dataclass(frozen=True)
class Topic:
    """A published topic: its name (relative ones are under the node's namespace), its
    ROS type and the QoS it offers."""

    name: str
    msgtype: str
    qos: Qos


JOINT_STATE = "sensor_msgs/msg/JointState"
TOPICS: dict[str, Topic] = {
    "joint_states": Topic("joint_states", JOINT_STATE, Qos(10)),
    "reference": Topic("joint_states_reference", JOINT_STATE, Qos(10)),
    "tf": Topic("/tf", "tf2_msgs/msg/TFMessage", Qos(100)),
    "diagnostics": Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", Qos(10)),
    "tf_static": Topic("/tf_static", "tf2_msgs/msg/TFMessage",
                       Qos(1, durability=Durability.TRANSIENT_LOCAL)),
    "robot_description": Topic("robot_description", "std_msgs/msg/String",
                               Qos(1, durability=Durability.TRANSIENT_LOCAL)),
}  # fmt: skip
STATE_TOPICS = ("joint_states", "reference", "tf")  # from each state sample
OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


def type_hash(msgtype: str) -> str:
    """The type's RIHS01 hash (REP-2016), as rosidl generates it."""
    return TYPESTORE.hash_rihs01(msgtype)


def serialize(msg: Any, msgtype: str) -> bytes:
    """CDR (little-endian, XCDR1) with its encapsulation header `00 01 00 00`."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


def _time(ns: int) -> Any:
    return _T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(ns: int, frame_id: str = "") -> Any:
    return _T["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame_id)


def _transform(ns: int, parent: str, child: str, xyz: tuple[float, float, float],
               q: model.Quaternion) -> Any:  # fmt: skip
    return _T["geometry_msgs/msg/TransformStamped"](
        header=_header(ns, parent), child_frame_id=child,
        transform=_T["geometry_msgs/msg/Transform"](
            translation=_T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=_T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )  # fmt: skip


def _joint_state(n_velocity: int) -> Any:
    """A JointState of the two joints, its numbers to be filled in (`_fill`)."""
    return _T[JOINT_STATE](
        header=_header(0), name=list(model.JOINTS), position=np.zeros(2),
        velocity=np.zeros(n_velocity), effort=np.zeros(2),
    )  # fmt: skip


def _stamp(header: Any, ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(ns, 1_000_000_000)


def robot_description(urdf: str) -> bytes:
    return serialize(_T["std_msgs/msg/String"](data=urdf), "std_msgs/msg/String")


def tf_static(stamp_ns: int) -> bytes:
    """The propellers' fixed transforms."""
    tfs = [_transform(stamp_ns, p.parent, p.child, p.xyz, p.rotation) for p in model.PROPELLERS]
    return serialize(_T["tf2_msgs/msg/TFMessage"](transforms=tfs), "tf2_msgs/msg/TFMessage")


def _kv(key: str, value: Any) -> Any:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = f"{value:.6g}"
    else:
        text = str(value)
    return _T["diagnostic_msgs/msg/KeyValue"](key=key, value=text)


def _flat(prefix: str, values: dict[str, Any]) -> list[Any]:
    out = []
    for k, v in values.items():
        if isinstance(v, list | tuple):
            out.extend(_kv(f"{prefix}{k}[{i}]", x) for i, x in enumerate(v))
        else:
            out.append(_kv(f"{prefix}{k}", v))
    return out


class Messages:
    """Builds the ROS 2 messages of one run from its telemetry payloads (the dicts of
    heli_hil.telemetry, docs/telemetry.md). `header.stamp` of a state sample is the wall
    time of the run's t = 0 (the first sample's arrival less its t) plus the sample's t, so
    the stamps keep the loop's grid; the measured velocity is eq. (6)'s filtered derivative
    of the samples (restarted after a lost sample)."""

    def __init__(self, rig: str):
        self.rig = rig
        self._t0_ns: int | None = None
        self._k_last: int | None = None
        self._vel: list[DerivativeFilter] = []
        # the state's messages, built once and refilled for each sample (their building
        # cost as much as their serializing: 52 against 30 us a sample here)
        self._js, self._ref = _joint_state(2), _joint_state(0)
        self._tf = _T["tf2_msgs/msg/TFMessage"](
            transforms=[_transform(0, *m) for m in model.moving(0.0, 0.0)]
        )

    def stamp(self, t: float, wall_ns: int) -> int:
        if self._t0_ns is None:
            self._t0_ns = wall_ns - round(t * 1e9)
        return self._t0_ns + round(t * 1e9)

    def _velocity(self, k: int, t: float, y: tuple[float, float]) -> list[float]:
        if not self._vel and k != 0:  # the loop's t is k * period
            self._vel = [DerivativeFilter(VELOCITY_OMEGA, VELOCITY_ZETA, t / k) for _ in y]
        if self._k_last is None or k != self._k_last + 1:
            for f in self._vel:
                f.reset()  # starts at rest on the next sample
        self._k_last = k
        if not self._vel:
            return [0.0 for _ in y]
        return [f.update(v)[0] for f, v in zip(self._vel, y, strict=True)]

    def state(self, s: dict[str, Any], wall_ns: int) -> dict[str, bytes]:
        """joint_states (rad, rad/s, the applied motor volts as effort), the reference
        (its angles, no velocity, the controller's commanded volts as effort) and /tf
        from one state sample."""
        ns = self.stamp(s["t"], wall_ns)
        y = s["y"]
        js, ref = self._js, self._ref
        for msg in (js, ref):
            _stamp(msg.header, ns)
        js.position[:], js.velocity[:], js.effort[:] = y, self._velocity(s["k"], s["t"], y), s["u"]
        ref.position[:], ref.effort[:] = s["y_ref"], s["u_cmd"]
        for tf, (_, _, _, q) in zip(self._tf.transforms, model.moving(y[0], y[1]), strict=True):
            _stamp(tf.header, ns)
            rot = tf.transform.rotation
            rot.x, rot.y, rot.z, rot.w = q
        return {
            "joint_states": serialize(js, JOINT_STATE),
            "reference": serialize(ref, JOINT_STATE),
            "tf": serialize(self._tf, "tf2_msgs/msg/TFMessage"),
        }

    def diagnostics(self, stream: str, s: dict[str, Any], wall_ns: int) -> bytes:
        """A DiagnosticArray of the status (the service's state, the device, the health
        check that tripped and its figures, the fault) or of the timing figures."""
        status = _T["diagnostic_msgs/msg/DiagnosticStatus"]
        if stream == "status":
            bad = s["state"] == "FAULT" or s.get("rig_still_driven", False)
            values = [_kv("state", s["state"]), _kv("fault", s.get("fault", "")),
                      _kv("controller", s.get("controller", "")),
                      _kv("rig_still_driven", s.get("rig_still_driven", False)),
                      *_flat("device.", s.get("device", {}))]  # fmt: skip
            det = s.get("detection")
            if det:
                values.append(_kv("detection.check", det["check"]))
                values.extend(_kv(f"detection.{f['name']}", f["value"]) for f in det["figures"])
            message = s["state"] + (f": {s['fault']}" if s.get("fault") else "")
            entry = status(level=ERROR if bad else OK, name=f"heli_hil/{self.rig}: service",
                           message=message, hardware_id=self.rig, values=values)  # fmt: skip
        else:
            late = s.get("overruns", 0) or s.get("missed_cycles", 0)
            entry = status(
                level=WARN if late else OK, name=f"heli_hil/{self.rig}: timing",
                message=f"{s.get('cycles', 0)} cycles, {s.get('overruns', 0)} overruns",
                hardware_id=self.rig, values=_flat("", s),
            )  # fmt: skip
        msg = _T["diagnostic_msgs/msg/DiagnosticArray"](header=_header(wall_ns), status=[entry])
        return serialize(msg, "diagnostic_msgs/msg/DiagnosticArray")
