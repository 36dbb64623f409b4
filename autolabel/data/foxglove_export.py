"""Write a sequence and its boxes to an MCAP file that Foxglove opens, for reviewing labels.

Per frame, at the frame's timestamp (log time = publish time = header timestamp):
- ``/lidar/points``: one ``foxglove.PointCloud``, float32 little-endian x, y, z (+ intensity and any
  further channels), in ``frame_id``;
- ``/labels/boxes``: one ``foxglove.SceneUpdate`` that first deletes every earlier entity (so boxes
  of ended tracks vanish) and then adds one ``SceneEntity`` per box, id ``track-<track_id>``,
  holding a ``CubePrimitive`` (centre, quaternion from yaw, size (l, w, h) along the box's x, y, z,
  colour by category) and a text label, with metadata ``track_id``, ``category``, ``source`` and,
  where the track has scores, ``score``. One entity per box, not one per frame, because Foxglove
  keeps metadata per entity: clicking a cube then shows that box's track id and score.

Messages are JSON (``data`` base64) with JSON schemas, which Foxglove reads with no extra
package here and which mcap_reader reads back; the schemas below describe exactly the fields
written.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from autolabel.atomic_file import atomic_writer
from autolabel.data.types import Frame, Sequence, Track

POINTS_TOPIC = "/lidar/points"
BOXES_TOPIC = "/labels/boxes"
FLOAT32 = 7  # foxglove.NumericType.FLOAT32
DELETE_ALL = 1  # foxglove.SceneEntityDeletion.Type.ALL
CATEGORY_COLOURS: dict[str, tuple[float, float, float]] = {
    "Car": (0.20, 0.60, 1.00),
    "Van": (0.60, 0.40, 1.00),
    "Pedestrian": (1.00, 0.45, 0.20),
    "Cyclist": (1.00, 0.85, 0.10),
}
OTHER_COLOUR = (0.70, 0.70, 0.70)
BOX_ALPHA = 0.35


@dataclass(frozen=True)
class FoxgloveExport:
    """What write_foxglove_mcap wrote: the file, frames (one cloud + one scene update each), boxes."""

    path: Path
    frames: int
    boxes: int


def write_foxglove_mcap(
    path: str | Path, sequence: Sequence, tracks: Iterable[Track], frame_id: str = "lidar"
) -> FoxgloveExport:
    """Write ``sequence``'s clouds and ``tracks``' boxes to ``path`` atomically (temp file, then rename).

    Frame timestamps (seconds, >= 0) become the messages' log times; a track's box in frame i is
    drawn in the frame whose ``index`` is i.
    """
    path = Path(path)
    boxes_by_frame = _boxes_by_frame(tracks)
    frames = boxes = 0
    with atomic_writer(path, "wb") as stream:  # created 0o666 less the umask: an export is shared
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="autolabel")
        points_channel = _register(writer, POINTS_TOPIC, "foxglove.PointCloud", POINTCLOUD_SCHEMA)
        boxes_channel = _register(writer, BOXES_TOPIC, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA)
        for frame in sequence:
            frames += 1
            log_time = _nanoseconds(frame)
            stamp = {"sec": log_time // 1_000_000_000, "nsec": log_time % 1_000_000_000}
            frame_boxes = boxes_by_frame.get(frame.index, [])
            boxes += len(frame_boxes)
            for channel, message in (
                (points_channel, pointcloud_message(frame, stamp, frame_id)),
                (boxes_channel, scene_update_message(frame_boxes, stamp, frame_id)),
            ):
                data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
                writer.add_message(channel, log_time=log_time, data=data, publish_time=log_time)
        writer.finish()
    return FoxgloveExport(path=path, frames=frames, boxes=boxes)


def pointcloud_message(frame: Frame, stamp: dict[str, int], frame_id: str) -> dict[str, Any]:
    """A JSON foxglove.PointCloud of the frame's points (all channels as little-endian float32)."""
    channels = frame.points.shape[1]
    names = ["x", "y", "z", "intensity"] + [f"channel{i}" for i in range(4, channels)]
    return {
        "timestamp": stamp,
        "frame_id": frame_id,
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _quaternion(0.0)},
        "point_stride": 4 * channels,
        "fields": [{"name": names[i], "offset": 4 * i, "type": FLOAT32} for i in range(channels)],
        "data": base64.b64encode(frame.points.astype("<f4").tobytes()).decode("ascii"),
    }


def scene_update_message(
    frame_boxes: list[tuple[Track, int]], stamp: dict[str, int], frame_id: str
) -> dict[str, Any]:
    """A JSON foxglove.SceneUpdate: delete all earlier entities, add one entity per (track, row) box."""
    return {
        "deletions": [{"timestamp": stamp, "type": DELETE_ALL, "id": ""}],
        "entities": [_box_entity(track, row, stamp, frame_id) for track, row in frame_boxes],
    }


