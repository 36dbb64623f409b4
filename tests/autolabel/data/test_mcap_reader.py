"""Reading point clouds from MCAP: the real Ouster recordings, and files written here with awkward layouts."""

from __future__ import annotations

import base64
import json
import struct
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from mcap_ros1.writer import Writer as Ros1Writer
from mcap_ros2.writer import Writer as Ros2Writer

from autolabel.data.mcap_reader import list_pointcloud_topics, read_mcap_frames
from autolabel.errors import InputError

CLOUD_FIELDS = """uint32 height
uint32 width
PointField[] fields
bool is_bigendian
uint32 point_step
uint32 row_step
uint8[] data
bool is_dense
"""
SEPARATOR = "=" * 80 + "\n"
POINTFIELD = "MSG: sensor_msgs/PointField\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n"
ROS2_POINTCLOUD2 = (
    "std_msgs/Header header\n" + CLOUD_FIELDS
    + SEPARATOR + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + SEPARATOR + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    + SEPARATOR + POINTFIELD
)
ROS1_POINTCLOUD2 = (
    "Header header\n" + CLOUD_FIELDS
    + SEPARATOR + "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
    + SEPARATOR + POINTFIELD
)
FLOAT64, UINT16, UINT8, FLOAT32 = 8, 4, 2, 7
LOG_TIME_NS = 1_700_000_000_000_000_000


def organised_cloud(seed: int = 0) -> tuple[dict[str, Any], np.ndarray, int, int]:
    """A 4 x 6 organised, non-dense cloud: FLOAT64 x/y/z at unaligned offsets 1, 9, 17, UINT16
    intensity at 25, UINT8 ring at 27, 32-byte points, rows padded to 200 bytes, NaN rows for
    missing returns and a few (0, 0, 0) rows.

    Returns (PointCloud2 fields as a dict, expected (N, 4) float32 points, NaN rows, zero rows).
    """
    rng = np.random.default_rng(seed)
    height, width, point_step, row_step = 4, 6, 32, 200
    dtype = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring"],
            "formats": ["<f8", "<f8", "<f8", "<u2", "u1"],
            "offsets": [1, 9, 17, 25, 27],
            "itemsize": point_step,
        }
    )
    records = np.zeros((height, width), dtype=dtype)
    for axis in "xyz":
        records[axis] = rng.uniform(-40, 40, (height, width)).astype(np.float32)
    records["intensity"] = rng.integers(0, 65535, (height, width))
    records["ring"] = np.arange(height)[:, None]
    nan_cells, zero_cells = [(0, 0), (1, 3), (3, 5)], [(2, 2), (2, 3)]
    for cell in nan_cells:
        for axis in "xyz":
            records[cell][axis] = np.nan
    for cell in zero_cells:
        for axis in "xyz":
            records[cell][axis] = 0.0
    data = b"".join(row.tobytes() + b"\x00" * (row_step - width * point_step) for row in records)
    flat = records.reshape(-1)
    expected = np.stack([flat[c].astype(np.float32) for c in ("x", "y", "z", "intensity")], axis=1)
    keep = np.isfinite(expected).all(axis=1) & expected[:, :3].any(axis=1)
    fields = [("x", 1, FLOAT64), ("y", 9, FLOAT64), ("z", 17, FLOAT64), ("intensity", 25, UINT16)]
    fields.append(("ring", 27, UINT8))
    message = {
        "height": height,
        "width": width,
        "fields": [{"name": n, "offset": o, "datatype": t, "count": 1} for n, o, t in fields],
        "is_bigendian": False,
        "point_step": point_step,
        "row_step": row_step,
        "data": data,
        "is_dense": False,
    }
    return message, expected[keep], len(nan_cells), len(zero_cells)


