"""Catalog queries: which datasets and sequences the store holds, and their frames' facts."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import duckdb

from storage.layout import INGEST_UNIT, MissingFromStore, Store
from storage.sequence_files import sequence_table_sql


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


def list_datasets(conn: duckdb.DuckDBPyConnection) -> list[DatasetInfo]:
    """Every dataset with at least one ingested sequence, by name."""
    rows = conn.execute(
        "SELECT dataset, count(*), sum(num_frames), sum(num_points) FROM sequences "
        "WHERE unit = ? GROUP BY dataset ORDER BY dataset",
        [INGEST_UNIT],
    ).fetchall()
    return [DatasetInfo(name, int(n), int(frames), int(points)) for name, n, frames, points in rows]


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
