"""Queries about one sequence read only its own folder, and agree with the store-wide views."""

from __future__ import annotations

from pathlib import Path

import duckdb
import numpy as np
import pytest

from autolabel.data.types import Track
from storage.connection import connect
from storage.corrections import write_correction
from storage.datasets import get_sequence
from storage.ingest import ingest_sources
from storage.layout import MissingFromStore, Store, open_store
from storage.review_queue import review_queue
from storage.sequence_files import healthy_units, sequence_table_files
from storage.tracks import read_tracks, write_tracks
from tests.storage.samples import random_frame, synthetic_source


def _scored(track_id: int, scores: list[float], category: str = "Car") -> Track:
    frames = np.arange(len(scores))
    return Track(track_id, category, frames, np.tile([1.0, 2, 3, 1.5, 4, 1.6, 0], (len(scores), 1)), np.array(scores))


@pytest.fixture
def store(tmp_path: Path) -> Store:
    """Two datasets, three sequences of 3 frames, each with a run of scored tracks."""
    store = open_store(tmp_path / "store")
    for dataset, names in (("a", ["s", "t"]), ("b", ["s"])):
        sources = [synthetic_source(name, [random_frame(i, 4) for i in range(3)]) for name in names]
        ingest_sources(store, dataset, "synthetic", Path("/x"), sources, progress=False)
        for offset, name in enumerate(names):
            tracks = [_scored(1, [0.5 + offset / 10, 0.3, 0.8]), _scored(2, [0.6, 0.7, 0.1], "Pedestrian")]
            write_tracks(store, dataset, name, tracks, f"r-{dataset}", source="auto")
    return store


def test_files_are_those_of_the_sequence_folder_only(store: Store) -> None:
    files = sequence_table_files(store, "boxes", "a", "s")
    assert files == [
        store.unit_dir("a", "s", "ingest") / "boxes.parquet",
        store.unit_dir("a", "s", "run-r-a") / "boxes.parquet",
    ]
    ingest_row = store.unit_dir("a", "s", "ingest") / "sequence.parquet"
    assert sequence_table_files(store, "sequences", "a", "s") == [ingest_row]
    assert sequence_table_files(store, "boxes", "a", "nope") == []


def test_scoped_queries_need_no_store_wide_view(store: Store) -> None:
    bare = duckdb.connect(":memory:")  # no views: only the sequence's own files can be read
    assert [r.frame for r in review_queue(bare, 50, "b", "s", store=store)] == [2, 1, 0]
    assert get_sequence(bare, store, "a", "t").num_frames == 3


def test_scoped_queries_equal_the_views(store: Store) -> None:
    conn = connect(store)
    whole = review_queue(conn, 50, "a", "s")
    scoped = review_queue(conn, 50, "a", "s", store=store)
    assert [(r.dataset, r.sequence, r.frame, r.min_score, r.lowest_track_id) for r in scoped] == [
        ("a", "s", 2, 0.1, 2), ("a", "s", 1, 0.3, 1), ("a", "s", 0, 0.5, 1)
    ]  # fmt: skip
    assert scoped == whole
    assert review_queue(conn, 50, "a", "s", category="Pedestrian", store=store) == review_queue(
        conn, 50, "a", "s", category="Pedestrian"
    )
    assert [r.frame for r in review_queue(conn, 50, "a", "s", category="Pedestrian", store=store)] == [2, 0, 1]
    assert review_queue(conn, 50, "a", "nope", store=store) == []
    info = get_sequence(conn, store, "b", "s")
    assert (info.dataset, info.name, info.num_frames, info.num_points) == ("b", "s", 3, 12)
    with pytest.raises(MissingFromStore):
        get_sequence(conn, store, "b", "t")


def test_a_correction_takes_its_track_off_the_scoped_queue(store: Store) -> None:
    conn = connect(store)
    stored = read_tracks(conn, "a", "t", run_id="r-a")[1]  # track 2
    write_correction(store, "a", "t", stored, "run-r-a", np.zeros(0, int), np.zeros((0, 7)), reviewer="x")
    rows = review_queue(conn, 50, "a", "t", store=store)
    assert [(r.frame, r.min_score, r.lowest_track_id) for r in rows] == [(1, 0.3, 1), (0, 0.6, 1), (2, 0.8, 1)]


def test_a_damaged_unit_of_the_sequence_is_left_out(store: Store) -> None:
    boxes = store.unit_dir("a", "s", "run-r-a") / "boxes.parquet"
    boxes.write_bytes(boxes.read_bytes()[:40])  # truncated
    assert [unit.unit for unit in healthy_units(store, "a", "s")] == ["ingest"]
    assert review_queue(connect(store), 50, "a", "s", store=store) == []
    assert len(review_queue(connect(store), 50, "a", "t", store=store)) == 3