def _box_entity(track: Track, row: int, stamp: dict[str, int], frame_id: str) -> dict[str, Any]:
    x, y, z, w, length, h, yaw = (float(v) for v in track.boxes[row])
    r, g, b = CATEGORY_COLOURS.get(track.category, OTHER_COLOUR)
    metadata = {"track_id": str(track.track_id), "category": track.category, "source": track.source}
    label = f"{track.category} {track.track_id}"
    if track.scores is not None:
        metadata["score"] = repr(float(track.scores[row]))
        label += f" {float(track.scores[row]):.2f}"
    centre = {"x": x, "y": y, "z": z}
    return {
        "timestamp": stamp,
        "frame_id": frame_id,
        "id": f"track-{track.track_id}",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": key, "value": value} for key, value in metadata.items()],
        "arrows": [],
        "cubes": [
            {
                "pose": {"position": centre, "orientation": _quaternion(yaw)},
                "size": {"x": length, "y": w, "z": h},
                "color": {"r": r, "g": g, "b": b, "a": BOX_ALPHA},
            }
        ],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [
            {
                # Just above the box's top face.
                "pose": {"position": {"x": x, "y": y, "z": z + h / 2 + 0.3}, "orientation": _quaternion(0)},
                "billboard": True,
                "font_size": 14.0,
                "scale_invariant": True,
                "color": {"r": r, "g": g, "b": b, "a": 1.0},
                "text": label,
            }
        ],
        "models": [],
    }


def _boxes_by_frame(tracks: Iterable[Track]) -> dict[int, list[tuple[Track, int]]]:
    """frame index -> [(track, row of that frame in track.boxes)], tracks in the order given."""
    by_frame: dict[int, list[tuple[Track, int]]] = {}
    for track in tracks:
        for row, frame in enumerate(track.frames.tolist()):
            by_frame.setdefault(int(frame), []).append((track, row))
    return by_frame


def _quaternion(yaw: float) -> dict[str, float]:
    """Rotation by ``yaw`` radians about z as a unit quaternion (x, y, z, w)."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _nanoseconds(frame: Frame) -> int:
    if not math.isfinite(frame.timestamp) or frame.timestamp < 0:
        raise ValueError(f"frame {frame.index}: timestamp must be finite and >= 0 s, not {frame.timestamp}")
    return round(frame.timestamp * 1e9)


def _register(writer: Writer, topic: str, schema_name: str, schema: dict[str, Any]) -> int:
    data = json.dumps(schema).encode()
    schema_id = writer.register_schema(name=schema_name, encoding="jsonschema", data=data)
    return writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)


def _object(**properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "object", "properties": properties}


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


_NUMBER = {"type": "number"}
_INTEGER = {"type": "integer"}
_STRING = {"type": "string"}
_BOOLEAN = {"type": "boolean"}
_TIME = _object(sec=_INTEGER, nsec=_INTEGER)
_VECTOR3 = _object(x=_NUMBER, y=_NUMBER, z=_NUMBER)
_POSE = _object(position=_VECTOR3, orientation=_object(x=_NUMBER, y=_NUMBER, z=_NUMBER, w=_NUMBER))
_COLOR = _object(r=_NUMBER, g=_NUMBER, b=_NUMBER, a=_NUMBER)

POINTCLOUD_SCHEMA: dict[str, Any] = {
    "title": "foxglove.PointCloud",
    **_object(
        timestamp=_TIME,
        frame_id=_STRING,
        pose=_POSE,
        point_stride=_INTEGER,
        fields=_array(_object(name=_STRING, offset=_INTEGER, type=_INTEGER)),
        # Foxglove decodes a string field marked base64 into bytes.
        data={"type": "string", "contentEncoding": "base64"},
    ),
}
SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    **_object(
        deletions=_array(_object(timestamp=_TIME, type=_INTEGER, id=_STRING)),
        entities=_array(
            _object(
                timestamp=_TIME,
                frame_id=_STRING,
                id=_STRING,
                lifetime=_TIME,
                frame_locked=_BOOLEAN,
                metadata=_array(_object(key=_STRING, value=_STRING)),
                # Primitive kinds this exporter never fills stay as empty arrays of objects.
                arrows=_array({"type": "object"}),
                cubes=_array(_object(pose=_POSE, size=_VECTOR3, color=_COLOR)),
                spheres=_array({"type": "object"}),
                cylinders=_array({"type": "object"}),
                lines=_array({"type": "object"}),
                triangles=_array({"type": "object"}),
                texts=_array(
                    _object(
                        pose=_POSE,
                        billboard=_BOOLEAN,
                        font_size=_NUMBER,
                        scale_invariant=_BOOLEAN,
                        color=_COLOR,
                        text=_STRING,
                    )
                ),
                models=_array({"type": "object"}),
            )
        ),
    ),
}
