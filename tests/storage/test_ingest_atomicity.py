"""A killed or failing ingest leaves nothing visible; the next writer cleans up after it."""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from autolabel.data.types import Frame
from storage.frames import FramesWriter
from storage.ingest import ingest_kitti, ingest_sources
from storage.layout import Store, open_store
from tests.storage.samples import (
    assert_store_empty,
    committed_units,
    random_frame,
    small_kitti_root,
    synthetic_source,
)

REPO = Path(__file__).resolve().parents[2]

KILLED_INGEST = textwrap.dedent(
    """
    import dataclasses, sys, time
    from pathlib import Path
    from storage.ingest import ingest_sources
    from storage.layout import open_store
    from tests.storage.samples import random_frame, synthetic_source

    class SlowFrames:
        def __len__(self):
            return 100

        def __getitem__(self, i):
            if i == 3:
                print("midway", flush=True)
                time.sleep(120)
            return random_frame(i, 1000)

    store = open_store(sys.argv[1])
    complete = synthetic_source("first", [random_frame(i, 1000) for i in range(3)])
    slow = dataclasses.replace(synthetic_source("second", [random_frame(0, 1)]), frames=SlowFrames())
    ingest_sources(store, "d", "synthetic", Path("/x"), [complete, slow], progress=False)
    """
)


@pytest.fixture
def store(tmp_path: Path) -> Store:
    return open_store(tmp_path / "store")


def test_a_writer_failing_midway_leaves_nothing(
    kitti_layout_root: Path, tmp_path: Path, store: Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = small_kitti_root(kitti_layout_root, tmp_path / "kitti", n_frames=4)
    real_add = FramesWriter.add

    def add_until_the_third(self: FramesWriter, frame: Frame, reader_dropped: int | None = 0) -> int:
        if frame.index == 2:
            raise KeyboardInterrupt  # what Ctrl-C does inside a long ingest
        return real_add(self, frame, reader_dropped)

    monkeypatch.setattr(FramesWriter, "add", add_until_the_third)
    with pytest.raises(KeyboardInterrupt):
        ingest_kitti(store, root, "kitti", progress=False)
    assert_store_empty(store)
    monkeypatch.undo()
    summary = ingest_kitti(store, root, "kitti", progress=False)
    assert summary.sequences[0].status == "written" and summary.num_frames == 4


def test_a_killed_ingest_leaves_no_rows_and_is_cleaned_up(store: Store) -> None:
    process = subprocess.Popen(
        [sys.executable, "-c", KILLED_INGEST, str(store.root)], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        assert process.stdout is not None and process.stdout.readline().strip() == "midway"
        # The first sequence is completely staged by now, the second half-way.
        staged = [path for path in store.staging_dir.iterdir() if path.is_dir()]
        assert len(staged) == 2
        assert all(path.with_name(path.name + ".lease").is_file() for path in staged)  # each leased
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    assert committed_units(store) == []
    assert len([p for p in store.staging_dir.iterdir() if p.is_dir()]) == 2  # left-overs, invisible to readers
    ingest_sources(
        store,
        "d",
        "synthetic",
        Path("/x"),
        [synthetic_source("first", [random_frame(0, 10)])],
        progress=False,
    )
    assert committed_units(store) == ["d/first/ingest"]
    assert list(store.staging_dir.iterdir()) == []


def test_nothing_visible_until_every_sequence_is_staged(store: Store) -> None:
    class Failing:
        def __len__(self) -> int:
            return 2

        def __getitem__(self, i: int) -> Frame:
            if i == 1:
                raise OSError("disk went away")
            return random_frame(i, 10)

    good = synthetic_source("good", [random_frame(0, 10)])
    bad = dataclasses.replace(synthetic_source("bad", [random_frame(0, 10)]), frames=Failing())
    with pytest.raises(OSError, match="disk went away"):
        ingest_sources(store, "d", "synthetic", Path("/x"), [good, bad], progress=False)
    assert_store_empty(store)
