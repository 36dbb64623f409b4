"""Argoverse 2 log reader: the real log's sweeps and cuboids, the yaw conversion, and bad input."""

from __future__ import annotations

import os
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.feather as feather
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from autolabel.data.av2 import (
    AV2_CATEGORIES,
    AV2_CHANNELS,
    list_av2_logs,
    quaternion_matrix,
    quaternion_yaw,
    read_av2_log,
)
from autolabel.errors import InputError
from autolabel.geometry import points_in_box, wrap_angle

SWEEPS_NS = (315966265259836000, 315966265360032000)
POINTS_PER_SWEEP = (99229, 99466)
BOXES_PER_SWEEP = 81
PRODUCT_CATEGORIES = {"Car": 44, "Pedestrian": 15, "Misc": 19, "Truck": 2, "Van": 1}
AV2_COUNTS = {
    "REGULAR_VEHICLE": 44, "PEDESTRIAN": 15, "BICYCLE": 7, "BOLLARD": 7, "MOTORCYCLE": 3, "BOX_TRUCK": 1,
    "CONSTRUCTION_CONE": 1, "STROLLER": 1, "TRUCK_CAB": 1, "VEHICULAR_TRAILER": 1,
}  # fmt: skip


def copy_log(log: Path, target: Path) -> Path:
    """A writable copy of ``log`` (the shared data is read-only)."""
    for path in log.rglob("*"):
        if path.is_file():
            (target / path.relative_to(log).parent).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, target / path.relative_to(log))
    return target


def sweep(log: Path, index: int) -> Path:
    return log / "sensors" / "lidar" / f"{SWEEPS_NS[index]}.feather"


def test_the_real_log_reads_two_sweeps_in_the_ego_frame(av2_log: Path) -> None:
    log = read_av2_log(av2_log)
    assert log.sequence.name == av2_log.name
    assert [len(f.points) for f in log.sequence] == list(POINTS_PER_SWEEP)
    assert log.sweep_timestamps_ns.tolist() == list(SWEEPS_NS)
    for i, frame in enumerate(log.sequence):
        assert frame.index == i and frame.points.dtype == np.float32 and frame.points.shape[1] == 4
        raw = feather.read_table(sweep(av2_log, i))
        columns = [raw.column(c).to_numpy().astype(np.float32) for c in AV2_CHANNELS]
        np.testing.assert_array_equal(frame.points, np.column_stack(columns))
        assert frame.timestamp == pytest.approx(SWEEPS_NS[i] * 1e-9, abs=1e-6)
        rotation = frame.pose[:3, :3]
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-9)
    assert log.sequence.frames[1].timestamp - log.sequence.frames[0].timestamp == pytest.approx(0.100196, abs=1e-6)
    assert list_av2_logs(av2_log.parent) == [av2_log] and list_av2_logs(av2_log) == [av2_log]


def test_81_boxes_on_each_sweep_with_the_same_tracks(av2_log: Path) -> None:
    log = read_av2_log(av2_log)
    assert len(log.tracks) == BOXES_PER_SWEEP
    for frame in (0, 1):
        assert sum(t.box_at(frame) is not None for t in log.tracks) == BOXES_PER_SWEEP
    assert all(t.frames.tolist() == [0, 1] for t in log.tracks)
    # track_id: the uuid's rank among every distinct uuid of annotations.feather.
    every_uuid = sorted(set(feather.read_table(av2_log / "annotations.feather").column("track_uuid").to_pylist()))
    assert len(every_uuid) == 114
    assert {t.track_id: every_uuid[t.track_id] for t in log.tracks} == log.track_uuids
    assert len(set(log.track_uuids.values())) == BOXES_PER_SWEEP


def test_boxes_are_the_cuboids_and_hold_their_interior_points(av2_log: Path) -> None:
    log = read_av2_log(av2_log)
    rows = feather.read_table(av2_log / "annotations.feather").to_pylist()
    by_key = {(r["timestamp_ns"], r["track_uuid"]): r for r in rows}
    for frame in log.sequence:
        for track in log.tracks:
            row = by_key[(SWEEPS_NS[frame.index], log.track_uuids[track.track_id])]
            box = track.box_at(frame.index)
            yaw = 2 * np.arctan2(row["qz"], row["qw"])  # the cuboids are yaw-only (qx = qy = 0)
            expected = [row["tx_m"], row["ty_m"], row["tz_m"], row["width_m"], row["length_m"], row["height_m"]]
            np.testing.assert_allclose(box[:6], expected)
            assert wrap_angle(box[6] - yaw) == pytest.approx(0, abs=1e-12)
            # The sweep's points inside each box are exactly the annotation's num_interior_pts.
            inside = int(points_in_box(frame.xyz, box).sum())
            assert inside == row["num_interior_pts"] == track.extras["num_interior_pts"][frame.index]
            if row["num_interior_pts"] > 0:
                assert inside > 0


