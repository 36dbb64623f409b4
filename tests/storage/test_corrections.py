"""Corrections: a review unit with the corrected track, its provenance and who reviewed it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from storage.connection import connect
from storage.corrections import is_review_unit, read_corrections, write_correction
from storage.ingest import ingest_sources
from storage.layout import MissingFromStore, Store, open_store
from storage.sequence_snapshot import load_snapshot
from storage.tracks import read_tracks, write_tracks
from tests.storage.samples import random_frame, random_track, synthetic_source


@pytest.fixture()
def store(tmp_path: Path) -> Store:
    store = open_store(tmp_path / "store")
    ingest_sources(
        store,
        "d",
        "synthetic",
        Path("/s"),
        [synthetic_source("s", [random_frame(i, 10) for i in range(6)])],
        progress=False,
    )
    write_tracks(store, "d", "s", [random_track(3, [0, 1, 2], scored=True)], "r1", source="auto", model_id="m")
    return store


def test_correction_becomes_a_human_reviewed_track(store: Store) -> None:
    original = read_tracks(connect(store), "d", "s", run_id="r1")[0]
    boxes = np.array([[1.0, 2, 3, 1.5, 4.0, 1.6, 0.1], [1.5, 2, 3, 1.5, 4.0, 1.6, 0.1]])
    correction = write_correction(
        store, "d", "s", original, "run-r1", np.array([0, 2]), boxes, reviewer="alice", comment="ok"
    )
    assert is_review_unit(correction.unit)
    reviewed = read_tracks(connect(store), "d", "s", source="human_reviewed")
    assert len(reviewed) == 1
    track = reviewed[0]
    assert (track.track_id, track.run_id, track.model_id, track.category) == (3, "r1", "m", "Car")
    np.testing.assert_array_equal(track.frames, [0, 2])
    np.testing.assert_array_equal(track.boxes, boxes)
    assert track.scores is None
    stored = next(s for s in load_snapshot(store, "d", "s").tracks if s.unit == correction.unit)
    assert stored.review is not None
    assert (stored.review.reviewer, stored.review.corrects_unit, stored.review.corrects_track_id) == (
        "alice",
        "run-r1",
        3,
    )
    assert stored.review.comment == "ok"


@pytest.mark.parametrize(
    ("frames", "boxes", "message"),
    [
        ([0, 9], np.ones((2, 7)), "frames must lie"),
        ([0], np.array([[0, 0, 0, 1, 1, 1, np.nan]]), "finite"),
        ([0], np.array([[0, 0, 0, 0, 1, 1, 0.0]]), "positive"),
        ([2, 1], np.ones((2, 7)), "increasing"),
    ],
)
def test_bad_corrections_write_nothing(store: Store, frames: list[int], boxes: np.ndarray, message: str) -> None:
    original = read_tracks(connect(store), "d", "s", run_id="r1")[0]
    with pytest.raises(ValueError, match=message):
        write_correction(store, "d", "s", original, "run-r1", np.array(frames), boxes, reviewer="bob")
    assert not list(store.sequence_dir("d", "s").glob("unit=review-*"))
    assert list(store.staging_dir.iterdir()) == []


def test_boxes_a_person_left_alone_keep_their_scores_and_the_reviewed_one_is_stored_without(store: Store) -> None:
    original = read_tracks(connect(store), "d", "s", run_id="r1")[0]  # frames 0, 1, 2, scored
    boxes = original.boxes.copy()
    boxes[1, 0] += 0.4  # the one box a person moved
    boxes[2, 0] += 5e-7  # as the API sends it back: rounded to 1e-6
    write_correction(store, "d", "s", original, "run-r1", original.frames, boxes, reviewer="alice",
                     reviewed=np.array([False, True, False]))  # fmt: skip
    [track] = read_corrections(connect(store), "d", "s")
    assert np.isnan(track.scores[1])
    np.testing.assert_array_equal(track.scores[[0, 2]], original.scores[[0, 2]])
    [unit] = store.sequence_dir("d", "s").glob("unit=review-*")
    assert pq.read_table(unit / "boxes.parquet").column("score").null_count == 1  # a null, not a NaN


@pytest.mark.parametrize(
    ("frames", "moved", "reviewed", "message"),
    [
        ([0, 1], 0.0, [True], "one flag per box"),
        ([0, 1], 0.01, [True, False], "frame 1 is marked not reviewed"),
        ([0, 3], 0.0, [True, False], "frame 3 is marked not reviewed"),  # the track has no box in frame 3
    ],
)
def test_a_box_marked_unreviewed_must_be_the_tracks_own(
    store: Store, frames: list[int], moved: float, reviewed: list[bool], message: str
) -> None:
    original = read_tracks(connect(store), "d", "s", run_id="r1")[0]
    boxes = np.stack([original.boxes[0], original.boxes[1] + moved])
    with pytest.raises(ValueError, match=message):
        write_correction(store, "d", "s", original, "run-r1", np.array(frames), boxes, reviewer="bob",
                         reviewed=np.array(reviewed))  # fmt: skip
    assert not list(store.sequence_dir("d", "s").glob("unit=review-*"))


def test_correction_of_a_sequence_not_ingested(store: Store) -> None:
    original = read_tracks(connect(store), "d", "s", run_id="r1")[0]
    with pytest.raises(MissingFromStore):
        write_correction(store, "d", "t", original, "run-r1", np.zeros(0, int), np.zeros((0, 7)), reviewer="x")


def test_read_corrections_gives_the_latest_correction_of_each_object_and_no_imported_first_boxes(
    store: Store,
) -> None:
    # An import's first boxes are human-reviewed too, but they are not corrections.
    write_tracks(store, "d", "s", [random_track(7, [0])], "k.init", source="human_reviewed")
    write_tracks(store, "d", "s", [random_track(3, [0, 1, 2], scored=True)], "r2", source="auto", model_id="m")
    first, second = read_tracks(connect(store), "d", "s", source="auto")
    box = np.array([[1.0, 2, 3, 1.5, 4.0, 1.6, 0.1]])
    write_correction(store, "d", "s", first, "run-r1", np.array([0]), box, reviewer="alice")
    assert [(t.track_id, t.run_id) for t in read_corrections(connect(store), "d", "s")] == [(3, "r1")]
    later = write_correction(store, "d", "s", second, "run-r2", np.array([1]), box + 1, reviewer="bob")
    [latest] = read_corrections(connect(store), "d", "s")
    assert (latest.run_id, latest.source) == ("r2", "human_reviewed") and latest.frames.tolist() == [1]
    np.testing.assert_array_equal(latest.boxes, later.track.boxes)
    assert len(read_tracks(connect(store), "d", "s", source="human_reviewed")) == 3  # all kept, one read
