"""rmw_zenoh's wire conventions (ros2/rmw_zenoh docs/design.md, *Topic and Service name
mapping to Zenoh key expressions*, *Graph Cache*, *Publishers*; liveliness_utils.cpp and
qos.cpp for the QoS string and the GID): the data key expressions, the liveliness tokens of
a node and of its publishers, the publisher GID and the 33-byte attachment of every sample.
Pure functions of names and numbers, rebuilt in tests from design.md's own examples."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

import xxhash

ADMIN_SPACE = "@ros2_lv"  # the liveliness tokens' hermetic prefix
GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB16s")  # seq, source time (ns since the epoch), GID size, GID
ATTACHMENT_SIZE = _ATTACHMENT.size  # 33


class Reliability(IntEnum):  # rmw_qos_reliability_policy_e
    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(IntEnum):  # rmw_qos_durability_policy_e
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class History(IntEnum):  # rmw_qos_history_policy_e
    KEEP_LAST = 1
    KEEP_ALL = 2


@dataclass(frozen=True)
class Qos:
    """The QoS a publisher offers; rmw_zenoh's defaults (qos.cpp) are RELIABLE, VOLATILE,
    KEEP_LAST 42, infinite deadline, lifespan and lease, AUTOMATIC liveliness. Only the
    policies this module's publishers set are here: the rest stay at the defaults."""

    depth: int
    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST

    def keyexpr(self) -> str:
        """qos_to_keyexpr: `rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:liv,lease_s,lease_ns`,
        each field empty where it equals the default."""

        def field(value: int, default: int) -> str:
            return "" if value == default else str(int(value))

        rel = field(self.reliability, Reliability.RELIABLE)
        dur = field(self.durability, Durability.VOLATILE)
        hist = field(self.history, History.KEEP_LAST)
        return f"{rel}:{dur}:{hist},{field(self.depth, 42)}:,:,:,,"


def mangle(name: str) -> str:
    """A name in a token: every `/` becomes `%` (the empty namespace `/` is `%`)."""
    return name.replace("/", "%")


def fully_qualified(namespace: str, topic: str) -> str:
    """A topic's fully qualified name: absolute as given, else under the namespace."""
    if topic.startswith("/"):
        return topic
    return f"{namespace.rstrip('/')}/{topic}"


def dds_type_name(msgtype: str) -> str:
    """`std_msgs/msg/String` as DDS names it in CDR: `std_msgs::msg::dds_::String_`."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def topic_keyexpr(domain_id: int, fq_name: str, msgtype: str, type_hash: str) -> str:
    """`<domain_id>/<fully_qualified_name>/<type_name>/<type_hash>`, the name without its
    leading and trailing `/`."""
    return f"{domain_id}/{fq_name.strip('/')}/{dds_type_name(msgtype)}/{type_hash}"


@dataclass(frozen=True)
class Node:
    """A ROS 2 node as rmw_zenoh announces it: `zid` the Zenoh session's id (hex), `nid`
    the node's id within the session."""

    domain_id: int
    zid: str
    nid: int
    namespace: str  # "/" for none
    name: str
    enclave: str = "/"

    def token(self) -> str:
        """@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<name>."""
        return "/".join(
            (ADMIN_SPACE, str(self.domain_id), self.zid, str(self.nid), str(self.nid), "NN",
             mangle(self.enclave), mangle(self.namespace), mangle(self.name))
        )  # fmt: skip

    def publisher_token(
        self, eid: int, fq_name: str, msgtype: str, type_hash: str, qos: Qos
    ) -> str:
        """The token of the node's publisher `eid`: the node's parts with MP, then the
        mangled topic name, the DDS type name, the type hash and the QoS string."""
        return "/".join(
            (ADMIN_SPACE, str(self.domain_id), self.zid, str(self.nid), str(eid), "MP",
             mangle(self.enclave), mangle(self.namespace), mangle(self.name),
             mangle(fq_name), dds_type_name(msgtype), type_hash, qos.keyexpr())
        )  # fmt: skip


def gid(token: str) -> bytes:
    """An entity's GID: XXH3-128 of its liveliness token, the low 64 bits then the high 64,
    each in the host's byte order (little-endian on every tier-1 platform)."""
    digest = xxhash.xxh3_128_intdigest(token.encode())
    return struct.pack("<QQ", digest & (2**64 - 1), digest >> 64)


def attachment(seq: int, source_time_ns: int, gid_bytes: bytes) -> bytes:
    """The attachment on every sample: int64 LE sequence number (from 1), int64 LE source
    time (ns since the UNIX epoch), one byte of GID length (16), the GID."""
    return _ATTACHMENT.pack(seq, source_time_ns, GID_SIZE, gid_bytes)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(seq, source time ns, GID) of an attachment; ValueError if it is not 33 bytes with
    a 16-byte GID."""
    if len(data) != ATTACHMENT_SIZE:
        raise ValueError(f"attachment of {len(data)} bytes, expected {ATTACHMENT_SIZE}")
    seq, t_ns, n, g = _ATTACHMENT.unpack(data)
    if n != GID_SIZE:
        raise ValueError(f"attachment GID length {n}, expected {GID_SIZE}")
    return seq, t_ns, g
