"""Run records: what a run is (written once), its status rows, its per-step metrics, the runs views."""

from __future__ import annotations

from pathlib import Path

import duckdb
import pyarrow as pa
import pytest

from storage.connection import connect
from storage.ingest import ingest_sources
from storage.layout import Store, open_store
from storage.runs import (
    RunConflict,
    create_runs_views,
    list_runs,
    read_run,
    read_run_metrics,
    record_run_start,
    record_run_status,
    run_dir,
    run_label_statistics,
    write_parquet_once,
    write_run_metrics,
    write_run_metrics_once,
)
from storage.tracks import write_tracks
from tests.storage.samples import random_frame, random_track, synthetic_source


@pytest.fixture
def store(tmp_path: Path) -> Store:
    return open_store(tmp_path / "store")


def files(store: Store, run_id: str) -> list[str]:
    return sorted(p.name for p in run_dir(store, run_id).iterdir())


def test_a_run_goes_from_running_to_completed(store: Store) -> None:
    assert read_run(store, "r1") is None
    started = record_run_start(store, "r1", "semim", {"preset": "cpu", "path": Path("/data/x")})
    assert (started.flow, started.status, started.finished_at) == ("semim", "running", None)
    assert started.parameters == {"path": "/data/x", "preset": "cpu"}  # JSON: paths as strings
    write_run_metrics(store, "r1", {"loss": 0.5})
    record_run_status(store, "r1", "completed")
    done = read_run(store, "r1")
    assert done is not None and (done.status, done.metrics) == ("completed", {"loss": 0.5})
    assert done.created_at <= done.started_at <= done.finished_at


def test_a_completed_run_started_again_writes_nothing(store: Store) -> None:
    record_run_start(store, "r1", "semim", {"preset": "cpu"})
    record_run_status(store, "r1", "completed")
    before = files(store, "r1")
    again = record_run_start(store, "r1", "semim", {"preset": "cpu"})
    assert again.status == "completed" and files(store, "r1") == before


def test_a_failed_run_restarts_and_a_conflicting_one_is_refused(store: Store) -> None:
    record_run_start(store, "r1", "auto_label", {"dataset": "kitti"})
    record_run_status(store, "r1", "failed", "OSError: share went away")
    failed = read_run(store, "r1")
    assert failed is not None and (failed.status, failed.message) == ("failed", "OSError: share went away")
    restarted = record_run_start(store, "r1", "auto_label", {"dataset": "kitti"})
    assert restarted.status == "running" and restarted.finished_at is None
    with pytest.raises(RunConflict, match="started as auto_label"):
        record_run_start(store, "r1", "auto_label", {"dataset": "waymo"})
    with pytest.raises(RunConflict):
        record_run_start(store, "r1", "semim", {"dataset": "kitti"})
    with pytest.raises(ValueError, match="never started"):
        record_run_status(store, "r2", "completed")
    with pytest.raises(ValueError, match="not one of"):
        record_run_status(store, "r1", "paused")  # type: ignore[arg-type]


def test_step_metrics_are_written_once(store: Store) -> None:
    assert write_run_metrics_once(store, "r1", "pretrain", {"loss": 1.0}, round=0)
    assert not write_run_metrics_once(store, "r1", "pretrain", {"loss": 9.0}, round=0)
    assert write_run_metrics_once(store, "r1", "mixed", {"loss": 0.5}, round=1)
    assert [(m.name, m.value, m.round) for m in read_run_metrics(store, "r1")] == [("loss", 1.0, 0), ("loss", 0.5, 1)]
    with pytest.raises(ValueError):
        write_run_metrics_once(store, "r1", "../x", {"loss": 1.0})


def test_write_parquet_once_never_replaces_a_file(tmp_path: Path) -> None:
    path = tmp_path / "a" / "one.parquet"
    assert write_parquet_once(path, pa.table({"x": [1]}))
    assert not write_parquet_once(path, pa.table({"x": [2]}))
    assert duckdb.sql(f"SELECT x FROM '{path}'").fetchall() == [(1,)]
    assert sorted(p.name for p in path.parent.iterdir()) == ["one.parquet"]


def test_listing_and_the_runs_views(store: Store) -> None:
    conn = duckdb.connect(":memory:")
    create_runs_views(conn, store)
    assert conn.execute("SELECT count(*) FROM runs").fetchone() == (0,)
    assert list_runs(store) == []
    record_run_start(store, "a", "semim", {})
    record_run_start(store, "b", "auto_label", {"dataset": "d"})
    record_run_status(store, "b", "completed")
    write_run_metrics_once(store, "b", "auto_label", {"boxes": 12.0})
    assert [(r.run_id, r.status) for r in list_runs(store)] == [("a", "running"), ("b", "completed")]
    assert [r.run_id for r in list_runs(store, flow="auto_label", status="completed")] == ["b"]
    assert conn.execute("SELECT run_id, flow, status FROM runs ORDER BY run_id").fetchall() == [
        ("a", "semim", "running"), ("b", "auto_label", "completed"),
    ]  # fmt: skip
    assert conn.execute("SELECT run_id, name, value FROM run_metrics").fetchall() == [("b", "boxes", 12.0)]


def test_label_statistics_per_sequence(store: Store) -> None:
    sources = [synthetic_source(name, [random_frame(i, 5) for i in range(4)]) for name in ("a", "b")]
    ingest_sources(store, "d", "synthetic", Path("/s"), sources, progress=False)
    scored = [random_track(1, [0, 1, 2], scored=True), random_track(2, [3], scored=True)]
    write_tracks(store, "d", "b", scored, "r1", source="auto")
    (stats,) = run_label_statistics(connect(store), "r1")
    scores = [s for t in scored for s in t.scores]
    assert (stats.dataset, stats.sequence, stats.num_tracks, stats.num_boxes) == ("d", "b", 2, 4)
    assert stats.mean_score == pytest.approx(sum(scores) / 4)
    assert stats.low_score == sum(s < 0.5 for s in scores)
    assert run_label_statistics(connect(store), "r9") == []
