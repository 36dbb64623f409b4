"""Catalog queries: which datasets and sequences the store holds, and their frames' facts."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import duckdb

from storage.connection import sql_string
from storage.layout import INGEST_UNIT, SEED_NAME, MissingFromStore, Store
from storage.s3_store import S3Store
from storage.sequence_files import healthy_units, sequence_table_sql
from storage.store_index import files_sql, freshness, index_failed, load_index


@dataclass(frozen=True)
class DatasetInfo:
    """One dataset: its sequences, and their frames and points summed."""

    name: str
    num_sequences: int
    num_frames: int
    num_points: int


@dataclass(frozen=True)
class SequenceInfo:
    """One ingested sequence (a row of the sequences view)."""

    dataset: str
    name: str
    num_frames: int
    num_missing: int
    num_empty: int
    num_points: int
    dropped_nonfinite: int
    dropped_zero: int | None
    channels: tuple[str, ...]
    source_format: str
    source_path: str
    source_topic: str | None
    ingested_at: datetime


@dataclass(frozen=True)
class FrameInfo:
    """One frame's row of the frames view (no points)."""

    index: int
    timestamp: float
    num_points: int
    missing: bool
    dropped_nonfinite: int | None


_DATASETS = "SELECT dataset, count(*), sum(num_frames), sum(num_points) FROM {rows} GROUP BY dataset ORDER BY dataset"
_INDEXED_ROWS = """(
    SELECT dataset, num_frames, num_points FROM read_parquet({index})
    WHERE NOT list_contains(?::VARCHAR[], dataset || '/' || sequence)
    UNION ALL
    SELECT dataset, num_frames, num_points FROM {live} WHERE unit = ? AND dataset <> ?)"""


def list_datasets(conn: duckdb.DuckDBPyConnection, *, store: Store | None = None) -> list[DatasetInfo]:
    """Every dataset with at least one ingested sequence, by name.

    store: read the store's compacted index (storage.store_index) for the sequences it covers as
    they are and only the other sequences' own folders, so the cost barely grows with the store;
    without one, or when the store has no readable index, the store's views (every unit's files).
    On object storage: the commit manifests, which carry each ingest unit's counts.
    """
    if isinstance(store, S3Store):
        rows = _manifest_datasets(store)
    else:
        rows = _indexed_datasets(conn, store) if store is not None else None
    if rows is None:
        rows = conn.execute(_DATASETS.format(rows="sequences WHERE unit = ?"), [INGEST_UNIT]).fetchall()
    return [DatasetInfo(name, int(n), int(frames), int(points)) for name, n, frames, points in rows]


def _manifest_datasets(store: S3Store) -> list[tuple] | None:
    """list_datasets' rows from the commit manifests of the ingest units (one LIST; manifests are
    cached); None when one predates the counts in manifests (then: the views)."""
    totals: dict[str, list[int]] = {}
    for manifest in store.manifests():
        if manifest.unit != INGEST_UNIT or manifest.dataset == SEED_NAME:
            continue
        if manifest.frames_points is None:
            return None
        row = totals.setdefault(manifest.dataset, [0, 0, 0])
        row[0] += 1
        row[1] += manifest.frames_points[0]
        row[2] += manifest.frames_points[1]
    return [(name, *totals[name]) for name in sorted(totals)]


def _indexed_datasets(conn: duckdb.DuckDBPyConnection, store: Store) -> list[tuple] | None:
    """list_datasets' rows from the index plus the sequences it does not cover; None: no usable index."""
    index = load_index(store)
    if index is None:
        return None
    fresh = freshness(store, index)
    live = files_sql(store, "sequences", [unit for key in fresh.live for unit in healthy_units(store, *key)])
    rows = _INDEXED_ROWS.format(index=sql_string(index.path("sequences")), live=live)
    try:
        return conn.execute(_DATASETS.format(rows=rows), [fresh.stale, INGEST_UNIT, SEED_NAME]).fetchall()
    except duckdb.Error as error:
        index_failed(index, error)
        return None


_SEQUENCE_COLUMNS = (
    "dataset, sequence, num_frames, num_missing, num_empty, num_points, dropped_nonfinite, "
    "dropped_zero, channels, source_format, source_path, source_topic, ingested_at"
)


def _sequence_info(row: tuple) -> SequenceInfo:
    values = list(row)
    values[8] = tuple(values[8] or ())
    return SequenceInfo(*values)


def list_sequences(conn: duckdb.DuckDBPyConnection, dataset: str) -> list[SequenceInfo]:
    """The ingested sequences of ``dataset``, by name (empty for an unknown dataset)."""
    rows = conn.execute(
        f"SELECT {_SEQUENCE_COLUMNS} FROM sequences WHERE dataset = ? AND unit = ? ORDER BY sequence",
        [dataset, INGEST_UNIT],
    ).fetchall()
    return [_sequence_info(row) for row in rows]


@dataclass(frozen=True)
class IngestedSequence:
    """A sequence with ground truth to start labelling from, and when it was (last) ingested."""

    dataset: str
    name: str
    ingested_at: datetime


def sequences_with_ground_truth(conn: duckdb.DuckDBPyConnection, dataset: str | None = None) -> list[IngestedSequence]:
    """Every ingested sequence (of ``dataset``, or of every dataset) holding at least one ground-truth
    box, by dataset then name."""
    rows = conn.execute(
        "SELECT s.dataset, s.sequence, s.ingested_at FROM sequences s WHERE s.unit = ? AND s.dataset <> ? "
        "AND (? IS NULL OR s.dataset = ?) AND EXISTS (SELECT 1 FROM tracks t WHERE t.dataset = s.dataset "
        "AND t.sequence = s.sequence AND t.unit = ? AND t.num_boxes > 0) ORDER BY s.dataset, s.sequence",
        [INGEST_UNIT, SEED_NAME, dataset, dataset, INGEST_UNIT],
    ).fetchall()
    return [IngestedSequence(*row) for row in rows]


def get_sequence(conn: duckdb.DuckDBPyConnection, store: Store, dataset: str, sequence: str) -> SequenceInfo:
    """One ingested sequence; MissingFromStore when the store does not hold it (or its unit is damaged).

    Reads only the sequence's own folder (storage.sequence_files), not the store's globs, so its
    cost does not grow with the number of sequences in the store.
    """
    source = sequence_table_sql(store, "sequences", dataset, sequence)
    row = conn.execute(
        f"SELECT {_SEQUENCE_COLUMNS} FROM {source} WHERE dataset = ? AND sequence = ? AND unit = ?",
        [dataset, sequence, INGEST_UNIT],
    ).fetchone()
    if row is None:
        raise MissingFromStore(f"no sequence {dataset}/{sequence} in the store")
    return _sequence_info(row)


def list_frames(conn: duckdb.DuckDBPyConnection, dataset: str, sequence: str) -> list[FrameInfo]:
    """Every frame of one sequence in index order (missing sweeps included, flagged)."""
    rows = conn.execute(
        "SELECT frame, timestamp, num_points, missing, dropped_nonfinite FROM frames "
        "WHERE dataset = ? AND sequence = ? AND unit = ? ORDER BY frame",
        [dataset, sequence, INGEST_UNIT],
    ).fetchall()
    return [FrameInfo(int(i), float(t), int(n), bool(m), d) for i, t, n, m, d in rows]
