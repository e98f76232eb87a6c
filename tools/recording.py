"""Telemetry recordings: MCAP files with one JSON-schema channel per stream, written as
samples arrive (nothing is dropped between Zenoh and the file), read back as the time
series the experiment report, the figures and the MFDDC data loader take."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer

from heli_hil.errors import HeliError
from heli_hil.telemetry import (
    ALL_RIGS,
    STREAMS,
    key,
    rig_of,
    sample_internals,
    schema_name,
    stream_schema_bytes,
)


class RecordingError(HeliError, ValueError):
    """A recording that cannot be read, with what is wrong."""


class Recorder:
    """Writes telemetry payloads to MCAP, one channel per topic `heli/<rig>/<stream>`
    (several rigs in one file are told apart by their topics), and counts what is
    missing per stream, rig by rig. `rig` "*" records whichever rigs come. With `ros2`
    (a Ros2Bag's maker, heli_hil.ros2.bag), the file holds the ROS 2 topics the service
    publishes with telemetry.ros2 on instead, in ROS 2's MCAP profile (one rig)."""

    def __init__(self, path: Path, rig: str, ros2: Callable[[Writer], Any] | None = None):
        """Creates `path`, which must not exist (FileExistsError): a recording is never
        written over."""
        self._fh: BinaryIO = path.open("xb")
        self._w = Writer(self._fh)
        self._w.start(profile="" if ros2 is None else "ros2", library="heli_hil")
        self._ch: dict[str, int] = {}
        self.ros2 = None if ros2 is None else ros2(self._w)
        if rig != ALL_RIGS and ros2 is None:  # one rig's status and timing channels exist
            for stream in STREAMS:  # even if empty; the state channel's schema needs the
                if stream != "state":  # first sample's internals: it is registered with it
                    self._channel(key(rig, stream), stream, b"")
        self.count = dict.fromkeys(STREAMS, 0)
        self.missing = dict.fromkeys(STREAMS, 0)
        self.invalid = 0
        self._last: dict[str, int] = {}

    def _channel(self, topic: str, stream: str, payload: bytes) -> int:
        """The topic's channel, registered with the schema both the recordings and the
        live bridge use (heli_hil.telemetry.stream_schema)."""
        if topic not in self._ch:
            sid = self._w.register_schema(
                name=schema_name(stream), encoding="jsonschema",
                data=stream_schema_bytes(stream, sample_internals(stream, payload)),
            )  # fmt: skip
            self._ch[topic] = self._w.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        return self._ch[topic]

    @property
    def rigs(self) -> list[str]:
        """The rigs recorded (that sent at least one sample)."""
        return sorted({rig_of(t) for t in self._last})

    def add(self, topic: str, payload: bytes, t_ns: int) -> dict[str, Any] | None:
        """One sample of `topic` (heli/<rig>/<stream>), received at `t_ns`; returns it
        decoded (None when it is not a numbered JSON object: counted, not written)."""
        stream = topic.rsplit("/", 1)[-1]
        try:
            d = json.loads(payload)
            seq = int(d["seq"])
        except (ValueError, KeyError, TypeError):
            self.invalid += 1
            return None
        last = self._last.get(topic)
        if last is not None and seq > last + 1:
            self.missing[stream] += seq - last - 1
        self._last[topic] = seq
        self.count[stream] += 1
        if self.ros2 is not None:
            self.ros2.add(stream, d, t_ns)
            return d
        channel = self._channel(topic, stream, payload)
        self._w.add_message(channel, log_time=t_ns, data=payload, publish_time=t_ns, sequence=seq)
        return d

    def close(self) -> None:
        self._w.finish()
        self._fh.close()


def read_stream(path: Path, stream: str, rig: str | None = None) -> list[dict[str, Any]]:
    """Every payload of one stream in a recording, in order: of `rig`, or of the one rig
    the recording holds (RecordingError when it holds several and none was named, when
    it holds no rig `rig`, or when it is a ROS 2 recording, whose topics are not these)."""
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            if reader.get_header().profile == "ros2":
                raise RecordingError(
                    f"{path} is a ROS 2 recording (record --profile ros2), not heli_hil's "
                    "JSON streams: plot and the trainer take a recording made without "
                    "--profile; open this one in Foxglove or with ros2 bag (docs/ros2.md)"
                )
            out, rigs, held = [], set(), set()
            for _, channel, message in reader.iter_messages():
                r = rig_of(channel.topic)
                held.add(r)
                if channel.topic.endswith(f"/{stream}") and (rig is None or r == rig):
                    rigs.add(r)
                    out.append(json.loads(message.data))
    except RecordingError:
        raise
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc.strerror})") from None
    except Exception as exc:  # mcap raises several types on a damaged file
        raise RecordingError(f"{path}: not a readable MCAP recording ({exc})") from None
    if rig is not None and held and rig not in held:
        raise RecordingError(f"no rig '{rig}' in {path}; it holds {', '.join(sorted(held))}")
    if len(rigs) > 1:
        raise RecordingError(f"{path} holds rigs {', '.join(sorted(rigs))}: name one (--rig)")
    return out


def state_columns(path: Path, rig: str | None = None) -> dict[str, np.ndarray]:
    """The state stream (of `rig`, see read_stream) as columns (SI units, rad), internals
    included."""
    rows = read_stream(path, "state", rig)
    if len(rows) < 2:
        raise RecordingError(f"{path}: {len(rows)} state samples, need at least 2")
    cols: dict[str, np.ndarray] = {
        "t": np.array([r["t"] for r in rows]),
        "k": np.array([r["k"] for r in rows], dtype=float),
        "theta": np.array([r["y"][0] for r in rows]),
        "psi": np.array([r["y"][1] for r in rows]),
        "theta_ref": np.array([r["y_ref"][0] for r in rows]),
        "psi_ref": np.array([r["y_ref"][1] for r in rows]),
        "u_cmd_theta": np.array([r["u_cmd"][0] for r in rows]),
        "u_cmd_psi": np.array([r["u_cmd"][1] for r in rows]),
        "u_theta": np.array([r["u"][0] for r in rows]),
        "u_psi": np.array([r["u"][1] for r in rows]),
    }
    keys = set(rows[0]["internals"])
    for k in sorted(keys):
        if all(k in r["internals"] for r in rows):
            cols[k] = np.array([r["internals"][k] for r in rows])
    return cols
