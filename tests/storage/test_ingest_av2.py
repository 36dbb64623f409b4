"""Ingesting the real Argoverse 2 log: frames, poses and cuboids read back; re-ingest and bad input."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from autolabel.data.av2 import read_av2_log
from autolabel.errors import InputError
from storage.connection import connect
from storage.datasets import get_sequence
from storage.frames import read_frame
from storage.ingest_av2 import ingest_av2
from storage.layout import Store, open_store
from storage.tracks import read_tracks
from tests.autolabel.data.test_av2 import POINTS_PER_SWEEP, PRODUCT_CATEGORIES, copy_log, sweep
from tests.storage.samples import assert_store_empty, committed_units

COUNT_QUERY = (
    "SELECT (SELECT count(*) FROM frames), (SELECT count(*) FROM tracks), (SELECT count(*) FROM boxes)"
)


@pytest.fixture(scope="module")
def ingested(av2_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Store:
    store = open_store(tmp_path_factory.mktemp("av2") / "store")
    ingest_av2(store, av2_log.parent, "av2", progress=False)  # the val/ folder: one sequence per log
    return store


def test_the_real_log_is_stored_with_81_boxes_per_frame(ingested: Store, av2_log: Path) -> None:
    conn = connect(ingested)
    info = get_sequence(conn, ingested, "av2", av2_log.name)
    assert (info.num_frames, info.num_missing, info.num_points) == (2, 0, sum(POINTS_PER_SWEEP))
    assert info.channels == ("x", "y", "z", "intensity") and info.source_format == "av2"
    per_frame = "SELECT frame, count(*), count(DISTINCT track_id) FROM boxes GROUP BY frame ORDER BY frame"
    assert conn.execute(per_frame).fetchall() == [(0, 81, 81), (1, 81, 81)]
    assert conn.execute(COUNT_QUERY).fetchone() == (2, 81, 162)


def test_stored_frames_and_tracks_equal_what_the_reader_gives(ingested: Store, av2_log: Path) -> None:
    log = read_av2_log(av2_log)
    for i, frame in enumerate(log.sequence):
        stored = read_frame(ingested, "av2", av2_log.name, i)
        np.testing.assert_array_equal(stored.points, frame.points)
        assert stored.timestamp == frame.timestamp
        np.testing.assert_array_equal(stored.pose, frame.pose)
    tracks = read_tracks(connect(ingested), "av2", av2_log.name, source="ground_truth")
    assert [t.track_id for t in tracks] == [t.track_id for t in log.tracks]
    assert Counter(t.category for t in tracks) == PRODUCT_CATEGORIES
    for got, want in zip(tracks, log.tracks, strict=True):
        np.testing.assert_array_equal(got.frames, want.frames)
        np.testing.assert_array_equal(got.boxes, want.boxes)
        assert set(got.extras) == {"av2_category", "num_interior_pts"}
        for key in got.extras:
            np.testing.assert_array_equal(got.extras[key], want.extras[key])


def test_re_ingest_is_idempotent(ingested: Store, av2_log: Path) -> None:
    conn = connect(ingested)
    before = conn.execute(COUNT_QUERY).fetchone()
    again = ingest_av2(ingested, av2_log, "av2", progress=False)  # the log folder itself this time
    assert [s.status for s in again.sequences] == ["unchanged"]
    assert (again.sequences[0].num_boxes, again.sequences[0].num_frames) == (162, 2)
    assert connect(ingested).execute(COUNT_QUERY).fetchone() == before
    assert committed_units(ingested) == [f"av2/{av2_log.name}/ingest"]


def test_other_content_needs_replace(av2_log: Path, tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    ingest_av2(store, av2_log, "av2", progress=False)
    log = copy_log(av2_log, tmp_path / av2_log.name)
    (log / "city_SE3_egovehicle.feather").unlink()
    with pytest.raises(InputError, match="already in the store"):
        ingest_av2(store, log, "av2", progress=False)
    replaced = ingest_av2(store, log, "av2", replace=True, progress=False)
    assert [s.status for s in replaced.sequences] == ["replaced"]
    assert read_frame(store, "av2", av2_log.name, 0).pose is None


def test_a_truncated_sweep_adds_nothing(av2_log: Path, tmp_path: Path) -> None:
    log = copy_log(av2_log, tmp_path / "logs" / av2_log.name)
    os.truncate(sweep(log, 1), 1000)
    store = open_store(tmp_path / "store")
    with pytest.raises(InputError) as caught:
        ingest_av2(store, log.parent, "av2", progress=False)
    assert caught.value.path == str(sweep(log, 1))
    assert_store_empty(store)


def test_a_folder_without_logs(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no Argoverse 2 log here"):
        ingest_av2(open_store(tmp_path / "store"), tmp_path / "empty", "av2", progress=False)
