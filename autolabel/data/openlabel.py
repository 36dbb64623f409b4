"""ASAM OpenLABEL 1.0.0 JSON export: one object per track, one cuboid per box, written frame by frame.

Objects are keyed 0, 1, 2, ... (OpenLABEL object uids are integers or UUIDs); each object's
``name`` is the caller's (the API's track id) and its static ``object_data.text`` holds the provenance (source,
run_id, model_id). Per frame, each box is a ``cuboid`` in the ``lidar`` coordinate system with
``val = (x, y, z, qx, qy, qz, qw, sx, sy, sz)``: centre, the yaw about z as a quaternion, and
the sizes along the box's own x, y, z axes, i.e. (l, w, h) in autolabel's convention. A scored
box carries a ``num`` attribute ``score``. Frames carry their timestamp (seconds).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence

import numpy as np

from autolabel.data.types import Track

SCHEMA_VERSION = "1.0.0"
COORDINATE_SYSTEM = "lidar"


def _dumps(value: object) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def _intervals(frames: Sequence[int]) -> list[dict[str, int]]:
    """Maximal runs of consecutive frames as OpenLABEL frame intervals."""
    intervals: list[dict[str, int]] = []
    for frame in frames:
        if intervals and intervals[-1]["frame_end"] == frame - 1:
            intervals[-1]["frame_end"] = frame
        else:
            intervals.append({"frame_start": frame, "frame_end": frame})
    return intervals


def cuboid_val(box: Sequence[float]) -> list[float]:
    """OpenLABEL cuboid ``val`` of a (x, y, z, w, l, h, yaw) box (10 numbers, quaternion form)."""
    x, y, z, w, length, h, yaw = (float(v) for v in box)
    return [x, y, z, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2), length, w, h]


def _object(name: str, track: Track) -> dict[str, object]:
    text = [
        {"name": key, "val": value}
        for key, value in (("source", track.source), ("run_id", track.run_id), ("model_id", track.model_id))
        if value is not None
    ]
    return {
        "name": name,
        "type": track.category,
        "coordinate_system": COORDINATE_SYSTEM,
        "frame_intervals": _intervals(track.frames.tolist()),
        "object_data": {"text": text},
    }


def openlabel_chunks(
    name: str, tracks: Sequence[tuple[str, Track]], timestamps: Sequence[float] | np.ndarray
) -> Iterator[bytes]:
    """The OpenLABEL document of ``tracks`` ((name, Track) pairs) over a sequence of frames 0..F-1
    taken at ``timestamps`` ((F,) seconds), in pieces; the boxes in the LiDAR frame, metres."""
    header = {
        "metadata": {
            "schema_version": SCHEMA_VERSION,
            "name": name,
            "annotator": "autolabel",
            "comment": "LiDAR frame: x forward, y left, z up, metres; cuboid sizes are (l, w, h).",
        },
        "coordinate_systems": {COORDINATE_SYSTEM: {"type": "sensor_cs", "parent": "", "children": []}},
        "streams": {COORDINATE_SYSTEM: {"type": "lidar", "description": "LiDAR sweeps"}},
        "frame_intervals": [{"frame_start": 0, "frame_end": len(timestamps) - 1}] if len(timestamps) else [],
        "objects": {str(uid): _object(track_name, track) for uid, (track_name, track) in enumerate(tracks)},
    }
    yield ('{"openlabel":' + _dumps(header)[:-1] + ',"frames":{').encode()
    rows = [0] * len(tracks)
    for frame in range(len(timestamps)):
        objects: dict[str, object] = {}
        for uid, (_, track) in enumerate(tracks):
            row = rows[uid]
            if row < len(track) and track.frames[row] == frame:
                cuboid: dict[str, object] = {
                    "name": "box",
                    "val": cuboid_val(track.boxes[row]),
                    "coordinate_system": COORDINATE_SYSTEM,
                }
                if track.scores is not None and math.isfinite(track.scores[row]):
                    cuboid["attributes"] = {"num": [{"name": "score", "val": float(track.scores[row])}]}
                objects[str(uid)] = {"object_data": {"cuboid": [cuboid]}}
                rows[uid] = row + 1
        entry = {"frame_properties": {"timestamp": float(timestamps[frame])}, "objects": objects}
        yield (("," if frame else "") + f'"{frame}":' + _dumps(entry)).encode()
    yield b"}}}"
