"""storage.ingest_summary: per-sequence states, totals and the text report of real ingests of known inputs."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from autolabel.data.types import Frame
from storage.ingest import SourceSequence, ingest_sources
from storage.ingest_summary import IngestSummary, SequenceSummary, format_ranges
from storage.layout import open_store
from tests.storage.samples import random_frame, random_track, synthetic_source

SRC = Path("/synthetic")


def _frame(index: int, points: np.ndarray, missing: bool = False) -> Frame:
    return Frame(index=index, points=points.astype(np.float32), timestamp=0.1 * index, missing=missing)


def _source_a(tag: str = "a") -> SourceSequence:
    """8 frames: missing 1, 5, 6; empty 3 (all points inf) and 4 (none recorded); 5 NaN rows in
    frame 2; the reader dropped 2 more in frame 7. 50 + 35 + 30 = 115 points kept, 17 dropped."""
    nan_rows = random_frame(2, 40).points
    nan_rows[:5, 1] = np.nan
    none = np.zeros((0, 4))
    frames = [
        random_frame(0, 50),
        _frame(1, none, missing=True),
        _frame(2, nan_rows),
        _frame(3, np.full((10, 4), np.inf)),
        _frame(4, none),
        _frame(5, none, missing=True),
        _frame(6, none, missing=True),
        random_frame(7, 30),
    ]
    tracks = (random_track(1, [0, 2, 7]), random_track(2, [2, 3]))
    source = synthetic_source("a", frames, tracks, tag=tag)
    return dataclasses.replace(source, reader_dropped=lambda i: 2 if i == 7 else 0)


def _source_b(tag: str = "b") -> SourceSequence:
    """3 frames of 20 points, no tracks; an MCAP-like reader dropped 4 (0, 0, 0) points."""
    source = synthetic_source("b", [random_frame(i, 20, seed=5) for i in range(3)], tag=tag)
    return dataclasses.replace(source, dropped_zero=4)


def test_a_first_ingest_reports_each_sequence_written_with_its_counts_and_the_totals(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    summary = ingest_sources(store, "ds", "synthetic", SRC, [_source_a(), _source_b()], progress=False)
    a, b = summary.sequences
    assert a == SequenceSummary("a", "written", 8, (1, 5, 6), (3, 4), 115, 17, None, 2, 5)
    assert b == SequenceSummary("b", "written", 3, (), (), 60, 0, 4, 0, 0)
    assert (summary.dataset, summary.source_format, summary.src, summary.store_root) == ("ds", "synthetic", SRC,
                                                                                         str(store.root))
    assert [summary.count(s) for s in ("written", "replaced", "unchanged")] == [2, 0, 0]
    assert (summary.num_frames, summary.num_missing, summary.num_empty) == (11, 3, 2)
    assert (summary.num_points, summary.dropped_nonfinite, summary.num_boxes) == (175, 17, 5)
    assert summary.describe().splitlines() == [
        f"synthetic {SRC} -> dataset 'ds' in {store.root}",
        "  a: written: 8 frames, 115 points, 2 tracks / 5 boxes; missing sweeps 1, 5-6; empty sweeps 3-4; "
        "17 NaN/inf points dropped",
        "  b: written: 3 frames, 60 points, 0 tracks / 0 boxes; 4 (0, 0, 0) points dropped",
        "2 sequences (2 written, 0 replaced, 0 unchanged), 11 frames (3 missing, 2 empty), 175 points, "
        "17 NaN/inf points dropped, 5 boxes",
    ]


def test_ingesting_again_reports_unchanged_with_the_stored_counts_and_replace_reports_replaced(
    tmp_path: Path,
) -> None:
    store = open_store(tmp_path / "store")
    first = ingest_sources(store, "ds", "synthetic", SRC, [_source_a(), _source_b()], progress=False)
    again = ingest_sources(store, "ds", "synthetic", SRC, [_source_b(), _source_a()], progress=False)
    # Source order, not store order; the counts read back from the store equal those written.
    assert [s.sequence for s in again.sequences] == ["b", "a"]
    assert [s.status for s in again.sequences] == ["unchanged", "unchanged"]
    assert [dataclasses.replace(s, status="written") for s in again.sequences] == list(first.sequences[::-1])
    assert again.describe().splitlines()[-1].startswith("2 sequences (0 written, 0 replaced, 2 unchanged), 11 frames")
    assert "  b: unchanged: 3 frames, 60 points" in again.describe()

    c = synthetic_source("c", [random_frame(0, 7), _frame(1, np.zeros((0, 4)))], tag="c")  # frame 1 empty
    swapped = ingest_sources(store, "ds", "synthetic", SRC, [_source_a("a2"), c], replace=True, progress=False)
    assert [(s.sequence, s.status) for s in swapped.sequences] == [("a", "replaced"), ("c", "written")]
    assert [swapped.count(s) for s in ("written", "replaced", "unchanged")] == [1, 1, 0]
    assert (swapped.num_frames, swapped.num_empty, swapped.num_points, swapped.num_boxes) == (10, 3, 122, 5)
    assert swapped.describe().splitlines()[2:] == [
        "  c: written: 2 frames, 7 points, 0 tracks / 0 boxes; empty sweeps 1",
        "2 sequences (1 written, 1 replaced, 0 unchanged), 10 frames (3 missing, 3 empty), 122 points, "
        "17 NaN/inf points dropped, 5 boxes",
    ]


def test_a_clean_sequence_has_no_notes_and_an_empty_ingest_has_zero_totals() -> None:
    clean = SequenceSummary("0007", "replaced", 4, (), (), 1234, 0, 0, 1, 4)
    summary = IngestSummary("kitti", "kitti", Path("/data/kitti"), Path("/store"), (clean,))
    assert summary.describe().splitlines()[1] == "  0007: replaced: 4 frames, 1234 points, 1 tracks / 4 boxes"
    empty = IngestSummary("kitti", "kitti", Path("/data/kitti"), Path("/store"), ())
    assert empty.describe() == (
        "kitti /data/kitti -> dataset 'kitti' in /store\n"
        "0 sequences (0 written, 0 replaced, 0 unchanged), 0 frames (0 missing, 0 empty), 0 points, "
        "0 NaN/inf points dropped, 0 boxes"
    )


def test_format_ranges_known_values() -> None:
    assert format_ranges(()) == ""
    assert format_ranges((4,)) == "4"
    assert format_ranges((1, 2, 3, 7)) == "1-3, 7"
    assert format_ranges((7, 1, 3, 2)) == "1-3, 7"
    assert format_ranges((0, 2, 4)) == "0, 2, 4"
    assert format_ranges((5, 6, 10, 11, 12, 20)) == "5-6, 10-12, 20"


def _expand(text: str) -> list[int]:
    values: list[int] = []
    for part in text.split(", ") if text else []:
        low, _, high = part.partition("-")
        values += range(int(low), int(high or low) + 1)
    return values


@given(st.sets(st.integers(0, 300), max_size=60))
def test_format_ranges_lists_every_index_once_in_maximal_ranges(indices: set[int]) -> None:
    text = format_ranges(tuple(indices))
    assert _expand(text) == sorted(indices)
    parts = [_expand(part) for part in text.split(", ")] if text else []
    assert all(later[0] > earlier[-1] + 1 for earlier, later in itertools.pairwise(parts))  # none could merge
