"""Snapshots of a sequence: every unit whole, cached while unchanged, re-read only where new."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from storage.connection import connect
from storage.ingest import ingest_sources
from storage.layout import MissingFromStore, Store, open_store
from storage.sequence_snapshot import SnapshotCache, list_units, load_snapshot
from storage.tracks import read_tracks, write_tracks
from tests.storage.samples import random_frame, random_track, synthetic_source


@pytest.fixture()
def store(tmp_path: Path) -> Store:
    store = open_store(tmp_path / "store")
    frames = [random_frame(i, 20) for i in range(8)]
    source = synthetic_source("s", frames, (random_track(1, [0, 1, 2]), random_track(2, [4, 5])))
    ingest_sources(store, "d", "synthetic", Path("/synthetic"), [source], progress=False)
    # Written out of track order: the snapshot orders by track id, as read_tracks does.
    run = [random_track(9, [1, 2, 3], seed=3, scored=True), random_track(4, [0, 7], seed=3, scored=True)]
    write_tracks(store, "d", "s", run, "r1", source="auto", model_id="m", round=2)
    return store


def test_snapshot_holds_the_same_tracks_as_read_tracks(store: Store) -> None:
    snapshot = load_snapshot(store, "d", "s")
    assert snapshot.units == ("ingest", "run-r1")
    assert len(snapshot.frames) == 8
    expected = read_tracks(connect(store), "d", "s")
    assert [(s.unit, s.track.track_id) for s in snapshot.tracks] == [
        ("ingest", 1), ("ingest", 2), ("run-r1", 4), ("run-r1", 9)
    ]  # fmt: skip
    for stored, track in zip(snapshot.tracks, expected, strict=True):
        assert stored.track.track_id == track.track_id
        np.testing.assert_array_equal(stored.track.frames, track.frames)
        np.testing.assert_array_equal(stored.track.boxes, track.boxes)
        assert (stored.track.source, stored.track.run_id, stored.track.model_id) == (
            track.source, track.run_id, track.model_id
        )  # fmt: skip
    assert [s.round for s in snapshot.tracks] == [None, None, 2, 2]


def test_unknown_sequence_is_missing(store: Store) -> None:
    assert list_units(store, "d", "nope") == ()
    with pytest.raises(MissingFromStore):
        load_snapshot(store, "d", "nope")
    with pytest.raises(MissingFromStore):
        SnapshotCache(store).get("d", "nope")


def test_cache_serves_until_a_unit_is_committed_then_reads_only_the_new_one(store: Store, monkeypatch) -> None:
    cache = SnapshotCache(store)
    first = cache.get("d", "s")
    assert cache.get("d", "s") is first
    assert cache.peek("d", "s") is first
    write_tracks(store, "d", "s", [random_track(1, [3, 4], seed=5)], "r2", source="pseudo")
    assert cache.peek("d", "s") is None
    second = cache.get("d", "s")
    assert second.units == ("ingest", "run-r1", "run-r2")
    # Units both snapshots hold are shared, not read again.
    for key in first.key:
        assert second.by_unit[key] is first.by_unit[key]
    assert len(second.tracks) == len(first.tracks) + 1


def test_cache_keeps_at_most_size_sequences(store: Store) -> None:
    cache = SnapshotCache(store, size=1)
    first = cache.get("d", "s")
    frames = [random_frame(i, 5) for i in range(3)]
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("t", frames)], progress=False)
    cache.get("d", "t")
    assert cache.peek("d", "s") is None
    assert cache.get("d", "s") is not first


def test_readers_get_the_previous_snapshot_while_one_reads_the_new(store: Store, monkeypatch) -> None:
    import threading

    import storage.sequence_snapshot as module

    cache = SnapshotCache(store)
    first = cache.get("d", "s")
    write_tracks(store, "d", "s", [random_track(1, [3, 4], seed=5)], "r2", source="pseudo")
    assert cache.current_or_loading("d", "s") is None  # nobody is reading it yet: call get
    started, release = threading.Event(), threading.Event()
    real_load = module.load_snapshot

    def slow_load(*args: object, **kwargs: object) -> object:
        started.set()
        release.wait(10)
        return real_load(*args, **kwargs)

    monkeypatch.setattr(module, "load_snapshot", slow_load)
    got: list[object] = []
    reader = threading.Thread(target=lambda: got.append(cache.get("d", "s")))
    reader.start()
    assert started.wait(10)
    assert cache.current_or_loading("d", "s") is first  # whole, a moment old
    release.set()
    reader.join()
    assert got[0].units == ("ingest", "run-r1", "run-r2")
    assert cache.current_or_loading("d", "s") is got[0]
