"""Ingesting MCAP recordings: the real Ouster files and files with bad or awkward clouds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autolabel.data.mcap_reader import read_mcap_frames
from autolabel.errors import InputError
from storage.connection import connect
from storage.datasets import get_sequence
from storage.frames import read_frame
from storage.ingest import ingest_mcap
from storage.layout import Store, open_store
from tests.storage.samples import (
    assert_store_empty,
    cloud_message,
    committed_units,
    write_json_only_mcap,
    write_ros2_mcap,
)

OUSTER_POINTS_PER_CLOUD = 64 * 2048


@pytest.fixture
def store(tmp_path: Path) -> Store:
    return open_store(tmp_path / "store")


def test_the_real_ouster_recordings(store: Store, mcap_dir: Path) -> None:
    summary = ingest_mcap(store, mcap_dir, "ouster", progress=False)
    assert [s.sequence for s in summary.sequences] == ["ouster-os1-64-ros1", "ouster-os1-64-ros2"]
    conn = connect(store)
    for s in summary.sequences:
        assert s.num_frames == 2 and s.missing_frames == ()
        # Every raw point is either stored or counted as dropped (about 65 % have no return).
        assert s.num_points + s.dropped_zero + s.dropped_nonfinite == 2 * OUSTER_POINTS_PER_CLOUD
        assert 0.6 < s.dropped_zero / (2 * OUSTER_POINTS_PER_CLOUD) < 0.7
        info = get_sequence(conn, store, "ouster", s.sequence)
        assert info.source_topic == "/os1_cloud_node/points"
        assert info.channels == ("x", "y", "z", "intensity")
    reference = read_mcap_frames(mcap_dir / "ouster-os1-64-ros2.mcap")
    for i, frame in enumerate(reference.frames):
        stored = read_frame(store, "ouster", "ouster-os1-64-ros2", i)
        np.testing.assert_array_equal(stored.points, frame.points)
        assert stored.timestamp == frame.timestamp
    ros1 = read_frame(store, "ouster", "ouster-os1-64-ros1", 1).points
    np.testing.assert_array_equal(ros1, read_frame(store, "ouster", "ouster-os1-64-ros2", 1).points)


def test_nan_and_empty_clouds_are_counted(store: Store, tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-20, 20, (50, 4)).astype(np.float32)
    points[[1, 2, 3], 2] = np.nan
    path = write_ros2_mcap(tmp_path / "drive.mcap", [cloud_message(points), cloud_message(np.zeros((0, 4)))])
    summary = ingest_mcap(store, path, "d", progress=False)
    (sequence,) = summary.sequences
    assert sequence.sequence == "drive"
    assert sequence.dropped_nonfinite == 3
    assert sequence.empty_frames == (1,)
    np.testing.assert_array_equal(
        read_frame(store, "d", "drive", 0).points, np.delete(points, [1, 2, 3], axis=0)
    )
    # The reader counts non-finite points per file only, so the per-frame count is unknown (NULL).
    assert connect(store).execute("SELECT dropped_nonfinite FROM frames").fetchall() == [(None,), (None,)]


def test_an_mcap_without_point_clouds_is_refused(store: Store, tmp_path: Path) -> None:
    path = write_json_only_mcap(tmp_path / "status.mcap")
    with pytest.raises(InputError, match="no point-cloud topic") as caught:
        ingest_mcap(store, path, "d", progress=False)
    assert caught.value.path == str(path)
    assert_store_empty(store)


def test_a_cloud_without_z_is_refused(store: Store, tmp_path: Path) -> None:
    flat = cloud_message(np.ones((5, 3)), fields=("x", "y", "intensity"))
    path = write_ros2_mcap(tmp_path / "flat.mcap", [flat])
    with pytest.raises(InputError, match="z") as caught:
        ingest_mcap(store, path, "d", progress=False)
    assert caught.value.path == str(path)
    assert_store_empty(store)


def test_one_bad_file_in_a_folder_means_nothing_is_added(store: Store, tmp_path: Path) -> None:
    folder = tmp_path / "recordings"
    folder.mkdir()
    write_ros2_mcap(folder / "a.mcap", [cloud_message(np.ones((5, 4)))])
    write_json_only_mcap(folder / "b.mcap")
    with pytest.raises(InputError, match="b.mcap"):
        ingest_mcap(store, folder, "d", progress=False)
    assert_store_empty(store)


def test_sequence_names(store: Store, tmp_path: Path) -> None:
    path = write_ros2_mcap(tmp_path / "my drive.mcap", [cloud_message(np.ones((5, 4)))])
    with pytest.raises(InputError, match="name the sequence"):
        ingest_mcap(store, path, "d", progress=False)
    summary = ingest_mcap(store, path, "d", sequence="drive-1", progress=False)
    assert summary.sequences[0].sequence == "drive-1"
    again = ingest_mcap(store, path, "d", sequence="drive-1", progress=False)
    assert again.sequences[0].status == "unchanged"
    assert committed_units(store) == ["d/drive-1/ingest"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no .mcap files"):
        ingest_mcap(store, tmp_path / "empty", "d", progress=False)
