"""Runs in the store: the metrics a flow run records, and the sequences whose tracks it wrote.

Metrics are immutable Parquet files, one per ``write_run_metrics`` call, so a flow may record
some after each SEMIM round and readers see each file whole or not at all::

    ROOT/runs/run=<run_id>/metrics-<UTC time>-<random>.parquet   rows: name, value, round, recorded_at

A run's tracks live in the ``unit=run-<run_id>`` units of the sequences (storage.tracks).
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from storage.atomic import write_parquet_atomic
from storage.layout import SEED_NAME, Store, check_name

RUNS_DIR = "runs"
METRIC_SCHEMA = pa.schema(
    [
        ("name", pa.string()),
        ("value", pa.float64()),
        ("round", pa.int32()),  # SEMIM round; null for a whole-run metric
        ("recorded_at", pa.timestamp("us", tz="UTC")),
    ]
)


@dataclass(frozen=True)
class MetricRecord:
    """One recorded metric value (e.g. success / precision of an evaluation, a loss)."""

    name: str
    value: float
    round: int | None
    recorded_at: datetime


@dataclass(frozen=True)
class RunSequence:
    """A sequence that a run wrote tracks for."""

    dataset: str
    sequence: str
    num_tracks: int
    num_boxes: int


def run_dir(store: Store, run_id: str) -> Path:
    return store.root / RUNS_DIR / f"run={check_name('run id', run_id)}"


def write_run_metrics(store: Store, run_id: str, metrics: Mapping[str, float], round: int | None = None) -> Path:
    """Record ``metrics`` (name -> finite value) for run ``run_id``, atomically; returns the file."""
    for name, value in metrics.items():
        if not isinstance(name, str) or not name or not math.isfinite(float(value)):
            raise ValueError(f"metric {name!r}: names are non-empty strings, values finite numbers")
    now = datetime.now(UTC)
    folder = run_dir(store, run_id)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"metrics-{now:%Y%m%dT%H%M%S%f}-{uuid.uuid4().hex[:8]}.parquet"
    n = len(metrics)
    table = pa.table(
        {
            "name": list(metrics),
            "value": [float(v) for v in metrics.values()],
            "round": [round] * n,
            "recorded_at": [now] * n,
        },
        schema=METRIC_SCHEMA,
    )
    write_parquet_atomic(path, table)
    return path


def read_run_metrics(store: Store, run_id: str) -> list[MetricRecord]:
    """Every metric recorded for ``run_id``, oldest first; empty when none was."""
    records = []
    for path in sorted(run_dir(store, run_id).glob("metrics-*.parquet")):
        for row in pq.read_table(path).to_pylist():
            records.append(MetricRecord(row["name"], row["value"], row["round"], row["recorded_at"]))
    return sorted(records, key=lambda r: r.recorded_at)


def latest_metrics(records: list[MetricRecord]) -> dict[str, float]:
    """name -> the last value recorded under that name."""
    latest: dict[str, float] = {}
    for record in sorted(records, key=lambda r: r.recorded_at):
        latest[record.name] = record.value
    return latest


def run_sequences(conn: duckdb.DuckDBPyConnection, run_id: str) -> list[RunSequence]:
    """The sequences holding tracks of run ``run_id`` (its own units, not corrections of them)."""
    rows = conn.execute(
        "SELECT dataset, sequence, count(*), sum(num_boxes) FROM tracks "
        "WHERE unit = ? AND dataset <> ? GROUP BY dataset, sequence ORDER BY dataset, sequence",
        [f"run-{check_name('run id', run_id)}", SEED_NAME],
    ).fetchall()
    return [RunSequence(d, s, int(n), int(b or 0)) for d, s, n, b in rows]
