"""The store on a real S3 endpoint (moto's server on loopback): the same rows and points as on
disk, commits made visible by their manifest only, a killed writer cleaned up, racing writers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from storage.atomic import UnitExists, staged_folder
from storage.connection import ThreadCursors, store_views
from storage.frames import read_frame
from storage.ingest import ingest_sources
from storage.layout import open_store
from storage.object_store import ObjectStore
from storage.s3_store import COMMITS_PREFIX, LEASES_PREFIX, UNITS_PREFIX, Manifest, S3Store, manifest_key
from storage.s3_views import S3StoreViews
from storage.sequence_snapshot import load_snapshot
from storage.tracks import write_track_files, write_tracks
from tests.storage.samples import random_frame, random_track, synthetic_source

REPO = Path(__file__).resolve().parents[2]
GROUND_TRUTH = (random_track(1, list(range(0, 8))), random_track(2, list(range(2, 6)), seed=3))


def ingest_sample(store_root: str | Path) -> None:
    store = open_store(store_root)
    frames = [random_frame(i, 200 + 10 * i) for i in range(8)]
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames, GROUND_TRUTH)], progress=False)
    write_tracks(store, "d", "s", [random_track(7, [1, 2, 3], scored=True)], "r1", source="auto", model_id="m")


def rows(conn, sql: str) -> list[tuple]:
    return conn.execute(sql).fetchall()


def test_the_s3_store_holds_what_the_local_store_holds(s3_url: str, tmp_path: Path) -> None:
    ingest_sample(s3_url)
    ingest_sample(tmp_path / "store")
    s3, local = open_store(s3_url), open_store(tmp_path / "store")
    assert isinstance(s3, S3Store) and s3.location == s3_url
    for frame in (0, 5, 7):
        np.testing.assert_array_equal(read_frame(s3, "d", "s", frame).points, read_frame(local, "d", "s", frame).points)
    queries = [
        "SELECT dataset, sequence, unit, num_frames, num_points, fingerprint FROM sequences ORDER BY ALL",
        "SELECT dataset, sequence, unit, frame, num_points, points_offset FROM frames ORDER BY ALL",
        "SELECT unit, track_id, category, source, run_id, num_boxes FROM tracks ORDER BY ALL",
        "SELECT unit, track_id, frame, x, y, yaw, score FROM boxes ORDER BY ALL",
    ]
    s3_views, local_views = store_views(s3), store_views(local)
    assert isinstance(s3_views, S3StoreViews)
    for sql in queries:
        assert rows(s3_views.conn, sql) == rows(local_views.conn, sql) != []
    remote, disk = load_snapshot(s3, "d", "s"), load_snapshot(local, "d", "s")
    assert remote.units == disk.units == ("ingest", "run-r1")
    for a, b in zip(remote.tracks, disk.tracks, strict=True):
        np.testing.assert_array_equal(a.track.boxes, b.track.boxes)
    # A re-run writes nothing new: the unit is committed.
    assert not write_tracks(s3, "d", "s", [random_track(7, [1])], "r1", source="auto")


def test_the_manifest_names_every_file_with_its_size_and_checksum(s3_url: str) -> None:
    ingest_sample(s3_url)
    store = open_store(s3_url)
    manifest = Manifest.from_json(store.objects.get(manifest_key("d", "s", "ingest")))
    names = {f.name for f in manifest.files}
    assert names == {"sequence.parquet", "frames.parquet", "points.bin", "tracks.parquet", "boxes.parquet"}
    objects = {info.key: info.size for info in store.objects.list(UNITS_PREFIX)}
    import hashlib

    for entry in manifest.files:
        assert objects[entry.key] == entry.size
        assert hashlib.sha256(store.objects.get(entry.key)).hexdigest() == entry.sha256
    assert store.objects.list(LEASES_PREFIX) == []  # the writer's lease went with it
    assert manifest.frames_points == (8, sum(200 + 10 * i for i in range(8)))  # what /datasets sums
    assert store.manifest("d", "s", "run-r1").frames_points is None


def test_views_see_a_commit_only_when_its_manifest_is_written(s3_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    store = open_store(s3_url)
    views = store_views(store)
    cursors = ThreadCursors(views.conn, views)
    seen_during_upload: list[int] = []
    put_file = ObjectStore.put_file

    def watching_put(self: ObjectStore, key: str, path: Path) -> None:
        put_file(self, key, path)
        if key.startswith(UNITS_PREFIX):  # a file is up, its manifest is not: readers see nothing
            seen_during_upload.append(rows(cursors.get(), "SELECT count(*) FROM sequences")[0][0])

    monkeypatch.setattr(ObjectStore, "put_file", watching_put)
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", [random_frame(0, 50)])], progress=False)
    assert seen_during_upload == [0] * 5
    assert rows(cursors.get(), "SELECT dataset, sequence, num_frames FROM sequences") == [("d", "s", 1)]


KILLED_COMMIT = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from storage.ingest import ingest_sources
    from storage.layout import open_store
    from storage.object_store import ObjectStore
    from tests.storage.samples import random_frame, synthetic_source

    store = open_store(sys.argv[1])
    put_file = ObjectStore.put_file
    def slow_put(self, key, path):
        put_file(self, key, path)
        if key.startswith("units/"):
            print("uploaded", flush=True)
            time.sleep(120)
    ObjectStore.put_file = slow_put
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", [random_frame(0, 50)])], progress=False)
    """
)