def write_ros2(path: Path, topics: dict[str, list[dict[str, Any]]]) -> None:
    """Write CDR PointCloud2 messages (ros2 profile); header stamp = log time - 1 day."""
    with open(path, "wb") as stream, Ros2Writer(stream) as writer:
        schema = writer.register_msgdef("sensor_msgs/msg/PointCloud2", ROS2_POINTCLOUD2)
        for topic, clouds in topics.items():
            for i, cloud in enumerate(clouds):
                log_time = LOG_TIME_NS + i * 100_000_000
                stamp = {"sec": log_time // 10**9 - 86400, "nanosec": log_time % 10**9}
                message = {"header": {"stamp": stamp, "frame_id": "lidar"}, **cloud}
                writer.write_message(topic, schema, message, log_time=log_time)


class Ros1PointCloud2:
    """Just enough of a genpy message for mcap_ros1's writer: ROS 1 serialisation by hand."""

    _type = "sensor_msgs/PointCloud2"
    _full_text = ROS1_POINTCLOUD2

    def __init__(self, cloud: dict[str, Any], stamp_ns: int) -> None:
        self.cloud, self.stamp_ns = cloud, stamp_ns

    def serialize(self, buffer: BytesIO) -> None:
        def string(text: str) -> bytes:
            return struct.pack("<I", len(text)) + text.encode()

        c = self.cloud
        out = struct.pack("<III", 0, self.stamp_ns // 10**9, self.stamp_ns % 10**9) + string("lidar")
        out += struct.pack("<III", c["height"], c["width"], len(c["fields"]))
        for f in c["fields"]:
            out += string(f["name"]) + struct.pack("<IBI", f["offset"], f["datatype"], f["count"])
        out += struct.pack("<BIII", c["is_bigendian"], c["point_step"], c["row_step"], len(c["data"]))
        buffer.write(out + c["data"] + struct.pack("<B", c["is_dense"]))


def write_ros1(path: Path, topic: str, clouds: list[dict[str, Any]]) -> None:
    with open(path, "wb") as stream, Ros1Writer(stream) as writer:
        for i, cloud in enumerate(clouds):
            log_time = LOG_TIME_NS + i * 100_000_000
            writer.write_message(topic, Ros1PointCloud2(cloud, log_time - 86400 * 10**9), log_time=log_time)


def test_real_ros1_and_ros2_recordings_decode_to_the_same_clouds(mcap_dir: Path) -> None:
    reads = [read_mcap_frames(mcap_dir / f"ouster-os1-64-{p}.mcap") for p in ("ros1", "ros2")]
    for read in reads:
        assert read.topic == "/os1_cloud_node/points"
        assert read.messages == 2
        assert read.raw_points == 2 * 64 * 2048
        assert read.channels == ("x", "y", "z", "intensity")
        assert read.dropped_nonfinite == 0
        assert 0.60 < read.dropped_zero / read.raw_points < 0.70  # README: about 65 % no return
        assert sum(len(f.points) for f in read.frames) == read.raw_points - read.dropped_zero
        # Indoors: median range about 1.5 m.
        assert 1.0 < np.median(np.linalg.norm(read.frames[0].xyz, axis=1)) < 2.0
    ros1, ros2 = reads
    assert ros1.schema_name == "sensor_msgs/PointCloud2"
    assert ros2.schema_name == "sensor_msgs/msg/PointCloud2"
    for a, b in zip(ros1.frames, ros2.frames, strict=True):
        np.testing.assert_array_equal(a.points, b.points)
        assert a.timestamp == b.timestamp


def test_real_recording_frames_use_log_time_not_the_older_header_stamps(mcap_dir: Path) -> None:
    read = read_mcap_frames(mcap_dir / "ouster-os1-64-ros1.mcap")
    times = np.array([f.timestamp for f in read.frames])
    assert times[0] == pytest.approx(1592833242.657266645, abs=1e-6)
    assert 0.05 < times[1] - times[0] < 0.15  # 10 Hz sensor
    age_days = (times - read.header_timestamps) / 86400
    assert np.all((age_days > 50) & (age_days < 60))
    topics = list_pointcloud_topics(mcap_dir / "ouster-os1-64-ros1.mcap")
    assert [(t.topic, t.messages) for t in topics] == [("/os1_cloud_node/points", 2)]


@pytest.mark.parametrize("profile", ["ros1", "ros2"])
def test_synthetic_organised_cloud_decodes_exactly(tmp_path: Path, profile: str) -> None:
    clouds = [organised_cloud(seed) for seed in (0, 1)]
    path = tmp_path / f"{profile}.mcap"
    if profile == "ros1":
        write_ros1(path, "/points", [c[0] for c in clouds])
    else:
        write_ros2(path, {"/points": [c[0] for c in clouds]})

    read = read_mcap_frames(path)

    assert read.messages == 2
    for frame, (_, expected, _, _) in zip(read.frames, clouds, strict=True):
        np.testing.assert_array_equal(frame.points, expected)
    assert read.raw_points == 48
    assert (read.dropped_nonfinite, read.dropped_zero) == (6, 4)
    np.testing.assert_allclose([f.timestamp for f in read.frames], [1.7e9, 1.7e9 + 0.1])
    np.testing.assert_allclose(read.header_timestamps, [1.7e9 - 86400, 1.7e9 - 86400 + 0.1])


def test_several_topics_pick_the_busiest_unless_one_is_named(tmp_path: Path) -> None:
    cloud = organised_cloud()[0]
    path = tmp_path / "two.mcap"
    write_ros2(path, {"/front/points": [cloud], "/top/points": [cloud, cloud, cloud]})
    assert [(t.topic, t.messages) for t in list_pointcloud_topics(path)] == [
        ("/front/points", 1),
        ("/top/points", 3),
    ]
    assert read_mcap_frames(path).topic == "/top/points"
    assert read_mcap_frames(path, topic="/front/points").messages == 1
    with pytest.raises(InputError, match=r"two\.mcap: topic '/rear' is not a point-cloud topic"):
        read_mcap_frames(path, topic="/rear")


def test_file_without_point_cloud_topics_is_an_input_error_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "imu_only.mcap"
    with open(path, "wb") as stream:
        writer = McapWriter(stream)
        writer.start()
        schema = writer.register_schema("sensor_msgs/Imu", "jsonschema", b"{}")
        channel = writer.register_channel("/imu", "json", schema)
        writer.add_message(channel, log_time=1, data=b"{}", publish_time=1)
        writer.finish()
    expected = r"imu_only\.mcap: no point-cloud topic.*/imu \(sensor_msgs/Imu\)"
    with pytest.raises(InputError, match=expected) as info:
        read_mcap_frames(path)
    assert info.value.path == str(path)


def test_pointcloud2_without_z_is_an_input_error_naming_file_and_topic(tmp_path: Path) -> None:
    cloud = organised_cloud()[0]
    cloud["fields"] = [f for f in cloud["fields"] if f["name"] != "z"]
    path = tmp_path / "flat.mcap"
    write_ros2(path, {"/scan": [cloud]})
    with pytest.raises(InputError, match=r"flat\.mcap: /scan message 0: point cloud lacks field\(s\) z"):
        read_mcap_frames(path)


def test_missing_truncated_and_non_mcap_files_are_input_errors(tmp_path: Path, mcap_dir: Path) -> None:
    with pytest.raises(InputError, match="nowhere.mcap: no such MCAP file"):
        read_mcap_frames(tmp_path / "nowhere.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap\n" * 10)
    with pytest.raises(InputError, match=r"notes\.mcap: not a readable MCAP file"):
        read_mcap_frames(text)
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes((mcap_dir / "ouster-os1-64-ros2.mcap").read_bytes()[:1_000_000])
    with pytest.raises(InputError, match=r"cut\.mcap: "):
        read_mcap_frames(truncated)
    corrupt = bytearray((mcap_dir / "ouster-os1-64-ros1.mcap").read_bytes())
    corrupt[200_000:200_400] = bytes(400)  # inside the first compressed chunk
    (tmp_path / "corrupt.mcap").write_bytes(corrupt)
    with pytest.raises(InputError, match=r"corrupt\.mcap: damaged MCAP file"):
        read_mcap_frames(tmp_path / "corrupt.mcap")


def test_foxglove_pointcloud_json_with_pose_and_string_enums(tmp_path: Path) -> None:
    points = np.array([[1.0, 2.0, 3.0, 9.0], [0.0, 0.0, 0.0, 1.0], [np.nan, 1.0, 1.0, 2.0]], "<f4")
    message = {
        "timestamp": {"sec": 5, "nsec": 500_000_000},
        "frame_id": "base",
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 1.5}, "orientation": {"w": 1.0}},
        "point_stride": 16,
        "fields": [{"name": n, "offset": 4 * i, "type": "FLOAT32"} for i, n in enumerate("xyz")]
        + [{"name": "intensity", "offset": 12, "type": FLOAT32}],
        "data": base64.b64encode(points.tobytes()).decode(),
    }
    path = tmp_path / "foxglove.mcap"
    with open(path, "wb") as stream:
        writer = McapWriter(stream)
        writer.start()
        schema = writer.register_schema("foxglove.PointCloud", "jsonschema", b'{"type": "object"}')
        channel = writer.register_channel("/cloud", "json", schema)
        writer.add_message(channel, log_time=7 * 10**9, data=json.dumps(message).encode(), publish_time=0)
        writer.finish()
    read = read_mcap_frames(path)
    np.testing.assert_array_equal(read.frames[0].points, [[1.0, 2.0, 4.5, 9.0]])
    assert (read.dropped_nonfinite, read.dropped_zero) == (1, 1)
    assert read.frames[0].timestamp == 7.0
    assert read.header_timestamps.tolist() == [5.5]


