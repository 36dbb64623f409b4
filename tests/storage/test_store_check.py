"""A damaged unit is found, left out of the views, repaired by ingest --replace or quarantined."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from autolabel.data.types import Frame
from autolabel.errors import InputError
from storage.connection import StoreViews, connect
from storage.ingest import ingest_sources
from storage.layout import Store, open_store
from storage.store_check import check_store, quarantine
from storage.tracks import write_tracks
from tests.storage.samples import committed_units, random_frame, random_track, synthetic_source

SEQUENCES = ("a", "b")


def ingest(store: Store, names: tuple[str, ...] = SEQUENCES, **options: object) -> None:
    sources = [
        synthetic_source(name, [random_frame(i, 40, seed=k) for i in range(4)], (random_track(1, [0, 1, 2]),))
        for k, name in enumerate(names)
    ]
    ingest_sources(store, "d", "synthetic", Path("/x"), sources, progress=False, **options)


@pytest.fixture
def store(tmp_path: Path) -> Store:
    store = open_store(tmp_path / "store")
    ingest(store)
    write_tracks(store, "d", "b", [random_track(i, [0, 1, 2, 3], scored=True) for i in (1, 2)], "r1", source="auto")
    return store


def truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def sequences_seen(store: Store) -> list[tuple[str, int]]:
    return connect(store).execute("SELECT sequence, num_frames FROM sequences ORDER BY sequence").fetchall()


DAMAGES = [
    ("a", "ingest", "sequence.parquet", "not a readable Parquet file"),
    ("a", "ingest", "frames.parquet", "not a readable Parquet file"),
    ("a", "ingest", "boxes.parquet", "not a readable Parquet file"),
    ("a", "ingest", "points.bin", "the frames need"),
    ("b", "run-r1", "tracks.parquet", "not a readable Parquet file"),
]


@pytest.mark.parametrize(("sequence", "unit", "file", "problem"), DAMAGES)
def test_one_damaged_file_takes_down_only_its_unit(
    store: Store, sequence: str, unit: str, file: str, problem: str
) -> None:
    truncate(store.unit_dir("d", sequence, unit) / file)
    report = check_store(store)
    assert [(p.unit.name, p.file) for p in report.problems] == [(f"d:{sequence}:{unit}", file)]
    assert problem in report.problems[0].problem and str(store.root) not in report.problems[0].problem
    assert len(report.healthy) == 2  # of a/ingest, b/ingest, b/run-r1
    conn = connect(store)  # creating the views must not fail, and they must read the rest
    if file == "points.bin":  # no view reads it, so connect() checks nothing: the first refresh does
        views = StoreViews(store)
        views.refresh()
        conn = views.conn
    expected_sequences = [("b", 4)] if (sequence, unit) == ("a", "ingest") else [("a", 4), ("b", 4)]
    assert conn.execute("SELECT sequence, num_frames FROM sequences ORDER BY sequence").fetchall() == expected_sequences
    units = conn.execute("SELECT DISTINCT sequence, unit FROM boxes ORDER BY ALL").fetchall()
    assert (sequence, unit) not in units and len(units) == 2


def test_a_clean_store_checks_clean_deep_and_quick(store: Store) -> None:
    assert check_store(store).problems == () and check_store(store, deep=True).problems == ()
    assert len(check_store(store).listing) == 3


def test_counts_that_disagree_are_damage(store: Store) -> None:
    boxes = store.unit_dir("d", "b", "run-r1") / "boxes.parquet"
    boxes.write_bytes((store.unit_dir("d", "a", "ingest") / "boxes.parquet").read_bytes())  # 3 boxes, not 8
    (problem,) = check_store(store).problems
    assert (problem.file, problem.problem) == ("boxes.parquet", "holds 3 boxes, tracks.parquet counts 8")


def test_live_views_drop_a_unit_damaged_at_run_time_and_take_it_back(store: Store) -> None:
    views = StoreViews(store)
    count = "SELECT count(*) FROM sequences"
    assert views.conn.execute(count).fetchone() == (2,)
    truncate(store.unit_dir("d", "a", "ingest") / "frames.parquet")
    assert [p.unit.name for p in views.refresh().problems] == ["d:a:ingest"]
    assert views.conn.execute(count).fetchone() == (1,)
    ingest(store, ("a",), replace=True)  # the repair
    assert views.refresh().problems == ()
    assert views.conn.execute(count).fetchone() == (2,)
    ingest(store, ("c",))  # glob views again: a unit committed later is seen without a refresh
    assert views.conn.execute(count).fetchone() == (3,)


def test_ingest_over_a_damaged_unit_says_so_and_replace_repairs_it(store: Store) -> None:
    truncate(store.unit_dir("d", "a", "ingest") / "sequence.parquet")
    with pytest.raises(InputError, match=r"d/a is damaged in the store \(sequence.parquet: .*\(--replace\) to repair"):
        ingest(store)
    ingest(store, replace=True)
    assert check_store(store, deep=True).problems == ()
    assert sequences_seen(store) == [("a", 4), ("b", 4)]


def test_quarantine_moves_damaged_units_aside_and_a_rerun_repairs(store: Store) -> None:
    truncate(store.unit_dir("d", "a", "ingest") / "points.bin")
    truncate(store.unit_dir("d", "b", "run-r1") / "boxes.parquet")
    moved = quarantine(store, check_store(store).problems)
    assert sorted(path.relative_to(store.quarantine_dir).parts[:2] for path in moved) == [("d", "a"), ("d", "b")]
    assert all(path.name.startswith(("ingest-", "run-r1-")) and path.is_dir() for path in moved)
    assert check_store(store).problems == () and committed_units(store) == ["d/b/ingest"]
    ingest(store)  # a plain re-run writes the quarantined sequence again, and leaves b unchanged
    assert write_tracks(store, "d", "b", [random_track(1, [0, 1], scored=True)], "r1", source="auto")
    assert committed_units(store) == ["d/a/ingest", "d/b/ingest", "d/b/run-r1"]
    assert check_store(store, deep=True).problems == ()


class RacingFrames:
    """Frames that let another writer ingest ``racer`` when the last frame is read (a real race,
    made deterministic: the other ingest commits between this one's check and its commit)."""

    def __init__(self, frames: list[Frame], store: Store, racer: str) -> None:
        self.frames, self.store, self.racer = frames, store, racer

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> Frame:
        if i == len(self.frames) - 1:
            other = synthetic_source(self.racer, self.frames, tag="racer")
            ingest_sources(self.store, "d", "synthetic", Path("/x"), [other], progress=False)
        return self.frames[i]


def test_an_ingest_that_loses_a_race_to_the_same_data_completes(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    frames = [random_frame(i, 10) for i in range(3)]
    first = synthetic_source("s1", frames, tag="racer")
    second = dataclasses.replace(synthetic_source("s2", frames, tag="racer"), frames=RacingFrames(frames, store, "s1"))
    summary = ingest_sources(store, "d", "synthetic", Path("/x"), [first, second], progress=False)
    assert [s.status for s in summary.sequences] == ["unchanged", "written"]
    assert committed_units(store) == ["d/s1/ingest", "d/s2/ingest"]


def test_an_ingest_that_loses_a_race_to_other_data_names_the_sequence(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    frames = [random_frame(i, 10) for i in range(3)]
    first = synthetic_source("s1", frames, tag="mine")
    second = dataclasses.replace(synthetic_source("s2", frames, tag="mine"), frames=RacingFrames(frames, store, "s1"))
    with pytest.raises(InputError, match=r"another writer ingested d/s1 from other data"):
        ingest_sources(store, "d", "synthetic", Path("/x"), [first, second], progress=False)
    assert committed_units(store) == ["d/s1/ingest", "d/s2/ingest"]  # both whole, s1 the racer's
    fingerprints = connect(store).execute("SELECT sequence, fingerprint FROM sequences ORDER BY 1").fetchall()
    assert fingerprints == [("s1", "synthetic:racer"), ("s2", "synthetic:mine")]
    assert [p.name for p in store.staging_dir.iterdir()] == []
