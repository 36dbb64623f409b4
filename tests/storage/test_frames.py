"""Frames: written through an ingest unit, read back one at a time."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from autolabel.data.types import Frame
from storage.connection import connect
from storage.frames import FramesWriter, read_frame, read_sequence
from storage.ingest import ingest_sources
from storage.layout import INGEST_UNIT, POINTS_FILE, MissingFromStore, Store, open_store
from tests.storage.samples import random_frame, synthetic_source


@pytest.fixture
def store(tmp_path: Path) -> Store:
    return open_store(tmp_path / "store")


def test_frames_round_trip_exactly(store: Store) -> None:
    pose = np.arange(16, dtype=np.float64).reshape(4, 4)
    frames = [random_frame(0, 500), random_frame(1, 0), random_frame(2, 1234)]
    frames[1] = Frame(index=1, points=np.zeros((0, 4), np.float32), timestamp=0.1, missing=True)
    frames[2] = Frame(index=2, points=frames[2].points, timestamp=0.25, pose=pose)
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames)], progress=False)

    for original in frames:
        back = read_frame(store, "d", "s", original.index)
        np.testing.assert_array_equal(back.points, original.points)
        assert back.points.dtype == np.float32 and back.points.flags.writeable
        assert back.timestamp == original.timestamp
        assert back.missing == original.missing
    assert read_frame(store, "d", "s", 0).pose is None
    np.testing.assert_array_equal(read_frame(store, "d", "s", 2).pose, pose)


def test_nonfinite_points_are_dropped_and_counted(store: Store) -> None:
    points = random_frame(0, 100).points
    points[[3, 50], 0] = np.nan
    points[7, 2] = np.inf
    points[9, 3] = -np.inf  # a non-finite extra channel poisons the point as well
    summary = ingest_sources(
        store, "d", "synthetic", Path("/x"), [synthetic_source("s", [Frame(0, points, 0.0)])], progress=False
    )
    assert summary.sequences[0].dropped_nonfinite == 4
    back = read_frame(store, "d", "s", 0).points
    finite = np.isfinite(points).all(axis=1)
    np.testing.assert_array_equal(back, points[finite])
    row = connect(store).execute("SELECT num_points, dropped_nonfinite FROM frames").fetchone()
    assert row == (96, 4)


def test_empty_sweep_is_recorded_as_empty_not_missing(store: Store) -> None:
    frames = [random_frame(0, 10), Frame(1, np.zeros((0, 4), np.float32), 0.1)]
    summary = ingest_sources(
        store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames)], progress=False
    )
    assert summary.sequences[0].empty_frames == (1,)
    assert summary.sequences[0].missing_frames == ()
    back = read_frame(store, "d", "s", 1)
    assert back.points.shape == (0, 4) and not back.missing


def test_frames_must_come_in_index_order(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="frame index 1 where frame 0"), FramesWriter(tmp_path) as writer:
        writer.add(random_frame(1, 10))


def test_reading_a_frame_reads_only_its_bytes(store: Store) -> None:
    frames = [random_frame(i, 1000) for i in range(3)]
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames)], progress=False)
    points_file = store.unit_dir("d", "s", INGEST_UNIT) / POINTS_FILE
    # Grow the points file to 64 GiB (sparse): a reader that loaded the sequence could not cope.
    os.truncate(points_file, 64 << 30)
    np.testing.assert_array_equal(read_frame(store, "d", "s", 1).points, frames[1].points)


def test_unknown_sequence_and_frame(store: Store) -> None:
    ingest_sources(
        store, "d", "synthetic", Path("/x"), [synthetic_source("s", [random_frame(0, 5)])], progress=False
    )
    with pytest.raises(MissingFromStore, match="d/nope"):
        read_frame(store, "d", "nope", 0)
    with pytest.raises(IndexError):
        read_frame(store, "d", "s", 1)


def test_read_sequence_is_lazy_and_indexable(store: Store) -> None:
    frames = [random_frame(i, 20 + i, channels=3) for i in range(5)]
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames)], progress=False)
    sequence = read_sequence(store, "d", "s")
    assert sequence.name == "s" and len(sequence) == 5
    assert sequence.frames[-1].index == 4
    assert [f.points.shape for f in sequence] == [(20 + i, 3) for i in range(5)]