def test_foxglove_pointcloud_protobuf(tmp_path: Path) -> None:
    pytest.importorskip("mcap_protobuf")
    pytest.importorskip("foxglove_schemas_protobuf")
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from mcap_protobuf.writer import Writer as ProtobufWriter

    # Packed 25-byte points: FLOAT64 x, y, z (unaligned after the first) and a UINT8 intensity.
    records = np.zeros(3, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("i", "u1")])
    records["x"], records["y"], records["z"], records["i"] = [1, 0, 4], [2, 0, 5], [3, 0, 6], [7, 8, 9]
    message = PointCloud(frame_id="lidar", point_stride=25, data=records.tobytes())
    message.timestamp.seconds, message.timestamp.nanos = 3, 250_000_000
    for name, offset, kind in [("x", 0, 8), ("y", 8, 8), ("z", 16, 8), ("intensity", 24, 1)]:
        message.fields.append(PackedElementField(name=name, offset=offset, type=kind))
    path = tmp_path / "proto.mcap"
    with open(path, "wb") as stream, ProtobufWriter(stream) as writer:
        writer.write_message("/lidar", message, log_time=4 * 10**9, publish_time=4 * 10**9)

    read = read_mcap_frames(path)

    assert read.schema_name == "foxglove.PointCloud"
    np.testing.assert_array_equal(read.frames[0].points, [[1, 2, 3, 7], [4, 5, 6, 9]])
    assert (read.raw_points, read.dropped_zero) == (3, 1)
    assert read.header_timestamps.tolist() == [3.25]
