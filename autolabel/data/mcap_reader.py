"""Read LiDAR sweeps from MCAP recordings into Frames.

Point-cloud topics are recognised by schema name:
- ``sensor_msgs/msg/PointCloud2`` (ros2 profile, CDR; decoded by mcap-ros2-support),
- ``sensor_msgs/PointCloud2`` (ros1 profile, e.g. ROS 1 bags converted to MCAP; mcap-ros1-support),
- ``foxglove.PointCloud`` as JSON (``data`` base64) or protobuf (needs mcap-protobuf-support).

Frame timestamps are the MCAP *log time* (when the recorder received the message), in seconds
since the Unix epoch, not the header stamp inside the message: log time is one clock shared by
every topic of the file and is what the file is ordered and indexed by, while header stamps come
from each sensor's own clock, which real recorders do not keep in step (the Ouster recordings'
header stamps are about 55 days older than their log times). Header stamps are kept beside the
frames in ``McapSequenceRead.header_timestamps``.
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap.records import Channel, Message, Schema
from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from autolabel.data.pointcloud2 import (
    DecodedCloud,
    decode_foxglove_points,
    decode_points,
    foxglove_field_layouts,
    ros_field_layouts,
)
from autolabel.data.types import Frame, Sequence
from autolabel.errors import InputError

ROS_POINTCLOUD2_SCHEMAS: frozenset[str] = frozenset(
    {"sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2"}
)
FOXGLOVE_POINTCLOUD_SCHEMA = "foxglove.PointCloud"
POINTCLOUD_SCHEMAS: frozenset[str] = ROS_POINTCLOUD2_SCHEMAS | {FOXGLOVE_POINTCLOUD_SCHEMA}

# A foxglove.PointCloud, whatever its encoding: (data, [(name, offset, NumericType)], point_stride,
# pose [px, py, pz, qx, qy, qz, qw], timestamp in seconds).
FoxgloveParts = tuple[bytes, list[tuple[str, int, int | str]], int, list[float], float]


@dataclass(frozen=True)
class PointCloudTopic:
    """A point-cloud topic of an MCAP file and how many messages it holds."""

    topic: str
    schema_name: str
    message_encoding: str
    messages: int


@dataclass(frozen=True)
class McapSequenceRead:
    """The sweeps of one point-cloud topic, with what reading them dropped.

    frames: Frame i is message i in log-time order; points (N, C) float32 in the message's
    frame (x, y, z, then intensity or reflectivity when the cloud has one, as ``channels``).
    timestamps are log times in seconds; header_timestamps: (T,) float64 seconds, the stamps the
    messages carry (see the module docstring for why frames use log time).
    raw_points: points in all messages before dropping; dropped_nonfinite / dropped_zero: points
    removed for NaN/inf coordinates and for lying at exactly (0, 0, 0) (no return).
    topics: every point-cloud topic of the file; ``topic`` is the one read.
    """

    path: Path
    topic: str
    schema_name: str
    frames: tuple[Frame, ...]
    channels: tuple[str, ...]
    header_timestamps: np.ndarray
    raw_points: int
    dropped_nonfinite: int
    dropped_zero: int
    topics: tuple[PointCloudTopic, ...]

    @property
    def messages(self) -> int:
        """Number of point-cloud messages read (one frame each)."""
        return len(self.frames)

    def sequence(self, name: str | None = None) -> Sequence:
        """The frames as a Sequence, named after the file unless ``name`` is given."""
        return Sequence(name=name or self.path.stem, frames=self.frames)


class JsonDecoderFactory(DecoderFactory):
    """Decodes ``json`` message encoding (as Foxglove writes it) into plain dicts."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return json.loads


def list_pointcloud_topics(path: str | Path) -> list[PointCloudTopic]:
    """The point-cloud topics of an MCAP file, sorted by topic name (InputError if unreadable)."""
    with _open_reader(path) as reader:
        return _scan_topics(reader, Path(path))[0]


def read_mcap_frames(path: str | Path, topic: str | None = None) -> McapSequenceRead:
    """Read every sweep of ``topic`` (default: the point-cloud topic with most messages).

    Raises InputError naming the file for a missing or corrupt file, a file without point-cloud
    topics, an unknown ``topic``, or a cloud lacking x/y/z fields.
    """
    path = Path(path)
    with _open_reader(path) as reader:
        topics, present = _scan_topics(reader, path)
        chosen = _choose_topic(topics, present, topic, path)
        return _read_topic(reader, path, chosen, tuple(topics))


@contextmanager
def _open_reader(path: Path | str) -> Iterator[McapReader]:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such MCAP file")
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream)  # checks the magic bytes
            reader.get_header()
        except (McapError, struct.error, ValueError) as error:
            raise InputError(path, f"not a readable MCAP file: {error}") from error
        yield reader


