"""Catalog queries over several datasets and sequences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autolabel.data.types import Frame
from storage.connection import connect
from storage.datasets import (
    DatasetInfo,
    get_sequence,
    list_datasets,
    list_frames,
    list_sequences,
    sequences_with_ground_truth,
)
from storage.ingest import ingest_sources
from storage.layout import MissingFromStore, open_store
from storage.tracks import write_tracks
from tests.storage.samples import random_frame, random_track, synthetic_source


def test_catalog(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    conn = connect(store)
    assert list_datasets(conn) == []
    missing = Frame(1, np.zeros((0, 4), np.float32), 0.1, missing=True)
    ingest_sources(
        store,
        "b",
        "synthetic",
        Path("/x"),
        [synthetic_source("s2", [random_frame(0, 7)]), synthetic_source("s1", [random_frame(0, 5), missing])],
        progress=False,
    )
    ingest_sources(
        store, "a", "synthetic", Path("/x"), [synthetic_source("s", [random_frame(0, 3)])], progress=False
    )

    assert list_datasets(conn) == [DatasetInfo("a", 1, 1, 3), DatasetInfo("b", 2, 3, 12)]
    sequences = list_sequences(conn, "b")
    assert [(s.name, s.num_frames, s.num_missing, s.num_points) for s in sequences] == [
        ("s1", 2, 1, 5),
        ("s2", 1, 0, 7),
    ]
    assert sequences[0].source_format == "synthetic" and sequences[0].channels == ("x", "y", "z", "r")
    assert list_sequences(conn, "nope") == []
    frames = list_frames(conn, "b", "s1")
    assert [(f.index, f.num_points, f.missing) for f in frames] == [(0, 5, False), (1, 0, True)]
    assert frames[1].timestamp == pytest.approx(0.1)
    assert get_sequence(conn, store, "a", "s").num_points == 3
    with pytest.raises(MissingFromStore):
        get_sequence(conn, store, "a", "s9")


def test_sequences_with_ground_truth_are_those_with_a_ground_truth_box(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    conn = connect(store)
    frames = [random_frame(0, 3), random_frame(1, 3)]
    boxed = (random_track(1, [0, 1]),)
    sources = [synthetic_source(name, frames, boxed) for name in ("s2", "s0")] + [synthetic_source("s1", frames)]
    ingest_sources(store, "b", "synthetic", Path("/x"), sources, progress=False)
    ingest_sources(store, "a", "synthetic", Path("/x"), [synthetic_source("s", frames, boxed)], progress=False)
    # Tracks of a run are not ground truth: s1 still has nothing to start from.
    write_tracks(store, "b", "s1", [random_track(2, [0, 1], scored=True)], "r1", source="auto")
    found = sequences_with_ground_truth(conn)
    assert [(s.dataset, s.name) for s in found] == [("a", "s"), ("b", "s0"), ("b", "s2")]
    assert found[0].ingested_at == get_sequence(conn, store, "a", "s").ingested_at
    assert [s.name for s in sequences_with_ground_truth(conn, "b")] == ["s0", "s2"]
    assert sequences_with_ground_truth(conn, "nope") == []