def test_a_writer_killed_during_its_commit_leaves_nothing_visible_and_is_cleaned_up(s3_url: str) -> None:
    process = subprocess.Popen(
        [sys.executable, "-c", KILLED_COMMIT, s3_url], cwd=REPO, stdout=subprocess.PIPE, text=True, env=os.environ
    )
    try:
        assert process.stdout is not None and process.stdout.readline().strip() == "uploaded"
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    store = open_store(s3_url)
    assert len(store.objects.list(UNITS_PREFIX)) == 1  # one file up, then killed
    assert len(store.objects.list(LEASES_PREFIX)) == 1
    assert store.objects.list(COMMITS_PREFIX) == [] and not store.has_unit("d", "s", "ingest")
    assert rows(store_views(store).conn, "SELECT count(*) FROM sequences") == [(0,)]
    # The next writer (same host: the dead PID expires the lease at once) removes the left-overs.
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", [random_frame(0, 50)])], progress=False)
    assert store.objects.list(LEASES_PREFIX) == []
    manifest = store.manifest("d", "s", "ingest")
    assert manifest is not None
    assert sorted(info.key for info in store.objects.list(UNITS_PREFIX)) == sorted(f.key for f in manifest.files)


def test_a_live_writers_uploads_are_kept(s3_url: str) -> None:
    store = open_store(s3_url)
    lease = {"host": "another-host/boot/ns", "pid": 1, "timeout_s": 120.0, "unit": ["d", "s", "ingest"]}
    import json
    import time

    store.objects.put(f"{LEASES_PREFIX}w1.json", json.dumps(lease | {"heartbeat": time.time()}).encode())
    store.objects.put(f"{UNITS_PREFIX}dataset=d/sequence=s/unit=ingest/w1/points.bin", b"1234")
    assert store.remove_stale_uploads() == []
    assert len(store.objects.list(UNITS_PREFIX)) == 1
    assert store.remove_stale_uploads(now=time.time() + 121) == ["w1"]  # its heartbeat went stale
    assert store.objects.list(UNITS_PREFIX) == [] and store.objects.list(LEASES_PREFIX) == []


