"""The compacted store index: /datasets and the review queue answer as the views do, index or not."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from autolabel.data.types import Track
from storage.connection import connect
from storage.corrections import write_correction
from storage.datasets import list_datasets
from storage.ingest import ingest_sources
from storage.layout import Store, open_store
from storage.review_queue import _indexed_queue, review_queue
from storage.store_check import check_store, quarantine
from storage.store_compaction import compact
from storage.store_index import INDEX_FILES, freshness, index_dir, load_index, sequence_folders
from storage.tracks import read_tracks, write_tracks
from tests.storage.samples import random_frame, synthetic_source

FRAMES = 6


def scored(track_id: int, seed: int, category: str = "Car") -> Track:
    """A scored track with a box in every frame; scores drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    boxes = np.tile([1.0, 2, 3, 1.5, 4, 1.6, 0], (FRAMES, 1))
    return Track(track_id, category, np.arange(FRAMES), boxes, scores=rng.uniform(0, 1, FRAMES))


def ingest(store: Store, dataset: str, names: list[str]) -> None:
    sources = [synthetic_source(name, [random_frame(i, 3 + i) for i in range(FRAMES)], tag=name) for name in names]
    ingest_sources(store, dataset, "synthetic", Path(f"/{dataset}"), sources, progress=False)


def settle(store: Store) -> None:
    """Age every sequence folder's mtime, as if the store had been quiet for a minute."""
    past = time.time_ns() - 60 * 10**9
    for dataset, sequence in sequence_folders(store):
        os.utime(store.sequence_dir(dataset, sequence), ns=(past, past))


def correct_first_track(store: Store, dataset: str, sequence: str, run_id: str) -> None:
    stored = read_tracks(connect(store), dataset, sequence, run_id=run_id)[0]
    no_boxes = np.zeros(0, int), np.zeros((0, 7))
    write_correction(store, dataset, sequence, stored, f"run-{run_id}", *no_boxes, reviewer="x")


def answers(store: Store, with_index: bool) -> dict[str, object]:
    """Every store-wide answer, from the index (store given) or from the views alone."""
    conn, given = connect(store), store if with_index else None
    return {
        "datasets": list_datasets(conn, store=given),
        "queue": review_queue(conn, 1000, store=given),
        "top3": review_queue(conn, 3, store=given),
        "dataset": review_queue(conn, 1000, "b", store=given),
        "run": review_queue(conn, 1000, run_id="r2", store=given),
        "category": review_queue(conn, 1000, category="Van", store=given),
    }


def assert_same(store: Store) -> None:
    indexed, viewed = answers(store, True), answers(store, False)
    for name, rows in viewed.items():
        got = indexed[name]
        assert len(got) == len(rows), name
        for mine, theirs in zip(got, rows, strict=True):
            if hasattr(theirs, "mean_score"):  # a mean summed in another order: equal to the last bits
                assert mine.mean_score == pytest.approx(theirs.mean_score, rel=1e-12), name
                mine, theirs = vars(mine) | {"mean_score": 0}, vars(theirs) | {"mean_score": 0}
            assert mine == theirs, name


@pytest.fixture
def labelled(tmp_path: Path) -> Store:
    """Two datasets labelled by two runs (frames scored by both), one track corrected, settled."""
    store = open_store(tmp_path / "store")
    ingest(store, "a", ["s0", "s1", "s2"])
    ingest(store, "b", ["s0", "s1"])
    for i, (dataset, sequence) in enumerate(sorted(sequence_folders(store))):
        write_tracks(store, dataset, sequence, [scored(1, i), scored(2, 50 + i, "Van")], "r1", source="auto")
        if sequence != "s2":
            write_tracks(store, dataset, sequence, [scored(7, 100 + i)], "r2", source="pseudo")
    correct_first_track(store, "a", "s0", "r1")
    settle(store)
    return store