def _scan_topics(reader: McapReader, path: Path) -> tuple[list[PointCloudTopic], list[str]]:
    """(point-cloud topics sorted by name, every topic as "name (schema)" for error messages)."""
    try:
        summary = reader.get_summary()
        if summary is not None and summary.statistics is not None:
            channels = summary.channels
            schemas = summary.schemas
            counts = dict(summary.statistics.channel_message_counts)
        else:
            # No summary section (an unfinished recording): count by scanning, without decoding.
            channels, schemas, counts = {}, {}, {}
            scan = _container_errors_named(reader.iter_messages(log_time_order=False), path)
            for schema, channel, _ in scan:
                channels[channel.id] = channel
                if schema is not None:
                    schemas[schema.id] = schema
                counts[channel.id] = counts.get(channel.id, 0) + 1
    except (McapError, struct.error, ValueError, OSError, EOFError, MemoryError) as error:
        # OSError: a damaged footer's offsets make the reader seek before the file's start;
        # MemoryError: a damaged record length asks the MCAP library for a read of exabytes.
        raise InputError(path, f"cannot read the MCAP summary: {error}") from error
    found: dict[str, PointCloudTopic] = {}
    present: set[str] = set()
    for channel_id, channel in channels.items():
        schema = schemas.get(channel.schema_id)
        present.add(f"{channel.topic} ({schema.name if schema is not None else 'no schema'})")
        if schema is None or schema.name not in POINTCLOUD_SCHEMAS:
            continue
        previous = found.get(channel.topic)
        messages = counts.get(channel_id, 0) + (previous.messages if previous else 0)
        found[channel.topic] = PointCloudTopic(channel.topic, schema.name, channel.message_encoding, messages)
    return [found[name] for name in sorted(found)], sorted(present)


def _choose_topic(
    topics: list[PointCloudTopic], present: list[str], topic: str | None, path: Path
) -> PointCloudTopic:
    if not topics:
        raise InputError(
            path,
            f"no point-cloud topic (schemas {', '.join(sorted(POINTCLOUD_SCHEMAS))}); "
            f"topics present: {', '.join(present) or 'none'}",
        )
    if topic is None:
        # Most messages wins (the main LiDAR usually publishes most); max() keeps the first
        # (alphabetical) topic among ties. The choice is recorded in McapSequenceRead.topic.
        chosen = max(topics, key=lambda t: t.messages)
    else:
        matches = [t for t in topics if t.topic == topic]
        if not matches:
            names = ", ".join(t.topic for t in topics)
            raise InputError(path, f"topic {topic!r} is not a point-cloud topic of this file ({names} are)")
        chosen = matches[0]
    if chosen.messages == 0:
        raise InputError(path, f"point-cloud topic {chosen.topic} has no messages")
    return chosen


def _read_topic(
    reader: McapReader, path: Path, chosen: PointCloudTopic, topics: tuple[PointCloudTopic, ...]
) -> McapSequenceRead:
    factories = _decoder_factories(chosen, path)
    decoders: dict[int, Callable[[bytes], Any]] = {}
    frames: list[Frame] = []
    header_stamps: list[float] = []
    channels: tuple[str, ...] | None = None
    raw = nonfinite = zero = 0
    messages = reader.iter_messages(topics=[chosen.topic], log_time_order=True)
    for index, (schema, channel, message) in enumerate(_container_errors_named(messages, path)):
        where = f"{chosen.topic} message {index}"
        decoded = _decode_message(factories, decoders, schema, channel, message, path, where)
        try:
            cloud, header_stamp = _cloud_from_message(chosen.schema_name, channel.message_encoding, decoded)
        except InputError as error:
            raise InputError(path, f"{where}: {error.reason}") from error
        except (AttributeError, TypeError) as error:
            # The file's own schema (a damaged ROS 1 msgdef) decoded into a message that lacks
            # PointCloud2's fields, or holds them with other types.
            raise InputError(path, f"{where}: not a {chosen.schema_name} message: {error}") from error
        if channels is not None and cloud.channels != channels:
            raise InputError(path, f"{where}: channels {cloud.channels} differ from earlier {channels}")
        channels = cloud.channels
        raw += cloud.raw_points
        nonfinite += cloud.dropped_nonfinite
        zero += cloud.dropped_zero
        frames.append(Frame(index=index, points=cloud.points, timestamp=message.log_time / 1e9))
        header_stamps.append(header_stamp)
    return McapSequenceRead(
        path=path,
        topic=chosen.topic,
        schema_name=chosen.schema_name,
        frames=tuple(frames),
        channels=channels or ("x", "y", "z"),
        header_timestamps=np.asarray(header_stamps, dtype=np.float64),
        raw_points=raw,
        dropped_nonfinite=nonfinite,
        dropped_zero=zero,
        topics=topics,
    )


def _decoder_factories(chosen: PointCloudTopic, path: Path) -> list[DecoderFactory]:
    factories: list[DecoderFactory] = [Ros1DecoderFactory(), Ros2DecoderFactory(), JsonDecoderFactory()]
    if chosen.message_encoding == "protobuf":
        try:
            # Imported here: only protobuf-encoded files need it, and it pulls in protobuf.
            from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
        except ImportError as error:
            reason = f"{chosen.topic} is protobuf-encoded: reading it needs the mcap-protobuf-support package"
            raise InputError(path, reason) from error
        factories.append(ProtobufDecoderFactory())
    return factories


