"""Run metrics (immutable files, latest value wins) and the sequences a run wrote."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from storage.connection import connect
from storage.ingest import ingest_sources
from storage.layout import open_store
from storage.runs import latest_metrics, read_run_metrics, run_sequences, write_run_metrics
from storage.tracks import write_tracks
from tests.storage.samples import random_frame, random_track, synthetic_source


def test_metrics_accumulate_and_the_latest_wins(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    assert read_run_metrics(store, "r1") == []
    write_run_metrics(store, "r1", {"success": 0.5, "precision": 0.6}, round=0)
    write_run_metrics(store, "r1", {"success": 0.7}, round=1)
    records = read_run_metrics(store, "r1")
    assert [(r.name, r.value, r.round) for r in records] == [
        ("success", 0.5, 0),
        ("precision", 0.6, 0),
        ("success", 0.7, 1),
    ]
    assert latest_metrics(records) == {"success": 0.7, "precision": 0.6}
    assert read_run_metrics(store, "r2") == []


@pytest.mark.parametrize("metrics", [{"x": math.nan}, {"": 1.0}, {"x": math.inf}])
def test_bad_metrics_are_refused(tmp_path: Path, metrics: dict) -> None:
    with pytest.raises(ValueError):
        write_run_metrics(open_store(tmp_path), "r1", metrics)


def test_bad_run_id_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_run_metrics(open_store(tmp_path), "../x", {"a": 1.0})


def test_run_sequences(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    sources = [synthetic_source(name, [random_frame(i, 5) for i in range(4)]) for name in ("a", "b")]
    ingest_sources(store, "d", "synthetic", Path("/s"), sources, progress=False)
    write_tracks(store, "d", "b", [random_track(1, [0, 1]), random_track(2, [2])], "r1", source="auto")
    assert [(s.dataset, s.sequence, s.num_tracks, s.num_boxes) for s in run_sequences(connect(store), "r1")] == [
        ("d", "b", 2, 3)
    ]
    assert run_sequences(connect(store), "r9") == []
