"""Compacting the store's index (storage.store_index): write a new generation from what changed.

``compact`` reads only the sequences the newest generation does not cover as they are, checks
their units (storage.unit_health) and carries the other sequences' rows over; ``full`` rebuilds
from every unit. ``autolabel store compact`` runs it; it is idempotent.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import duckdb
import pyarrow as pa

from storage.atomic import write_parquet_atomic
from storage.connection import sql_string
from storage.layout import INGEST_UNIT, SEED_NAME, Store
from storage.store_index import (
    COVERED_SCHEMA,
    FRAMES_SCHEMA,
    KEY_SQL,
    MERGED_FRAMES_SQL,
    QUEUE_SCHEMA,
    SEQUENCES_SCHEMA,
    SequenceKey,
    StoreIndex,
    files_sql,
    index_dir,
    index_generations_in,
    load_index,
    sequence_folders,
)
from storage.unit_health import UnitRef, check_unit, unit_stamp

SETTLE_S = 2.0
"""Seconds a sequence folder must be unchanged before it is indexed (compact's ``settle_s``)."""
_STALE_PARTIAL_S = 600.0  # an unfinished generation older than this is a killed compaction's


def _list_sequence(store: Store, key: SequenceKey) -> tuple[list[UnitRef], bool]:
    """The units of one sequence folder, and whether every one of them is whole."""
    folder = store.sequence_dir(*key)
    units, whole = [], True
    try:
        names = sorted(name for name in os.listdir(folder) if name.startswith("unit="))
    except (FileNotFoundError, NotADirectoryError):
        return [], False
    for name in names:
        unit = UnitRef(key[0], key[1], name[len("unit=") :], folder / name)
        stamp = unit_stamp(unit.folder)
        if stamp is None or check_unit(unit, stamp) is not None:
            whole = False  # gone meanwhile or damaged: this sequence is read live
            continue
        units.append(unit)
    return units, whole


QUEUE_ROWS_SQL = """
SELECT b.dataset, b.sequence, b.unit, b.frame, b.run_id, min(b.score) AS min_score, avg(b.score) AS mean_score,
       sum(b.score) AS sum_score, count(*) AS num_boxes, arg_min(b.track_id, b.score) AS lowest_track_id
FROM {boxes} AS b
WHERE b.score IS NOT NULL AND b.dataset <> ?
  AND NOT EXISTS (
      SELECT 1 FROM {tracks} AS r
      WHERE r.source = 'human_reviewed' AND r.dataset = b.dataset AND r.sequence = b.sequence
        AND r.track_id = b.track_id AND r.run_id IS NOT DISTINCT FROM b.run_id)
GROUP BY b.dataset, b.sequence, b.unit, b.frame, b.run_id
"""
"""Per (unit, frame, run id): the review queue's facts of the boxes not yet reviewed (storage.review_queue)."""


def compact(store: Store, *, full: bool = False, settle_s: float = SETTLE_S) -> tuple[StoreIndex, bool]:
    """Write a new generation when the newest one does not cover the store as it is; (newest, written).

    Idempotent: an index that covers every sequence folder at its current mtime is kept. Only the
    sequences the newest generation does not cover as they are (new, changed, not indexed) are
    read and their units checked (storage.unit_health); the others' rows are carried over, so a
    compaction after a flow costs about what that flow changed plus one copy of the index. full:
    rebuild from every unit, each checked (what finds a unit damaged in place since it was
    indexed). A sequence with a damaged unit is recorded as not indexed, and so is one whose folder
    changed less than ``settle_s`` before the compaction started: folder mtimes are coarse (a
    few ms), so a commit in the same tick as the change before it would leave the mtime as
    recorded (git's "racy clean" problem). Older generations but the previous one are removed
    afterwards (a reader may still be reading the previous one).
    """
    current = load_index(store)
    if current is not None and not full and _is_current(current, sequence_folders(store)):
        return current, False
    settled_before = time.time_ns() - int(settle_s * 1e9)
    folders = sequence_folders(store)
    kept = {}  # sequences whose rows are carried over from the current generation
    if current is not None and not full:
        kept = {key: entry for key, entry in current.covered.items() if entry[1] and folders.get(key) == entry[0]}
    covered: list[tuple[str, str, int, bool, bool]] = []
    units: list[UnitRef] = []
    for key in sorted(folders):
        if key in kept:
            covered.append((*key, *kept[key]))
            continue
        try:
            mtime = store.sequence_dir(*key).stat().st_mtime_ns  # before listing: a commit after it is seen
        except FileNotFoundError:
            continue
        found, whole = _list_sequence(store, key)
        covered.append((*key, mtime, whole and mtime <= settled_before, not whole))
        if covered[-1][3]:
            units += found
    dropped = [f"{d}/{s}" for d, s in current.covered if (d, s) not in kept] if kept else []
    sequences, queue = _rows(store, units, current if kept else None, dropped)
    folder = index_dir(store)
    generation = f"{time.time_ns():020d}"
    index = StoreIndex(folder, generation, {(d, s): (m, i, x) for d, s, m, i, x in covered})
    write_parquet_atomic(index.path("sequences"), sequences.cast(SEQUENCES_SCHEMA))
    write_parquet_atomic(index.path("queue"), queue.cast(QUEUE_SCHEMA))
    write_parquet_atomic(index.path("frames"), _merged_frames(queue))
    columns = list(zip(*covered, strict=True)) if covered else [[]] * len(COVERED_SCHEMA)
    write_parquet_atomic(index.path("covered"), pa.table(columns, schema=COVERED_SCHEMA))  # last: finished
    _remove_old(folder, generation)
    return index, True


def _rows(
    store: Store, units: list[UnitRef], previous: StoreIndex | None, dropped: list[str]
) -> tuple[pa.Table, pa.Table]:
    """The sequences and queue rows of ``units``, plus those of ``previous`` but the ``dropped`` sequences'."""
    conn = duckdb.connect(":memory:")
    new_sequences = (
        "SELECT dataset, sequence, num_frames, num_points FROM "
        + files_sql(store, "sequences", units)
        + " WHERE unit = ? AND dataset <> ?"
    )
    new_queue = QUEUE_ROWS_SQL.format(boxes=files_sql(store, "boxes", units), tracks=files_sql(store, "tracks", units))
    params: list[object] = [INGEST_UNIT, SEED_NAME]
    if previous is not None:
        carried = " UNION ALL SELECT * FROM read_parquet({}) WHERE NOT list_contains(?::VARCHAR[], " + KEY_SQL + ")"
        new_sequences += carried.format(sql_string(previous.path("sequences")))
        new_queue += carried.format(sql_string(previous.path("queue")))
        params.append(dropped)
    sequences = conn.sql(new_sequences + " ORDER BY dataset, sequence", params=params).to_arrow_table()
    queue = conn.sql(new_queue, params=[SEED_NAME, *params[2:]]).to_arrow_table()
    return sequences, queue


def _merged_frames(queue: pa.Table) -> pa.Table:
    """The ``frames`` file's rows: ``queue`` merged per frame, lowest first (as the queue sorts)."""
    conn = duckdb.connect(":memory:")
    conn.register("queue_rows", queue)
    order = " ORDER BY min_score, dataset, sequence, frame"
    return conn.sql(MERGED_FRAMES_SQL.format(rows="queue_rows") + order).to_arrow_table().cast(FRAMES_SCHEMA)


def _is_current(index: StoreIndex, folders: dict[SequenceKey, int]) -> bool:
    """Whether compacting again would write what ``index`` holds: every folder as recorded, and
    every sequence not indexed left out for a damaged unit, not for having just changed."""
    recorded = {key: mtime for key, (mtime, _, _) in index.covered.items()}
    return folders == recorded and all(indexed or damaged for _, indexed, damaged in index.covered.values())


def _remove_old(folder: Path, newest: str) -> None:
    """Remove generations older than the one before ``newest``, and unfinished ones a killed compaction left."""
    finished = index_generations_in(folder)
    keep = set(finished[-2:]) | {newest}
    now = time.time()
    for name in os.listdir(folder):
        generation = name.split(".", 1)[0]
        if generation in keep or name.startswith("."):
            continue
        path = folder / name
        unfinished_young = generation not in finished and now - path.stat().st_mtime < _STALE_PARTIAL_S
        if not unfinished_young and generation < newest:
            path.unlink(missing_ok=True)