def _decode_message(
    factories: list[DecoderFactory],
    decoders: dict[int, Callable[[bytes], Any]],
    schema: Schema | None,
    channel: Channel,
    message: Message,
    path: Path,
    where: str,
) -> Any:
    decoder = decoders.get(channel.id)
    try:
        if decoder is None:
            encoding = channel.message_encoding
            candidates = (factory.decoder_for(encoding, schema) for factory in factories)
            decoder = next((d for d in candidates if d is not None), None)
            if decoder is None:
                raise InputError(path, f"{where}: no decoder for message encoding {encoding!r}")
            decoders[channel.id] = decoder
        return decoder(message.data)
    except InputError:
        raise
    except Exception as error:
        # Third-party decoders raise many types (genpy, CDR, protobuf, JSON) on malformed bytes;
        # all of them mean the same thing here: this message is not what its schema says.
        reason = f"{where}: cannot decode {channel.message_encoding} message: {error}"
        raise InputError(path, reason) from error


def _container_errors_named(items: Iterator[Any], path: Path) -> Iterator[Any]:
    """Re-raise the MCAP library's errors on a damaged file (bad chunk, truncation) as InputError."""
    while True:
        try:
            item = next(items)
        except StopIteration:
            return
        except Exception as error:
            # Only the MCAP library runs here, on the file's bytes: whatever it raises (McapError,
            # struct.error, zstd/lz4 errors on a corrupt chunk) means the file is damaged.
            raise InputError(path, f"damaged MCAP file: {error}") from error
        yield item


def _cloud_from_message(schema_name: str, encoding: str, msg: Any) -> tuple[DecodedCloud, float]:
    """Decode one message into (cloud, header stamp in seconds)."""
    if schema_name in ROS_POINTCLOUD2_SCHEMAS:
        cloud = decode_points(
            _as_bytes(msg.data),
            ros_field_layouts(msg.fields),
            height=int(msg.height),
            width=int(msg.width),
            point_step=int(msg.point_step),
            row_step=int(msg.row_step),
            big_endian=bool(msg.is_bigendian),
        )
        stamp = msg.header.stamp
        # ROS 1 (genpy) spells it secs/nsecs, ROS 2 sec/nanosec.
        if hasattr(stamp, "secs"):
            seconds = stamp.secs + stamp.nsecs * 1e-9
        else:
            seconds = stamp.sec + stamp.nanosec * 1e-9
        return cloud, float(seconds)
    if encoding != "json":
        return _foxglove_cloud(_foxglove_protobuf_parts(msg))
    try:
        parts = _foxglove_json_parts(msg)
    except (AttributeError, KeyError, TypeError, ValueError) as error:
        # Hand-written JSON: a wrong type anywhere is the file's fault, not ours.
        raise InputError(None, f"malformed foxglove.PointCloud JSON: {error!r}") from error
    return _foxglove_cloud(parts)


def _foxglove_json_parts(msg: dict[str, Any]) -> FoxgloveParts:
    pose = msg.get("pose") or {}
    position = pose.get("position") or {}
    orientation = pose.get("orientation") or {}
    stamp = msg.get("timestamp") or {}
    data = base64.b64decode(msg.get("data", ""), validate=True)
    fields = [(f.get("name", ""), f.get("offset", 0), f.get("type", 0)) for f in msg.get("fields", [])]
    pose_values = [position.get(k, 0.0) for k in "xyz"] + [orientation.get(k, 0.0) for k in "xyzw"]
    seconds = stamp.get("sec", 0) + stamp.get("nsec", 0) * 1e-9
    return data, fields, int(msg.get("point_stride", 0)), pose_values, float(seconds)


def _foxglove_protobuf_parts(msg: Any) -> FoxgloveParts:
    position, orientation = msg.pose.position, msg.pose.orientation
    fields = [(f.name, f.offset, f.type) for f in msg.fields]
    pose_values = [position.x, position.y, position.z]
    pose_values += [orientation.x, orientation.y, orientation.z, orientation.w]
    # foxglove's protobuf schemas use google.protobuf.Timestamp (seconds, nanos).
    seconds = msg.timestamp.seconds + msg.timestamp.nanos * 1e-9
    return bytes(msg.data), fields, int(msg.point_stride), pose_values, float(seconds)


def _foxglove_cloud(parts: FoxgloveParts) -> tuple[DecodedCloud, float]:
    data, fields, stride, pose, stamp = parts
    return decode_foxglove_points(data, foxglove_field_layouts(fields), stride, pose), stamp


def _as_bytes(data: Any) -> bytes | bytearray | memoryview:
    """ROS decoders give uint8[] as bytes; some versions give a list or array.array."""
    return data if isinstance(data, bytes | bytearray | memoryview) else bytes(data)