def test_two_writers_racing_for_one_unit_commit_once(s3_url: str) -> None:
    stores = [open_store(s3_url), open_store(s3_url)]
    ingest_sources(
        stores[0], "d", "synthetic", Path("/x"), [synthetic_source("s", [random_frame(0, 5)])], progress=False
    )
    barrier = threading.Barrier(2)
    outcomes: list[str] = []

    def commit(store: S3Store, track_id: int) -> None:
        with staged_folder(store.staging_dir) as folder:
            write_track_files(folder, [random_track(track_id, [0])], source="auto", run_id="r")
            barrier.wait()
            try:
                store.commit_staged(folder, "d", "s", "run-r")
                outcomes.append(f"committed {track_id}")
            except UnitExists:
                outcomes.append("lost")

    threads = [threading.Thread(target=commit, args=(store, i)) for i, store in enumerate(stores, start=1)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(outcomes)[1] == "lost" and sorted(outcomes)[0].startswith("committed")
    assert stores[0].objects.list(LEASES_PREFIX) == []  # the loser's lease went with its uploads
    winner = int(sorted(outcomes)[0].split()[1])
    conn = store_views(stores[0]).conn
    assert rows(conn, "SELECT track_id FROM tracks WHERE unit = 'run-r'") == [(winner,)]
    manifest = stores[0].manifest("d", "s", "run-r")
    assert manifest is not None
    unit_objects = stores[0].objects.list(f"{UNITS_PREFIX}dataset=d/sequence=s/unit=run-r/")
    assert sorted(o.key for o in unit_objects) == sorted(f.key for f in manifest.files)  # the loser's are gone


def test_an_object_cut_short_is_left_out_and_reported(s3_url: str) -> None:
    ingest_sample(s3_url)
    store = open_store(s3_url)
    manifest = store.manifest("d", "s", "run-r1")
    assert manifest is not None
    boxes = manifest.file("boxes.parquet")
    assert boxes is not None
    store.objects.put(boxes.key, store.objects.get(boxes.key)[:-40])
    views = store_views(store)
    report = views.refresh(full=True)
    assert [(p.unit.name, p.file) for p in report.problems] == [("d:s:run-r1", "boxes.parquet")]
    assert "bytes where its commit says" in report.problems[0].problem
    assert rows(views.conn, "SELECT DISTINCT unit FROM tracks") == [("ingest",)]


def test_replacing_a_sequence_swaps_its_commit_and_deletes_the_old_objects(s3_url: str) -> None:
    ingest_sample(s3_url)
    store = open_store(s3_url)
    old = store.manifest("d", "s", "ingest")
    assert old is not None
    frames = [random_frame(i, 30, seed=7) for i in range(3)]
    summary = ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames, tag="b")],
                             replace=True, progress=False)  # fmt: skip
    assert [s.status for s in summary.sequences] == ["replaced"]
    new = store.manifest("d", "s", "ingest")
    assert new is not None and new.writer != old.writer
    keys = {info.key for info in store.objects.list(UNITS_PREFIX)}
    assert not keys & {f.key for f in old.files} and {f.key for f in new.files} <= keys
    conn = store_views(store).conn
    assert rows(conn, "SELECT num_frames, fingerprint FROM sequences") == [(3, "synthetic:b")]
    np.testing.assert_array_equal(read_frame(store, "d", "s", 2).points, frames[2].points)


def test_a_replace_that_lost_the_race_commits_nothing(s3_url: str) -> None:
    ingest_sample(s3_url)
    store = open_store(s3_url)
    with staged_folder(store.staging_dir) as folder:
        write_track_files(folder, [random_track(9, [0])], source="auto", run_id="r1")
        etag = store.objects.list(manifest_key("d", "s", "run-r1"))[0].etag
        moved_on = store.objects.get(manifest_key("d", "s", "run-r1")) + b" "  # another writer replaced it
        store.objects.put(manifest_key("d", "s", "run-r1"), moved_on)
        with pytest.raises(UnitExists):
            store._upload_and_commit(folder, "d", "s", "run-r1", replacing=etag)  # the manifest moved on
    assert rows(store_views(store).conn, "SELECT track_id FROM tracks WHERE unit = 'run-r1'") == [(7,)]


def test_a_failed_upload_leaves_its_lease_for_the_next_writer(s3_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from storage.object_store import ObjectStoreError

    store = open_store(s3_url)
    put_file, calls = ObjectStore.put_file, []

    def failing_second_upload(self: ObjectStore, key: str, path: Path) -> None:
        calls.append(key)
        if len(calls) == 2:
            raise ObjectStoreError(f"writing {key} failed: the endpoint went away")
        put_file(self, key, path)

    monkeypatch.setattr(ObjectStore, "put_file", failing_second_upload)
    monkeypatch.setattr(ObjectStore, "delete", lambda self, keys: (_ for _ in ()).throw(ObjectStoreError("down")))
    with pytest.raises(ObjectStoreError, match="the endpoint went away"):
        ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", [random_frame(0, 9)])],
                       progress=False)  # fmt: skip
    monkeypatch.undo()
    assert len(store.objects.list(UNITS_PREFIX)) == 1 and len(store.objects.list(LEASES_PREFIX)) == 1
    assert not store.has_unit("d", "s", "ingest")
    assert len(store.remove_stale_uploads(now=time.time() + 121)) == 1  # same PID, still alive: by its heartbeat
    assert store.objects.list(UNITS_PREFIX) == [] and store.objects.list(LEASES_PREFIX) == []


def test_a_store_on_object_storage_pickles_without_its_clients(s3_url: str) -> None:
    import pickle

    ingest_sample(s3_url)
    store = open_store(s3_url)
    assert store.has_unit("d", "s", "ingest")  # its boto3 client exists now
    copy = pickle.loads(pickle.dumps(store))  # what a Dask worker receives
    assert isinstance(copy, S3Store) and copy.location == s3_url
    assert copy.committed_units("d", "s") == {"ingest", "run-r1"}
    np.testing.assert_array_equal(read_frame(copy, "d", "s", 3).points, read_frame(store, "d", "s", 3).points)