def test_category_mapping_counts(av2_log: Path) -> None:
    log = read_av2_log(av2_log)
    assert Counter(t.category for t in log.tracks) == PRODUCT_CATEGORIES
    assert Counter(log.av2_categories.values()) == AV2_COUNTS
    pairs = Counter((log.av2_categories[t.track_id], t.category) for t in log.tracks)
    assert pairs[("REGULAR_VEHICLE", "Car")] == 44 and pairs[("BOX_TRUCK", "Van")] == 1
    assert pairs[("BICYCLE", "Misc")] == 7 and pairs[("TRUCK_CAB", "Truck")] == 1
    for track in log.tracks:
        codes = track.extras["av2_category"]
        assert {AV2_CATEGORIES[int(c)] for c in codes} == {log.av2_categories[track.track_id]}


angles = st.floats(-np.pi, np.pi, allow_nan=False)


@given(yaw=angles, scale=st.floats(0.1, 10.0), flip=st.booleans())
def test_yaw_of_a_yaw_only_quaternion_is_its_angle(yaw: float, scale: float, flip: bool) -> None:
    q = scale * (-1 if flip else 1) * np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    assert wrap_angle(quaternion_yaw(*q) - yaw) == pytest.approx(0, abs=1e-9)
    heading = quaternion_matrix(*q) @ [1.0, 0.0, 0.0]
    assert wrap_angle(np.arctan2(heading[1], heading[0]) - yaw) == pytest.approx(0, abs=1e-9)


@given(q=st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(lambda v: np.dot(v, v) > 0.01))
def test_yaw_is_the_rotation_matrix_heading(q: list[float]) -> None:
    rotation = quaternion_matrix(*q)
    assume(np.hypot(rotation[0, 0], rotation[1, 0]) > 1e-3)  # the heading is undefined pointing along z
    assert wrap_angle(quaternion_yaw(*q) - np.arctan2(rotation[1, 0], rotation[0, 0])) == pytest.approx(
        0, abs=1e-9
    )


def _raises_naming(log: Path, path: Path, match: str) -> InputError:
    with pytest.raises(InputError, match=match) as caught:
        read_av2_log(log)
    assert caught.value.path == str(path)
    assert "\n" not in str(caught.value)
    return caught.value


def test_a_missing_annotation_column(av2_log: Path, tmp_path: Path) -> None:
    log = copy_log(av2_log, tmp_path / "log")
    path = log / "annotations.feather"
    feather.write_feather(feather.read_table(path).drop_columns(["qz"]), path, compression="lz4")
    _raises_naming(log, path, "annotations lacks column.s. qz")


def test_a_missing_sweep_column(av2_log: Path, tmp_path: Path) -> None:
    log = copy_log(av2_log, tmp_path / "log")
    path = sweep(log, 1)
    feather.write_feather(feather.read_table(path).drop_columns(["z"]), path, compression="lz4")
    _raises_naming(log, path, "LiDAR sweep lacks column.s. z ")


def test_a_truncated_sweep(av2_log: Path, tmp_path: Path) -> None:
    log = copy_log(av2_log, tmp_path / "log")
    path = sweep(log, 0)
    os.truncate(path, path.stat().st_size // 2)
    _raises_naming(log, path, "cannot read LiDAR sweep as a feather")


def test_a_sweep_without_annotations(av2_log: Path, tmp_path: Path) -> None:
    log = copy_log(av2_log, tmp_path / "log")
    extra = log / "sensors" / "lidar" / "315966265460000000.feather"
    shutil.copyfile(sweep(log, 1), extra)
    error = _raises_naming(log, log / "annotations.feather", "no cuboid at the timestamp of sweep")
    assert str(extra) in str(error)


def test_missing_annotations(av2_log: Path, tmp_path: Path) -> None:
    log = copy_log(av2_log, tmp_path / "log")
    (log / "annotations.feather").unlink()
    _raises_naming(log, log / "annotations.feather", "missing annotations file")


def test_an_unknown_category_and_a_sweep_name(av2_log: Path, tmp_path: Path) -> None:
    log = copy_log(av2_log, tmp_path / "log")
    path = log / "annotations.feather"
    table = feather.read_table(path)
    kinds = ["SPACESHIP" if k == "BOLLARD" else k for k in table.column("category").to_pylist()]
    table = table.set_column(table.schema.get_field_index("category"), "category", [kinds])
    feather.write_feather(table, path, compression="lz4")
    _raises_naming(log, path, "unknown category 'SPACESHIP'")
    bad_name = log / "sensors" / "lidar" / "first.feather"
    shutil.copyfile(sweep(log, 0), bad_name)
    _raises_naming(log, bad_name, "not a timestamp")
