"""New tracks (storage.new_tracks): run ``first-boxes``, numbers claimed so racing saves never share one."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import storage.new_tracks as new_tracks
from storage.connection import connect
from storage.corrections import Correction
from storage.ingest import ingest_sources
from storage.layout import Store, open_store
from storage.s3_store import S3Store
from storage.tracks import read_tracks
from tests.storage.samples import random_frame, synthetic_source

BOX = np.array([[10.0, 3.0, -0.9, 1.7, 4.2, 1.5, 0.6]])


@pytest.fixture(params=["local", "s3"])
def store(tmp_path: Path, request: pytest.FixtureRequest) -> Store:
    """The store on disk, and on a real S3 endpoint (claims are objects put only if absent there)."""
    store = open_store(tmp_path / "store" if request.param == "local" else request.getfixturevalue("s3_url"))
    sources = [synthetic_source("s", [random_frame(i, 10) for i in range(4)])]
    ingest_sources(store, "d", "synthetic", Path("/s"), sources, progress=False)
    return store


def _save(store: Store, reviewer: str) -> Correction:
    return new_tracks.write_new_track(store, connect(store), "d", "s", "Car", np.array([0]), BOX, reviewer=reviewer)


def test_new_tracks_are_numbered_one_after_another_in_run_first_boxes(store: Store) -> None:
    assert [_save(store, "a").track.track_id for _ in range(3)] == [1, 2, 3]
    stored = read_tracks(connect(store), "d", "s", run_id="first-boxes")
    assert [(t.track_id, t.source, t.category) for t in stored] == [(n, "human_reviewed", "Car") for n in (1, 2, 3)]
    np.testing.assert_array_equal(stored[0].boxes, BOX)


def test_a_claim_whose_write_failed_is_skipped_not_reused(store: Store) -> None:
    with pytest.raises(ValueError, match="frames must lie in 0..3"):
        new_tracks.write_new_track(store, connect(store), "d", "s", "Car", np.array([9]), BOX, reviewer="a")
    assert _save(store, "a").track.track_id == 2
    if isinstance(store, S3Store):
        claimed = [info.key.rsplit("/", 1)[1] for info in store.objects.list(new_tracks.claims_key("d", "s") + "/")]
    else:
        claimed = [p.name for p in new_tracks.claims_dir(store, "d", "s").iterdir()]
    assert sorted(claimed) == ["1", "2"]


def test_two_saves_racing_on_one_sequence_get_distinct_numbers(store: Store, monkeypatch: pytest.MonkeyPatch) -> None:
    # Both saves have chosen their number before either commits: the race a busy review team hits.
    both_chose = threading.Barrier(2, timeout=20)
    real_write = new_tracks.write_correction

    def write_after_both_chose(*args: object, **kwargs: object) -> Correction:
        both_chose.wait()
        return real_write(*args, **kwargs)

    monkeypatch.setattr(new_tracks, "write_correction", write_after_both_chose)
    with ThreadPoolExecutor(2) as pool:
        saved = list(pool.map(lambda reviewer: _save(store, reviewer), ["alice", "bob"]))
    assert sorted(c.track.track_id for c in saved) == [1, 2]
    stored = read_tracks(connect(store), "d", "s", run_id="first-boxes")
    assert sorted(t.track_id for t in stored) == [1, 2]
    assert len({c.unit for c in saved}) == 2
