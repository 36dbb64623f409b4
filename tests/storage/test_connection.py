"""DuckDB views over the store: live globbing, threads, and reading while another process writes."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import duckdb
import numpy as np
import pytest

from storage.connection import StoreViews, ThreadCursors, connect, folder_stamps
from storage.frames import read_frame
from storage.ingest import ingest_sources
from storage.layout import Store, open_store
from storage.store_check import check_store
from storage.tracks import write_tracks
from tests.storage.samples import damage_pages, random_frame, random_track, synthetic_source

REPO = Path(__file__).resolve().parents[2]

WRITER = textwrap.dedent(
    """
    import sys, time
    from storage.layout import open_store
    from storage.tracks import write_tracks
    from tests.storage.samples import random_track

    store = open_store(sys.argv[1])
    for run in range(int(sys.argv[2])):
        tracks = [random_track(i, list(range(5)), seed=run) for i in range(4)]
        write_tracks(store, "d", "s", tracks, run_id=f"r{run}", source="auto")
        time.sleep(0.01)
    """
)


@pytest.fixture
def store(tmp_path: Path) -> Store:
    store = open_store(tmp_path / "store")
    frames = [random_frame(i, 300) for i in range(5)]
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames)], progress=False)
    return store


def test_a_connection_sees_units_committed_after_it_opened(store: Store) -> None:
    conn = connect(store)
    assert conn.execute("SELECT count(*) FROM tracks").fetchone() == (0,)
    write_tracks(store, "d", "s", [random_track(1, [0, 1])], run_id="late", source="auto")
    assert conn.execute("SELECT count(*) FROM tracks").fetchone() == (1,)
    assert conn.execute("SELECT sequence, unit FROM tracks").fetchone() == ("s", "run-late")


def test_hive_keys_stay_strings(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    ingest_sources(
        store, "d", "synthetic", Path("/x"), [synthetic_source("0007", [random_frame(0, 3)])], progress=False
    )
    conn = connect(store)
    assert conn.execute("SELECT DISTINCT sequence FROM frames").fetchall() == [("0007",)]


def test_one_cursor_per_thread(store: Store) -> None:
    cursors = ThreadCursors(connect(store))
    results: dict[int, tuple[int, object]] = {}

    def work(k: int) -> None:
        cursor = cursors.get()
        assert cursors.get() is cursor
        for _ in range(20):
            count = cursor.execute("SELECT sum(num_points) FROM frames WHERE frame <= ?", [k]).fetchone()[0]
        results[k] = (count, cursor)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert {k: v[0] for k, v in results.items()} == {k: 300 * (k + 1) for k in range(4)}
    assert len({id(v[1]) for v in results.values()}) == 4


def test_reading_while_another_process_writes(store: Store) -> None:
    runs = 25
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(store.root), str(runs)], cwd=REPO)
    conn = connect(store)
    seen: set[int] = set()
    expected_points = random_frame(2, 300).points
    try:
        while writer.poll() is None:
            per_unit = conn.execute(
                "SELECT unit, count(*) FROM boxes WHERE unit LIKE 'run-%' GROUP BY unit"
            ).fetchall()
            # A unit is visible whole (4 tracks x 5 boxes) or not at all.
            assert all(count == 20 for _, count in per_unit), per_unit
            seen.add(len(per_unit))
            np.testing.assert_array_equal(read_frame(store, "d", "s", 2).points, expected_points)
    finally:
        writer.wait(timeout=60)
    assert writer.returncode == 0
    assert conn.execute("SELECT count(DISTINCT unit) FROM tracks WHERE unit LIKE 'run-%'").fetchone() == (
        runs,
    )
    assert len(seen) >= 2, f"the reader never saw the writer in progress: {seen}"


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:100])


def test_views_see_a_commit_at_once_and_a_file_damaged_in_place_within_recheck_s(store: Store) -> None:
    write_tracks(store, "d", "s", [random_track(1, [0, 1])], run_id="r0", source="auto")
    _truncate(store.unit_dir("d", "s", "run-r0") / "boxes.parquet")
    views = StoreViews(store, recheck_s=60.0)  # a damaged unit: the views list the healthy files
    cursors = ThreadCursors(views.conn, views)
    assert [p.unit.unit for p in views.report.problems] == ["run-r0"]
    assert cursors.get().execute("SELECT count(*) FROM tracks").fetchone() == (0,)
    write_tracks(store, "d", "s", [random_track(i, [0, 1]) for i in (1, 2)], run_id="r1", source="auto")
    # The commit renamed a unit into the sequence folder: seen on the next get, long before recheck_s.
    assert cursors.get().execute("SELECT count(*) FROM tracks").fetchone() == (2,)
    views.recheck_s = 0.3
    _truncate(store.unit_dir("d", "s", "run-r1") / "tracks.parquet")
    # No folder changed: until recheck_s has passed, refresh() stats no file (what keeps requests cheap)...
    assert [p.unit.unit for p in views.refresh().problems] == ["run-r0"]
    time.sleep(0.35)
    # ...then lists every file again and leaves the damaged unit out.
    assert [p.unit.unit for p in views.refresh().problems] == ["run-r0", "run-r1"]
    assert cursors.get().execute("SELECT count(*) FROM tracks").fetchone() == (0,)


def test_folder_stamps_change_with_commits_and_not_with_reads(store: Store) -> None:
    before = folder_stamps(store)
    folders = {str(Path(path).relative_to(store.sequences_dir)) for path, _ in before}
    assert {".", "dataset=d", "dataset=d/sequence=s"} <= folders  # no unit folder, no file: one stat per folder
    assert not any("unit=" in folder for folder in folders)
    connect(store).execute("SELECT count(*) FROM boxes").fetchone()
    assert folder_stamps(store) == before
    write_tracks(store, "d", "s", [random_track(1, [0, 1])], run_id="r0", source="auto")
    sequence_folder = str(store.unit_dir("d", "s", "run-r0").parent)
    assert dict(folder_stamps(store))[sequence_folder] != dict(before)[sequence_folder]


def test_connect_checks_no_unit_and_leaves_out_the_file_duckdb_cannot_read(store: Store) -> None:
    write_tracks(store, "d", "s", [random_track(1, [0, 1])], run_id="r0", source="auto")
    write_tracks(store, "d", "s", [random_track(i, [0, 1, 2]) for i in (1, 2)], run_id="r1", source="auto")
    _truncate(store.unit_dir("d", "s", "run-r0") / "boxes.parquet")
    _truncate(store.unit_dir("d", "s", "ingest") / "points.bin")  # only a check of the unit finds this
    views = StoreViews(store)
    # The views' creation failed on the file DuckDB named; only that unit was checked and left out.
    assert [(p.unit.name, p.file) for p in views.report.problems] == [("d:s:run-r0", "boxes.parquet")]
    assert views.conn.execute("SELECT unit, count(*) FROM boxes GROUP BY unit").fetchall() == [("run-r1", 6)]
    assert views.conn.execute("SELECT count(*) FROM sequences").fetchone() == (1,)  # ingest: not read
    # The first refresh checks every unit.
    assert [p.unit.name for p in views.refresh().problems] == ["d:s:ingest", "d:s:run-r0"]
    assert views.conn.execute("SELECT count(*) FROM sequences").fetchone() == (0,)


def test_a_damaged_page_is_found_by_the_query_that_reads_it_and_left_out(store: Store) -> None:
    write_tracks(store, "d", "s", [random_track(1, [0, 1])], run_id="r0", source="auto")
    write_tracks(store, "d", "s", [random_track(i, [0, 1, 2]) for i in (1, 2)], run_id="r1", source="auto")
    damage_pages(store.unit_dir("d", "s", "run-r0") / "boxes.parquet")
    # The footer is whole: the quick check passes it, the deep one (store check) does not.
    assert check_store(store).problems == ()
    assert [(p.unit.name, p.file) for p in check_store(store, deep=True).problems] == [("d:s:run-r0", "boxes.parquet")]
    views = StoreViews(store, check_in_background=True)
    assert not views.checked.is_set() and views.refresh().problems == ()  # the first refresh starts the check
    assert views.checked.wait(timeout=30) and views.report.problems == ()
    with pytest.raises(duckdb.Error) as failed:
        views.conn.execute("SELECT unit, count(*), sum(x) FROM boxes GROUP BY unit").fetchall()
    views.query_failed(failed.value)  # DuckDB names no file: every unit is checked deep, in the background
    assert views.checked.wait(timeout=30)
    assert [(p.unit.name, p.file) for p in views.report.problems] == [("d:s:run-r0", "boxes.parquet")]
    assert views.conn.execute("SELECT unit, count(*) FROM boxes GROUP BY unit").fetchall() == [("run-r1", 6)]
    assert [p.unit.name for p in views.refresh(full=True).problems] == ["d:s:run-r0"]  # and it stays out
