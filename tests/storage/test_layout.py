"""Store paths: the committed write units of a sequence."""

from __future__ import annotations

from pathlib import Path

from storage.ingest import ingest_sources
from storage.layout import INGEST_UNIT, open_store, run_unit
from storage.tracks import write_tracks
from tests.storage.samples import random_frame, random_track, synthetic_source


def test_committed_units_name_each_unit_folder_and_nothing_else(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    assert store.committed_units("d", "s") == set()  # no such sequence
    frames = [random_frame(0, 3), random_frame(1, 3)]
    ingest_sources(store, "d", "synthetic", Path("/x"), [synthetic_source("s", frames)], progress=False)
    assert store.committed_units("d", "s") == {INGEST_UNIT}
    write_tracks(store, "d", "s", [random_track(1, [0, 1])], "r1", source="auto")
    write_tracks(store, "d", "s", [random_track(1, [0, 1])], "r2", source="auto")
    (store.sequence_dir("d", "s") / "notes.txt").write_text("not a unit")
    assert store.committed_units("d", "s") == {INGEST_UNIT, run_unit("r1"), run_unit("r2")}
