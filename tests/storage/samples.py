"""Inputs for the store tests: synthetic frames and tracks, a small KITTI root, tiny MCAP files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer as Ros2Writer

from autolabel.data.types import Frame, Track
from storage.connection import connect
from storage.ingest import SourceSequence
from storage.layout import SEED_NAME, TABLES, Store

ROS2_POINTCLOUD2 = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n"
    "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n"
    + "=" * 80
    + "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + "=" * 80
    + "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    + "=" * 80
    + "\nMSG: sensor_msgs/PointField\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n"
)
FLOAT32 = 7
LOG_TIME_NS = 1_700_000_000_000_000_000


def random_frame(index: int, n_points: int, seed: int = 0, channels: int = 4) -> Frame:
    rng = np.random.default_rng(seed + index)
    points = rng.uniform(-50, 50, (n_points, channels)).astype(np.float32)
    return Frame(index=index, points=points, timestamp=0.1 * index)


def random_track(track_id: int, frames: list[int], seed: int = 0, scored: bool = False) -> Track:
    rng = np.random.default_rng(seed + track_id)
    boxes = rng.uniform(-10, 10, (len(frames), 7))
    boxes[:, 3:6] = rng.uniform(0.5, 5, (len(frames), 3))
    return Track(
        track_id=track_id,
        category="Car",
        frames=np.array(frames, dtype=np.int64),
        boxes=boxes,
        scores=rng.uniform(0, 1, len(frames)) if scored else None,
    )


def synthetic_source(
    name: str, frames: list[Frame], tracks: tuple[Track, ...] = (), tag: str = "a"
) -> SourceSequence:
    """A SourceSequence over frames built in memory (fingerprint ``tag``)."""
    return SourceSequence(
        name=name,
        frames=frames,
        tracks=tracks,
        channels=("x", "y", "z", "r")[: frames[0].points.shape[1]] if frames else ("x", "y", "z"),
        source_format="synthetic",
        source_path=Path("/synthetic") / name,
        fingerprint=f"synthetic:{tag}",
        reader_dropped=lambda i: 0,
    )


def small_kitti_root(kitti_root: Path, target: Path, n_frames: int = 3, n_points: int = 2000) -> Path:
    """A KITTI root with sequence 0000 cut to ``n_frames`` sweeps of ``n_points`` real points,
    its labels for those frames and its real calib."""
    (target / "velodyne" / "0000").mkdir(parents=True)
    (target / "label_02").mkdir()
    (target / "calib").mkdir()
    for i in range(n_frames):
        points = np.fromfile(kitti_root / "velodyne" / "0000" / f"{i:06d}.bin", dtype="<f4").reshape(-1, 4)
        points[:n_points].tofile(target / "velodyne" / "0000" / f"{i:06d}.bin")
    lines = (kitti_root / "label_02" / "0000.txt").read_text().splitlines()
    kept = [line for line in lines if int(line.split()[0]) < n_frames]
    (target / "label_02" / "0000.txt").write_text("\n".join(kept) + "\n")
    shutil.copy(kitti_root / "calib" / "0000.txt", target / "calib" / "0000.txt")
    return target


def cloud_message(points: np.ndarray, fields: tuple[str, ...] = ("x", "y", "z", "intensity")) -> dict:
    """A PointCloud2 message (as a dict for mcap_ros2) with FLOAT32 ``fields``, one per column."""
    data = np.ascontiguousarray(points, dtype="<f4")
    return {
        "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "lidar"},
        "height": 1,
        "width": len(data),
        "fields": [
            {"name": n, "offset": 4 * i, "datatype": FLOAT32, "count": 1} for i, n in enumerate(fields)
        ],
        "is_bigendian": False,
        "point_step": 4 * len(fields),
        "row_step": 4 * len(fields) * len(data),
        "data": data.tobytes(),
        "is_dense": False,
    }


def write_ros2_mcap(path: Path, messages: list[dict], topic: str = "/points") -> Path:
    """An MCAP file (ros2 profile) with ``messages`` on one PointCloud2 topic, 10 Hz."""
    with open(path, "wb") as stream, Ros2Writer(stream) as writer:
        schema = writer.register_msgdef("sensor_msgs/msg/PointCloud2", ROS2_POINTCLOUD2)
        for i, message in enumerate(messages):
            writer.write_message(topic, schema, message, log_time=LOG_TIME_NS + i * 100_000_000)
    return path


def write_json_only_mcap(path: Path) -> Path:
    """An MCAP file whose only topic is a JSON status message (no point clouds)."""
    with open(path, "wb") as stream:
        writer = McapWriter(stream)
        writer.start()
        schema = writer.register_schema("Status", "jsonschema", b"{}")
        channel = writer.register_channel("/status", "json", schema)
        writer.add_message(channel, log_time=LOG_TIME_NS, data=b'{"ok": true}', publish_time=LOG_TIME_NS)
        writer.finish()
    return path


def committed_units(store: Store) -> list[str]:
    """``dataset/sequence/unit`` of every committed unit (the seeds left out)."""
    units = sorted(store.sequences_dir.glob("dataset=*/sequence=*/unit=*"))
    return [
        "/".join(part.split("=", 1)[1] for part in unit.relative_to(store.sequences_dir).parts)
        for unit in units
        if f"dataset={SEED_NAME}" not in unit.parts
    ]


def assert_store_empty(store: Store) -> None:
    """No committed unit, no staging left-over, and every view empty."""
    assert committed_units(store) == []
    assert list(store.staging_dir.iterdir()) == []
    conn = connect(store)
    for table in TABLES:
        assert conn.execute(f"SELECT count(*) FROM {table}").fetchone() == (0,), table


def damage_pages(path: Path) -> None:
    """Overwrite the first page header of every column chunk: the footer stays whole, no page reads."""
    meta = pq.read_metadata(path)
    data = bytearray(path.read_bytes())
    for group in range(meta.num_row_groups):
        for column in range(meta.num_columns):
            chunk = meta.row_group(group).column(column)
            start = chunk.dictionary_page_offset if chunk.has_dictionary_page else chunk.data_page_offset
            data[start : start + 8] = b"\xff" * 8
    path.write_bytes(bytes(data))
