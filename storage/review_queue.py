"""The review queue: frames whose boxes a person should look at first, lowest confidence first.

A frame's confidence is the lowest score among its scored boxes (pseudo labels and auto-labels;
ground truth and human-reviewed boxes have none). Boxes of a track that already has a
correction (a human_reviewed track with the same run id and track id, storage.corrections) are
left out, so reviewing a track takes its frames off the queue. One DuckDB query over the store's
globs: it sees each unit whole or not at all; or, for the whole store or one dataset, the same
facts per unit and frame from the store's compacted index (storage.store_index) merged with that
query over the few sequences the index does not cover as they are.
"""

from __future__ import annotations

from dataclasses import dataclass

import duckdb

from storage.connection import sql_string
from storage.layout import SEED_NAME, Store
from storage.sequence_files import healthy_units, sequence_table_sql
from storage.store_index import (
    KEY_SQL,
    MERGED_FRAMES_SQL,
    StoreIndex,
    files_sql,
    freshness,
    index_failed,
    load_index,
)


@dataclass(frozen=True)
class QueuedFrame:
    """One frame to review: its lowest and mean box score, and the box with the lowest score."""

    dataset: str
    sequence: str
    frame: int
    min_score: float
    mean_score: float
    num_boxes: int
    lowest_unit: str
    lowest_track_id: int


_QUERY = """
SELECT b.dataset, b.sequence, b.frame, min(b.score), avg(b.score), count(*),
       arg_min(b.unit, b.score), arg_min(b.track_id, b.score)
FROM {boxes} AS b
WHERE b.score IS NOT NULL AND b.dataset <> ? {where}
  AND NOT EXISTS (
      SELECT 1 FROM {tracks} AS r
      WHERE r.source = 'human_reviewed' AND r.dataset = b.dataset AND r.sequence = b.sequence
        AND r.track_id = b.track_id AND r.run_id IS NOT DISTINCT FROM b.run_id)
GROUP BY b.dataset, b.sequence, b.frame
ORDER BY min(b.score), b.dataset, b.sequence, b.frame
LIMIT ?
"""

_CATEGORY = """
  AND EXISTS (
      SELECT 1 FROM {tracks} AS c
      WHERE c.dataset = b.dataset AND c.sequence = b.sequence AND c.unit = b.unit
        AND c.track_id = b.track_id AND c.category = ?)"""


def review_queue(
    conn: duckdb.DuckDBPyConnection,
    limit: int,
    dataset: str | None = None,
    sequence: str | None = None,
    category: str | None = None,
    run_id: str | None = None,
    *,
    store: Store | None = None,
) -> list[QueuedFrame]:
    """Up to ``limit`` frames, lowest confidence first (ties by dataset, sequence, frame).

    dataset/sequence: only that dataset or sequence (both None: the whole store); category /
    run_id: only boxes of tracks of that category / run (a frame's confidence is then theirs).
    store: given with both dataset and sequence, only that sequence's own folder is read
    (storage.sequence_files), so the cost does not grow with the store; given without a sequence
    or a category, the store's compacted index (storage.store_index) is read for the sequences it
    covers as they are, and only the other sequences' folders. The index has no categories: a
    category filter, no store, or no readable index read the store's views (every unit's files).
    """
    tables = {"boxes": "boxes", "tracks": "tracks"}
    if store is not None and dataset is not None and sequence is not None:
        tables = {name: sequence_table_sql(store, name, dataset, sequence) for name in tables}
    elif store is not None and sequence is None and category is None:
        found = _indexed_queue(conn, store, limit, dataset, run_id)
        if found is not None:
            return found
    return _queue(conn, tables, limit, dataset, sequence, category, run_id)


def _queue(
    conn: duckdb.DuckDBPyConnection,
    tables: dict[str, str],
    limit: int,
    dataset: str | None,
    sequence: str | None,
    category: str | None,
    run_id: str | None,
) -> list[QueuedFrame]:
    """The queue over ``tables`` (boxes and tracks: the views, or a read_parquet of some units' files)."""
    where, params = "", [SEED_NAME]
    if dataset is not None:
        where += " AND b.dataset = ?"
        params.append(dataset)
    if sequence is not None:
        where += " AND b.sequence = ?"
        params.append(sequence)
    if run_id is not None:
        where += " AND b.run_id = ?"
        params.append(run_id)
    if category is not None:
        where += _CATEGORY.format(**tables)
        params.append(category)
    rows = conn.execute(_QUERY.format(where=where, **tables), [*params, limit]).fetchall()
    return [
        QueuedFrame(d, s, int(f), float(lo), float(mean), int(n), unit, int(track))
        for d, s, f, lo, mean, n, unit, track in rows
    ]


_COLUMNS = "dataset, sequence, frame, min_score, mean_score, num_boxes, lowest_unit, lowest_track_id"
_INDEXED = "SELECT {columns} FROM {rows} WHERE NOT list_contains(?::VARCHAR[], {key}) {where}"
_ORDER = " ORDER BY min_score, dataset, sequence, frame LIMIT ?"


def _indexed_queue(
    conn: duckdb.DuckDBPyConnection, store: Store, limit: int, dataset: str | None, run_id: str | None
) -> list[QueuedFrame] | None:
    """The queue from the index plus the sequences it does not cover as they are; None: no usable index.

    A sequence is read wholly from the index or wholly from its folder, so the two parts hold
    different frames: the first ``limit`` of each, merged, are the first ``limit`` of all.
    """
    index = load_index(store)
    if index is None:
        return None
    fresh = freshness(store, index)
    live_keys = [key for key in fresh.live if dataset is None or key[0] == dataset]
    units = [unit for key in live_keys for unit in healthy_units(store, *key)]
    tables = {name: files_sql(store, name, units) for name in ("boxes", "tracks")}
    where, params = "", [fresh.stale]
    for column, value in (("dataset", dataset), ("run_id", run_id)):
        if value is not None:
            where += f" AND {column} = ?"
            params.append(value)
    if run_id is None:  # the frames file: already merged per frame, so a top-N read
        query = _INDEXED.format(columns=_COLUMNS, rows=_read(index, "frames"), key=KEY_SQL, where=where)
    else:  # the rows of that run's boxes, merged per frame here
        run_rows = "(" + _INDEXED.format(columns="*", rows=_read(index, "queue"), key=KEY_SQL, where=where) + ")"
        query = f"SELECT {_COLUMNS} FROM ({MERGED_FRAMES_SQL.format(rows=run_rows)})"
    try:
        indexed = [
            QueuedFrame(d, s, int(f), float(lo), float(mean), int(n), unit, int(track))
            for d, s, f, lo, mean, n, unit, track in conn.execute(query + _ORDER, [*params, limit]).fetchall()
        ]
        live = _queue(conn, tables, limit, dataset, None, None, run_id) if units else []
    except duckdb.Error as error:
        index_failed(index, error)
        return None
    return sorted(indexed + live, key=lambda q: (q.min_score, q.dataset, q.sequence, q.frame))[:limit]


def _read(index: StoreIndex, name: str) -> str:
    return f"read_parquet({sql_string(index.path(name))})"
