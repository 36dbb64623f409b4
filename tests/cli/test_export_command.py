"""`autolabel export-mcap` and `autolabel inspect-mcap` through the typer app."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import Result
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from typer.testing import CliRunner

from autolabel.data.kitti import read_kitti_sequence, write_kitti_sequence
from autolabel.data.kitti_calib import Calib
from autolabel.data.mcap_reader import JsonDecoderFactory, read_mcap_frames
from autolabel.data.types import Frame, Track
from cli import build_app

app = build_app()

runner = CliRunner()
# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward).
CALIB = Calib(R_rect=np.eye(3), Tr_velo_to_cam=np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]]))


def export(root: Path, sequence: str, out: Path, *options: str) -> Result:
    args = ["export-mcap", "--data", str(root), "--sequence", sequence, "--out", str(out), *options]
    return runner.invoke(app, args)


def scene_entities(path: Path) -> list[list[dict]]:
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[JsonDecoderFactory()])
        return [d["entities"] for _, _, _, d in reader.iter_decoded_messages(topics=["/labels/boxes"])]


@pytest.fixture()
def small_kitti(tmp_path: Path) -> Path:
    """A 3-frame KITTI root (sequence 0042) with one Car track, written by autolabel itself."""
    rng = np.random.default_rng(0)
    frames = [
        Frame(i, rng.uniform(1, 30, (200, 4)).astype(np.float32), timestamp=0.1 * i) for i in range(3)
    ]
    boxes = np.array([[8.0 + i, 1.0, -0.7, 1.7, 4.1, 1.5, 0.2] for i in range(3)])
    car = Track(7, "Car", np.array([0, 1, 2]), boxes)
    root = tmp_path / "kitti"
    write_kitti_sequence(root, "0042", frames, [car], CALIB)
    return root


def test_export_writes_the_sequence_and_its_ground_truth(small_kitti: Path, tmp_path: Path) -> None:
    out = tmp_path / "out" / "review.mcap"
    result = export(small_kitti, "0042", out)
    assert result.exit_code == 0, result.output
    assert f"wrote {out}: 3 frames on /lidar/points, 3 boxes of 1 tracks" in result.output
    expected = read_kitti_sequence(small_kitti, "0042")
    read = read_mcap_frames(out)
    for written, got in zip(expected.sequence, read.frames, strict=True):
        np.testing.assert_array_equal(got.points, written.points)
    entities = scene_entities(out)
    assert [[e["id"] for e in frame] for frame in entities] == [["track-7"]] * 3
    centres = [frame[0]["cubes"][0]["pose"]["position"]["x"] for frame in entities]
    np.testing.assert_allclose(centres, expected.tracks[0].boxes[:, 0])


def test_labels_option_draws_that_file_instead(small_kitti: Path, tmp_path: Path) -> None:
    labels = tmp_path / "predictions.txt"
    line = "1 5 Pedestrian 0 0 0 0 0 0 0 1.8 0.6 0.9 -1.0 1.0 9.0 0.0 0.75\n"
    labels.write_text(line)
    out = tmp_path / "review.mcap"
    result = export(small_kitti, "0042", out, "--labels", str(labels))
    assert result.exit_code == 0, result.output
    entities = scene_entities(out)
    assert [len(frame) for frame in entities] == [0, 1, 0]
    metadata = {kv["key"]: kv["value"] for kv in entities[1][0]["metadata"]}
    assert metadata == {"track_id": "5", "category": "Pedestrian", "source": "ground_truth", "score": "0.75"}


def test_export_of_the_real_kitti_sequence(kitti_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "0000.mcap"
    result = export(kitti_root, "0000", out)
    assert result.exit_code == 0, result.output
    expected = read_kitti_sequence(kitti_root, "0000")
    boxes = sum(len(t) for t in expected.tracks)
    assert f"{len(expected.sequence)} frames on /lidar/points, {boxes} boxes" in result.output
    assert sum(len(frame) for frame in scene_entities(out)) == boxes
    assert read_mcap_frames(out).messages == len(expected.sequence)


def test_bad_kitti_input_exits_2_naming_the_file(small_kitti: Path, tmp_path: Path) -> None:
    out = tmp_path / "review.mcap"
    result = export(small_kitti, "9999", out)
    assert result.exit_code == 2
    assert f"error: {small_kitti}: no KITTI sequence '9999'" in result.output
    bad = tmp_path / "bad.txt"
    bad.write_text("0 1 Car 0 0 0 0 0 0 0 1.5 1.6 3.9 0 1 8\n")  # 16 columns
    result = export(small_kitti, "0042", out, "--labels", str(bad))
    assert result.exit_code == 2
    assert f"error: {bad}:1: expected 17 or 18 columns" in result.output
    assert not out.exists()


def test_inspect_mcap_reports_the_real_recording(mcap_dir: Path) -> None:
    result = runner.invoke(app, ["inspect-mcap", str(mcap_dir / "ouster-os1-64-ros2.mcap")])
    assert result.exit_code == 0, result.output
    assert "* /os1_cloud_node/points  sensor_msgs/msg/PointCloud2  2 messages" in result.output
    assert "262144 points, 91525 kept, 170619 dropped at (0, 0, 0), 0 dropped non-finite" in result.output


def test_bad_mcap_input_exits_2_naming_the_file(tmp_path: Path) -> None:
    no_clouds = tmp_path / "imu.mcap"
    with open(no_clouds, "wb") as stream:
        writer = McapWriter(stream)
        writer.start()
        schema = writer.register_schema("sensor_msgs/Imu", "jsonschema", b"{}")
        channel = writer.register_channel("/imu", "json", schema)
        writer.add_message(channel, log_time=1, data=json.dumps({}).encode(), publish_time=1)
        writer.finish()
    result = runner.invoke(app, ["inspect-mcap", str(no_clouds)])
    assert result.exit_code == 2
    assert f"error: {no_clouds}: no point-cloud topic" in result.output
    not_mcap = tmp_path / "notes.mcap"
    shutil.copy(Path(__file__), not_mcap)
    result = runner.invoke(app, ["inspect-mcap", str(not_mcap)])
    assert result.exit_code == 2
    assert f"error: {not_mcap}: not a readable MCAP file" in result.output
