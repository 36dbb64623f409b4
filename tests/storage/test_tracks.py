"""Tracks and boxes: provenance, re-runs, atomic units, round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.data.types import Track
from storage import tracks as tracks_module
from storage.connection import connect
from storage.ingest import ingest_sources
from storage.layout import MissingFromStore, Store, open_store
from storage.tracks import read_tracks, tracks_tables, write_tracks
from tests.storage.samples import committed_units, random_frame, random_track, synthetic_source


@pytest.fixture
def store(tmp_path: Path) -> Store:
    store = open_store(tmp_path / "store")
    ground_truth = (random_track(1, [0, 1, 2]), random_track(2, [3, 5]))
    frames = [random_frame(i, 10) for i in range(8)]
    ingest_sources(
        store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames, ground_truth)], progress=False
    )
    return store


def assert_same_track(a: Track, b: Track) -> None:
    assert (a.track_id, a.category) == (b.track_id, b.category)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    if a.scores is None:
        assert b.scores is None
    else:
        np.testing.assert_array_equal(a.scores, b.scores)


def test_ground_truth_from_the_ingest_reads_back(store: Store) -> None:
    tracks = read_tracks(connect(store), "d", "s", source="ground_truth")
    expected = (random_track(1, [0, 1, 2]), random_track(2, [3, 5]))
    assert len(tracks) == 2
    for got, want in zip(tracks, expected, strict=True):
        assert_same_track(got, want)
        assert got.source == "ground_truth" and got.run_id is None


def test_run_tracks_carry_provenance_and_scores(store: Store) -> None:
    predicted = [random_track(1, [0, 1, 2, 3], seed=9, scored=True)]
    assert write_tracks(store, "d", "s", predicted, run_id="r1", source="pseudo", model_id="m7", round=2)
    conn = connect(store)
    (got,) = read_tracks(conn, "d", "s", run_id="r1")
    assert_same_track(got, predicted[0])
    assert (got.source, got.run_id, got.model_id) == ("pseudo", "r1", "m7")
    assert len(read_tracks(conn, "d", "s", round=2)) == 1
    assert len(read_tracks(conn, "d", "s", round=1)) == 0
    assert len(read_tracks(conn, "d", "s")) == 3
    row = conn.execute(
        "SELECT source, run_id, model_id, round, count(*) FROM boxes WHERE run_id = 'r1' GROUP BY ALL"
    )
    assert row.fetchall() == [("pseudo", "r1", "m7", 2, 4)]


def test_rerunning_a_run_id_writes_nothing(store: Store) -> None:
    first = [random_track(1, [0, 1])]
    assert write_tracks(store, "d", "s", first, run_id="r1", source="auto")
    assert not write_tracks(store, "d", "s", [random_track(5, [4])], run_id="r1", source="auto")
    (got,) = read_tracks(connect(store), "d", "s", run_id="r1")
    assert_same_track(got, first[0])
    assert committed_units(store) == ["d/s/ingest", "d/s/run-r1"]


def test_a_write_that_fails_midway_leaves_no_rows(store: Store, monkeypatch: pytest.MonkeyPatch) -> None:
    real = tracks_module.write_parquet
    calls: list[Path] = []

    def write_then_die(path: Path, table: object) -> None:
        calls.append(path)
        if path.name == "boxes.parquet":
            raise OSError("disk full")
        real(path, table)

    monkeypatch.setattr(tracks_module, "write_parquet", write_then_die)
    with pytest.raises(OSError, match="disk full"):
        write_tracks(store, "d", "s", [random_track(1, [0])], run_id="r1", source="auto")
    assert [p.name for p in calls] == ["tracks.parquet", "boxes.parquet"]
    assert committed_units(store) == ["d/s/ingest"]
    assert list(store.staging_dir.iterdir()) == []
    assert read_tracks(connect(store), "d", "s", run_id="r1") == []


def test_extras_round_trip_as_float64(store: Store) -> None:
    track = random_track(3, [0, 1])
    track.extras["occluded"] = np.array([0, 2])
    write_tracks(store, "d", "s", [track], run_id="r1", source="human_reviewed")
    (got,) = read_tracks(connect(store), "d", "s", run_id="r1")
    np.testing.assert_array_equal(got.extras["occluded"], [0.0, 2.0])


def test_write_tracks_rejects_bad_input(store: Store) -> None:
    with pytest.raises(MissingFromStore):
        write_tracks(store, "d", "other", [], run_id="r1", source="auto")
    with pytest.raises(ValueError, match="outside"):
        write_tracks(store, "d", "s", [random_track(1, [7, 8])], run_id="r1", source="auto")
    with pytest.raises(ValueError, match="source"):
        write_tracks(store, "d", "s", [], run_id="r1", source="guess")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unique"):
        write_tracks(
            store, "d", "s", [random_track(1, [0]), random_track(1, [1])], run_id="r1", source="auto"
        )
    mislabelled = Track(1, "Car", np.array([0]), np.zeros((1, 7)), run_id="r2")
    with pytest.raises(ValueError, match="run_id"):
        write_tracks(store, "d", "s", [mislabelled], run_id="r1", source="auto")
    assert committed_units(store) == ["d/s/ingest"]


def test_an_empty_run_is_recorded(store: Store) -> None:
    assert write_tracks(store, "d", "s", [], run_id="nothing-found", source="auto")
    assert read_tracks(connect(store), "d", "s", run_id="nothing-found") == []
    assert "d/s/run-nothing-found" in committed_units(store)


@settings(max_examples=30, deadline=None)
@given(
    lengths=st.lists(st.integers(0, 6), min_size=0, max_size=5),
    scored=st.booleans(),
    seed=st.integers(0, 10_000),
)
def test_tracks_tables_keep_every_box_in_order(lengths: list[int], scored: bool, seed: int) -> None:
    tracks = [
        random_track(i, list(range(0, 2 * n, 2)), seed=seed, scored=scored) for i, n in enumerate(lengths)
    ]
    heads, boxes = tracks_tables(tracks, source="auto", run_id="r")
    assert heads.column("num_boxes").to_pylist() == lengths
    assert boxes.num_rows == sum(lengths)
    if sum(lengths):
        xyz = np.stack([boxes.column(c).to_numpy() for c in ("x", "y", "z")], axis=1)
        np.testing.assert_array_equal(xyz, np.concatenate([t.boxes[:, :3] for t in tracks]))
        assert boxes.column("score").null_count == (0 if scored else sum(lengths))
