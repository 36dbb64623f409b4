"""The review queue query: lowest scores first, corrected tracks left out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autolabel.data.types import Track
from storage.connection import connect
from storage.corrections import write_correction
from storage.ingest import ingest_sources
from storage.layout import open_store
from storage.review_queue import review_queue
from storage.tracks import read_tracks, write_tracks
from tests.storage.samples import random_frame, synthetic_source


def scored(track_id: int, frames: list[int], scores: list[float]) -> Track:
    boxes = np.tile([1.0, 2, 3, 1.5, 4, 1.6, 0], (len(frames), 1))
    return Track(track_id, "Car", np.array(frames), boxes, scores=np.array(scores))


def test_frames_by_lowest_score_without_reviewed_tracks(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    source = synthetic_source("s", [random_frame(i, 5) for i in range(4)])
    ingest_sources(store, "d", "synthetic", Path("/s"), [source], progress=False)
    tracks = [scored(1, [0, 1, 2], [0.9, 0.2, 0.5]), scored(2, [1, 3], [0.4, 0.1])]
    write_tracks(store, "d", "s", tracks, "r1", source="auto")
    rows = review_queue(connect(store), 10)
    assert [(r.frame, r.min_score, r.num_boxes, r.lowest_track_id) for r in rows] == [
        (3, 0.1, 1, 2), (1, 0.2, 2, 1), (2, 0.5, 1, 1), (0, 0.9, 1, 1)
    ]  # fmt: skip
    assert rows[1].mean_score == pytest.approx(0.3)
    assert rows[0].lowest_unit == "run-r1"
    assert len(review_queue(connect(store), 2)) == 2
    assert review_queue(connect(store), 10, "d", "other") == []
    stored = read_tracks(connect(store), "d", "s", run_id="r1")[1]  # track 2, with its provenance
    write_correction(store, "d", "s", stored, "run-r1", np.zeros(0, int), np.zeros((0, 7)), reviewer="x")
    rows = review_queue(connect(store), 10, "d", "s")
    assert [(r.frame, r.min_score, r.num_boxes) for r in rows] == [(1, 0.2, 1), (2, 0.5, 1), (0, 0.9, 1)]


def test_a_partly_reviewed_correction_leaves_the_queue_with_its_scored_boxes(tmp_path: Path) -> None:
    """The boxes a person left alone keep their scores in the correction, but the corrected track is off the queue."""
    store = open_store(tmp_path)
    source = synthetic_source("s", [random_frame(i, 5) for i in range(4)])
    ingest_sources(store, "d", "synthetic", Path("/s"), [source], progress=False)
    write_tracks(store, "d", "s", [scored(1, [0, 1, 2], [0.9, 0.2, 0.5]), scored(2, [3], [0.7])], "r1", source="auto")
    stored = read_tracks(connect(store), "d", "s", run_id="r1")[0]
    write_correction(store, "d", "s", stored, "run-r1", stored.frames, stored.boxes, reviewer="x",
                     reviewed=np.array([False, True, False]))  # fmt: skip
    assert [(r.frame, r.min_score, r.lowest_track_id) for r in review_queue(connect(store), 10)] == [(3, 0.7, 2)]
