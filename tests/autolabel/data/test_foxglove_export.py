"""Foxglove export: a file written here is read back, points through mcap_reader, boxes decoded."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from autolabel.data.foxglove_export import BOXES_TOPIC, POINTS_TOPIC, write_foxglove_mcap
from autolabel.data.mcap_reader import JsonDecoderFactory, read_mcap_frames
from autolabel.data.types import Frame, Sequence, Track


def make_sequence(frames: int = 4) -> Sequence:
    rng = np.random.default_rng(3)
    items = []
    for i in range(frames):
        n = 0 if i == 2 else 500 + 10 * i  # frame 2 is an empty sweep
        points = np.concatenate([rng.uniform(1, 60, (n, 3)), rng.uniform(0, 1, (n, 1))], axis=1)
        items.append(Frame(index=i, points=points.astype(np.float32), timestamp=1000.0 + 0.1 * i))
    return Sequence(name="seq", frames=items)


def make_tracks() -> list[Track]:
    car = Track(
        track_id=3,
        category="Car",
        frames=np.array([0, 1, 2, 3]),
        boxes=np.array([[10.0 + i, 2.0, -0.8, 1.6, 3.9, 1.5, 0.3 - 0.1 * i] for i in range(4)]),
        scores=np.array([0.9, 0.85, 0.5, 0.7]),
        source="auto",
    )
    walker = Track(
        track_id=7,
        category="Pedestrian",
        frames=np.array([1, 3]),
        boxes=np.array([[5.0, -3.0, -0.9, 0.6, 0.8, 1.7, -2.5], [5.2, -3.1, -0.9, 0.6, 0.8, 1.7, 3.0]]),
    )
    return [car, walker]


def read_scene_updates(path: Path) -> list[tuple[int, dict]]:
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[JsonDecoderFactory()])
        return [(m.log_time, d) for _, _, m, d in reader.iter_decoded_messages(topics=[BOXES_TOPIC])]


def test_points_round_trip_through_the_reader(tmp_path: Path) -> None:
    sequence = make_sequence()
    out = tmp_path / "review.mcap"

    export = write_foxglove_mcap(out, sequence, make_tracks())

    assert (export.path, export.frames, export.boxes) == (out, 4, 6)
    read = read_mcap_frames(out)
    assert (read.topic, read.schema_name) == (POINTS_TOPIC, "foxglove.PointCloud")
    assert read.channels == ("x", "y", "z", "intensity")
    assert read.messages == 4
    for written, got in zip(sequence, read.frames, strict=True):
        np.testing.assert_array_equal(got.points, written.points)
        assert got.timestamp == pytest.approx(written.timestamp, abs=1e-9)
    assert (read.dropped_nonfinite, read.dropped_zero) == (0, 0)
    np.testing.assert_allclose(read.header_timestamps, [f.timestamp for f in sequence], atol=1e-9)


def test_cubes_carry_pose_size_and_metadata_of_each_box(tmp_path: Path) -> None:
    tracks = make_tracks()
    out = tmp_path / "review.mcap"
    write_foxglove_mcap(out, make_sequence(), tracks, frame_id="velodyne")

    updates = read_scene_updates(out)

    assert [t for t, _ in updates] == [round((1000.0 + 0.1 * i) * 1e9) for i in range(4)]
    for frame, (_, update) in enumerate(updates):
        # Every update clears what came before, so a finished track's box disappears.
        assert update["deletions"] == [{"timestamp": update["entities"][0]["timestamp"], "type": 1, "id": ""}]
        expected = [(t, t.box_at(frame)) for t in tracks if t.box_at(frame) is not None]
        assert [e["id"] for e in update["entities"]] == [f"track-{t.track_id}" for t, _ in expected]
        for entity, (track, box) in zip(update["entities"], expected, strict=True):
            assert entity["frame_id"] == "velodyne"
            (cube,) = entity["cubes"]
            position, q = cube["pose"]["position"], cube["pose"]["orientation"]
            assert [position["x"], position["y"], position["z"]] == box[:3].tolist()
            assert (cube["size"]["x"], cube["size"]["y"], cube["size"]["z"]) == (box[4], box[3], box[5])
            assert (q["x"], q["y"]) == (0.0, 0.0)
            assert math.hypot(q["z"], q["w"]) == pytest.approx(1.0)
            assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(box[6])
            metadata = {kv["key"]: kv["value"] for kv in entity["metadata"]}
            assert metadata["track_id"] == str(track.track_id)
            assert metadata["category"] == track.category
            assert metadata["source"] == track.source
            if track.scores is None:
                assert "score" not in metadata
            else:
                row = int(np.searchsorted(track.frames, frame))
                assert float(metadata["score"]) == track.scores[row]
            assert entity["texts"][0]["text"].startswith(f"{track.category} {track.track_id}")
    colours = {e["id"]: e["cubes"][0]["color"] for _, u in updates for e in u["entities"]}
    assert colours["track-3"] != colours["track-7"]


def test_schemas_are_json_schemas_foxglove_recognises(tmp_path: Path) -> None:
    out = tmp_path / "review.mcap"
    write_foxglove_mcap(out, make_sequence(2), [])
    with open(out, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    channels = summary.channels.values()
    by_topic = {c.topic: (c.message_encoding, summary.schemas[c.schema_id]) for c in channels}
    encoding, schema = by_topic[POINTS_TOPIC]
    assert (encoding, schema.name, schema.encoding) == ("json", "foxglove.PointCloud", "jsonschema")
    assert json.loads(schema.data)["properties"]["data"] == {"type": "string", "contentEncoding": "base64"}
    encoding, schema = by_topic[BOXES_TOPIC]
    assert (encoding, schema.name, schema.encoding) == ("json", "foxglove.SceneUpdate", "jsonschema")
    assert all(not u["entities"] for _, u in read_scene_updates(out))


def test_failed_export_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    out = tmp_path / "review.mcap"
    out.write_bytes(b"previous export")
    frames = list(make_sequence(2))
    frames.append(Frame(index=2, points=np.zeros((0, 3), np.float32), timestamp=-1.0))
    with pytest.raises(ValueError, match="frame 2: timestamp must be finite and >= 0"):
        write_foxglove_mcap(out, Sequence("bad", frames), make_tracks())
    assert out.read_bytes() == b"previous export"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["review.mcap"]