def test_index_answers_as_the_views_do_after_commits_and_quarantine(labelled: Store) -> None:
    store = labelled
    index, written = compact(store)
    assert written and all(indexed for _, indexed, _ in index.covered.values()) and len(index.covered) == 5
    assert freshness(store, index).live == [] and _indexed_queue(connect(store), store, 5, None, None) is not None
    assert_same(store)
    frames = pq.read_table(index.path("frames")).to_pylist()  # the whole queue, merged per frame, in order
    viewed = review_queue(connect(store), 1000)
    assert [(f["sequence"], f["frame"], f["min_score"], f["lowest_unit"]) for f in frames] == [
        (q.sequence, q.frame, q.min_score, q.lowest_unit) for q in viewed
    ]
    # after compaction: a new run, a correction, a new sequence, and a damaged unit moved aside
    write_tracks(store, "a", "s2", [scored(9, 7)], "r3", source="auto")
    correct_first_track(store, "b", "s1", "r2")
    ingest(store, "b", ["s9"])
    write_tracks(store, "b", "s9", [scored(3, 8)], "r2", source="auto")
    boxes = store.unit_dir("a", "s1", "run-r2") / "boxes.parquet"
    boxes.write_bytes(boxes.read_bytes()[:100])
    assert len(quarantine(store, check_store(store).problems)) == 1
    fresh = freshness(store, load_index(store))
    assert fresh.live == [("a", "s1"), ("a", "s2"), ("b", "s1"), ("b", "s9")]
    assert sorted(fresh.stale) == ["a/s1", "a/s2", "b/s1"]
    assert_same(store)
    viewed = answers(store, False)
    assert viewed["datasets"][1].num_sequences == 3  # the new sequence is counted at once
    assert any(row.lowest_unit == "run-r3" for row in viewed["queue"])
    assert not any(row.sequence == "s1" and row.lowest_unit == "run-r2" for row in viewed["run"])
    # compacting again reads only the four changed sequences and carries the fifth's rows over
    incremental, written = compact(store, settle_s=0.0)
    assert written and freshness(store, incremental).live == []
    assert_same(store)
    rebuilt, _ = compact(store, full=True, settle_s=0.0)
    # 10 scored run units but b/s1's r2 (its one track reviewed) hold unreviewed boxes: 9 x 6 frames
    for name, num_rows in (("sequences", 6), ("queue", 9 * FRAMES)):
        tables = [pq.read_table(generation.path(name)) for generation in (incremental, rebuilt)]
        rows = [table.sort_by([(column, "ascending") for column in table.column_names]) for table in tables]
        assert rows[0].equals(rows[1]) and rows[0].num_rows == num_rows, name


def test_a_damaged_unit_never_enters_the_index(labelled: Store) -> None:
    store = labelled
    tracks = store.unit_dir("b", "s0", "run-r1") / "tracks.parquet"
    tracks.write_bytes(tracks.read_bytes()[:50])
    index, _ = compact(store)
    assert index.covered[("b", "s0")][1:] == (False, True) and index.covered[("a", "s0")][1] is True
    assert ("b", "s0") in freshness(store, index).live  # read from its folder, damage left out there
    conn = connect(store)
    indexed = conn.execute(f"SELECT DISTINCT dataset || '/' || sequence FROM '{index.path('queue')}'").fetchall()
    assert ("b/s0",) not in indexed and ("a/s0",) in indexed
    assert_same(store)
    boxes = store.unit_dir("a", "s0", "run-r2") / "boxes.parquet"  # damaged in place: no folder changes
    boxes.write_bytes(boxes.read_bytes()[:100])
    assert compact(store)[1] is False  # only a full compaction finds it
    assert compact(store, full=True)[0].covered[("a", "s0")][1:] == (False, True)
    assert_same(store)


def test_compaction_is_idempotent_and_keeps_two_generations(labelled: Store) -> None:
    store = labelled
    first, written = compact(store)
    again, written_again = compact(store)
    assert (written, written_again, again.generation) == (True, False, first.generation)
    write_tracks(store, "a", "s2", [scored(9, 7)], "r3", source="auto")
    racy, written = compact(store)  # just changed: read live until it has settled
    assert written and racy.covered[("a", "s2")][1] is False
    assert compact(store, settle_s=0.0)[0].covered[("a", "s2")][1] is True
    files = sorted(os.listdir(index_dir(store)))
    assert len(files) == 2 * len(INDEX_FILES) and first.generation not in "".join(files)  # the two newest generations


def test_a_damaged_index_is_ignored_reported_and_replaced(labelled: Store, caplog: pytest.LogCaptureFixture) -> None:
    store = labelled
    index, _ = compact(store)
    queue = index.path("queue")
    queue.write_bytes(queue.read_bytes()[:-20])
    with caplog.at_level(logging.WARNING, logger="storage.store_index"):
        assert load_index(store) is None
        assert_same(store)
    assert "queue.parquet cannot be read" in caplog.text
    fresh, written = compact(store)
    assert written and fresh.generation != index.generation and load_index(store) == fresh
    pq.write_table(pa.table({"dataset": ["a"]}), fresh.path("sequences"))  # readable, not the index's columns
    assert load_index(store) is None
    assert_same(store)
