"""The review queue: frames whose boxes a person should look at first, lowest confidence first.

A frame's confidence is the lowest score among its scored boxes (pseudo labels and auto-labels;
ground truth and human-reviewed boxes have none). Boxes of a track that already has a
correction (a human_reviewed track with the same run id and track id, storage.corrections) are
left out, so reviewing a track takes its frames off the queue. One DuckDB query over the store's
globs: it sees each unit whole or not at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import duckdb

from storage.layout import SEED_NAME, Store
from storage.sequence_files import sequence_table_sql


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
    (storage.sequence_files), so the cost does not grow with the store; else the store's views.
    """
    tables = {"boxes": "boxes", "tracks": "tracks"}
    if store is not None and dataset is not None and sequence is not None:
        tables = {name: sequence_table_sql(store, name, dataset, sequence) for name in tables}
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
