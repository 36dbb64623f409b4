"""Runs in the store: what a flow run was, its status, its metrics and the sequences it wrote.

Every file is immutable and written atomically, so readers see each whole or not at all::

    ROOT/runs/run=<run_id>/run.parquet                       1 row: flow, parameters (JSON), created_at
    ROOT/runs/run=<run_id>/status-<UTC time>-<random>.parquet  1 row: status, at, message
    ROOT/runs/run=<run_id>/metrics-<UTC time>-<random>.parquet rows: name, value, round, recorded_at
    ROOT/runs/run=<run_id>/metrics-<step>.parquet              the same, written once per step

``run.parquet`` is written once, by the first start of a run id; a later start of the same id
must name the same flow and parameters. A run's status is its latest status row ("running",
"completed", "failed"); a run killed without a chance to say so stays "running". A flow that
finds its run id completed does nothing again, so re-running a run id adds no row anywhere.
A run's tracks live in the ``unit=run-<run_id>`` units of the sequences (storage.tracks).
"""

from __future__ import annotations

import json
import math
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, get_args

import duckdb
import pyarrow as pa

from storage.atomic import write_parquet_once
from storage.layout import SEED_NAME, Store, check_name
from storage.s3_store import S3Store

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
    return store.root / run_key(run_id)


def run_key(run_id: str) -> str:
    """The folder of run ``run_id``'s records, relative to the store root (storage.layout records)."""
    return f"{RUNS_DIR}/run={check_name('run id', run_id)}"


def write_run_metrics(store: Store, run_id: str, metrics: Mapping[str, float], round: int | None = None) -> str:
    """Record ``metrics`` (name -> finite value) for run ``run_id``, atomically; returns the record's key."""
    for name, value in metrics.items():
        if not isinstance(name, str) or not name or not math.isfinite(float(value)):
            raise ValueError(f"metric {name!r}: names are non-empty strings, values finite numbers")
    now = datetime.now(UTC)
    key = f"{run_key(run_id)}/metrics-{now:%Y%m%dT%H%M%S%f}-{uuid.uuid4().hex[:8]}.parquet"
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
    store.write_record(key, table)
    return key


def read_run_metrics(store: Store, run_id: str) -> list[MetricRecord]:
    """Every metric recorded for ``run_id``, oldest first; empty when none was."""
    records = []
    for key in store.list_records(f"{run_key(run_id)}/metrics-"):
        table = store.read_record(key)
        for row in table.to_pylist() if table is not None else ():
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


RunStatus = Literal["running", "completed", "failed"]
RUN_STATUSES: tuple[str, ...] = get_args(RunStatus)
RUN_FILE = "run.parquet"
RUN_SCHEMA = pa.schema(
    [
        ("run_id", pa.string()),
        ("flow", pa.string()),
        ("parameters", pa.string()),  # JSON object, keys sorted
        ("created_at", pa.timestamp("us", tz="UTC")),
    ]
)
STATUS_SCHEMA = pa.schema(
    [
        ("status", pa.string()),
        ("at", pa.timestamp("us", tz="UTC")),
        ("message", pa.string()),  # why a run failed; null otherwise
    ]
)


class RunConflict(ValueError):
    """A run id started again with another flow or other parameters than its first start."""


@dataclass(frozen=True)
class RunRecord:
    """One run: what it is, its latest status and when, and the latest value of each metric.

    started_at: the latest "running" row; finished_at: the "completed"/"failed" row after it
    (None while running).
    """

    run_id: str
    flow: str
    parameters: dict[str, Any]
    status: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    message: str | None
    metrics: dict[str, float]


def parameters_json(parameters: Mapping[str, Any]) -> str:
    """The canonical JSON of flow parameters (sorted keys; paths and other objects as strings)."""
    return json.dumps(dict(parameters), sort_keys=True, default=str)


def record_run_start(store: Store, run_id: str, flow: str, parameters: Mapping[str, Any]) -> RunRecord:
    """Mark run ``run_id`` of ``flow`` as running (first start: also record what it is).

    A completed run is returned as it is and nothing is written (re-running it must change
    nothing). RunConflict when the run id was first started with another flow or parameters.
    """
    encoded = parameters_json(parameters)
    header = {"run_id": [run_id], "flow": [flow], "parameters": [encoded], "created_at": [datetime.now(UTC)]}
    store.write_record(f"{run_key(run_id)}/{RUN_FILE}", pa.table(header, schema=RUN_SCHEMA), once=True)
    existing = read_run(store, run_id)
    if existing is None:  # run.parquet was just written: the run can be read
        raise RuntimeError(f"run {run_id!r}: the run record vanished right after it was written")
    if existing.flow != flow or parameters_json(existing.parameters) != encoded:
        raise RunConflict(
            f"run id {run_id!r} was started as {existing.flow} with parameters {existing.parameters}; "
            f"it cannot be re-run as {flow} with {json.loads(encoded)} (use another run id)"
        )
    if existing.status == "completed":
        return existing
    record_run_status(store, run_id, "running")
    return read_run(store, run_id) or existing


def record_run_status(store: Store, run_id: str, status: RunStatus, message: str | None = None) -> str:
    """Append a status row to a started run; returns the key of the record written."""
    folder = run_key(run_id)
    if status not in RUN_STATUSES:
        raise ValueError(f"run status {status!r} is not one of {RUN_STATUSES}")
    if store.read_record(f"{folder}/{RUN_FILE}", columns=["run_id"]) is None:
        raise ValueError(f"run {run_id!r} was never started (no {RUN_FILE} in {folder})")
    now = datetime.now(UTC)
    key = f"{folder}/status-{now:%Y%m%dT%H%M%S%f}-{uuid.uuid4().hex[:8]}.parquet"
    row = {"status": [status], "at": [now], "message": [message]}
    store.write_record(key, pa.table(row, schema=STATUS_SCHEMA))
    return key


def write_run_metrics_once(
    store: Store, run_id: str, step: str, metrics: Mapping[str, float], round: int | None = None
) -> bool:
    """Record ``metrics`` of one ``step`` of a run (e.g. "pretrain") unless that step already did.

    Returns False, writing nothing, when the step's metrics are there: a re-run or a retried
    task duplicates no metric row.
    """
    for name, value in metrics.items():
        if not isinstance(name, str) or not name or not math.isfinite(float(value)):
            raise ValueError(f"metric {name!r}: names are non-empty strings, values finite numbers")
    now = datetime.now(UTC)
    n = len(metrics)
    table = pa.table(
        {"name": list(metrics), "value": [float(v) for v in metrics.values()], "round": [round] * n,
         "recorded_at": [now] * n},
        schema=METRIC_SCHEMA,
    )  # fmt: skip
    return store.write_record(f"{run_key(run_id)}/metrics-{check_name('step', step)}.parquet", table, once=True)


def _record(header: dict[str, Any], statuses: list[dict[str, Any]], metrics: dict[str, float]) -> RunRecord:
    statuses = sorted(statuses, key=lambda row: row["at"])
    latest = statuses[-1] if statuses else None
    started = [row["at"] for row in statuses if row["status"] == "running"]
    finished = latest["at"] if latest is not None and latest["status"] != "running" else None
    return RunRecord(
        run_id=header["run_id"],
        flow=header["flow"],
        parameters=json.loads(header["parameters"]),
        status=latest["status"] if latest is not None else "running",
        created_at=header["created_at"],
        started_at=started[-1] if started else None,
        finished_at=finished,
        message=latest["message"] if latest is not None else None,
        metrics=metrics,
    )


def read_run(store: Store, run_id: str) -> RunRecord | None:
    """Run ``run_id`` as recorded, or None when it was never started."""
    folder = run_key(run_id)
    header = store.read_record(f"{folder}/{RUN_FILE}")
    if header is None:
        return None
    tables = [store.read_record(key) for key in store.list_records(f"{folder}/status-")]
    statuses = [row for table in tables if table is not None for row in table.to_pylist()]
    return _record(header.to_pylist()[0], statuses, latest_metrics(read_run_metrics(store, run_id)))


def list_runs(store: Store, flow: str | None = None, status: str | None = None) -> list[RunRecord]:
    """Every recorded run (of ``flow``, in ``status``, when given), oldest first; one DuckDB query
    (on object storage: a listing and a read per run)."""
    if isinstance(store, S3Store):
        ids = sorted({key.split("/")[1].removeprefix("run=") for key in store.list_records(f"{RUNS_DIR}/")
                      if key.endswith(f"/{RUN_FILE}")})  # fmt: skip
        records = [record for record in (read_run(store, run_id) for run_id in ids) if record is not None]
        chosen = [r for r in records if flow in (None, r.flow) and status in (None, r.status)]
        return sorted(chosen, key=lambda r: (r.created_at, r.run_id))
    conn = duckdb.connect(":memory:")
    create_runs_views(conn, store)
    query = "SELECT run_id FROM runs WHERE (? IS NULL OR flow = ?) AND (? IS NULL OR status = ?)"
    rows = conn.execute(query + " ORDER BY created_at, run_id", [flow, flow, status, status]).fetchall()
    ids = [row[0] for row in rows]
    return [record for record in (read_run(store, run_id) for run_id in ids) if record is not None]


def _seed(path: Path, schema: pa.Schema) -> str:
    """A zero-row file of ``schema`` at ``path`` (a glob's columns without runs) -> the glob of its kind."""
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        write_parquet_once(path, schema.empty_table())
    return str(path.parent.parent / "run=*" / path.name.replace(SEED_NAME, "*"))


def create_runs_views(conn: duckdb.DuckDBPyConnection, store: Store) -> None:
    """Views ``runs`` (run_id, flow, parameters, created_at, status, updated_at) and ``run_metrics``
    (run_id, name, value, round, recorded_at) over ``store``'s run files; the store's
    ``runs/run=_schema`` seed files give them their columns before any run exists."""
    seeds = store.root / RUNS_DIR / f"run={SEED_NAME}"
    runs_glob = _seed(seeds / RUN_FILE, RUN_SCHEMA)
    status_glob = _seed(seeds / f"status-{SEED_NAME}.parquet", STATUS_SCHEMA)
    metrics_glob = _seed(seeds / f"metrics-{SEED_NAME}.parquet", METRIC_SCHEMA)

    def source(glob: str) -> str:
        quoted = "'" + glob.replace("'", "''") + "'"
        return f"read_parquet({quoted}, hive_partitioning = true, hive_types = {{'run': VARCHAR}})"

    # "at" is quoted: it is an SQL keyword.
    conn.execute(
        "CREATE OR REPLACE VIEW runs AS "
        'WITH status AS (SELECT run AS run_id, status, "at", '
        f'row_number() OVER (PARTITION BY run ORDER BY "at" DESC) AS latest FROM {source(status_glob)}) '
        "SELECT r.run_id, r.flow, r.parameters, r.created_at, coalesce(s.status, 'running') AS status, "
        'coalesce(s."at", r.created_at) AS updated_at '
        f"FROM {source(runs_glob)} r LEFT JOIN status s ON s.run_id = r.run_id AND s.latest = 1"
    )
    conn.execute(
        "CREATE OR REPLACE VIEW run_metrics AS SELECT run AS run_id, name, value, round, recorded_at "
        f"FROM {source(metrics_glob)}"
    )


@dataclass(frozen=True)
class RunLabelStatistics:
    """The boxes one run wrote for one sequence: counts and their confidence.

    mean_score: mean per-box score (None when no box has one); low_score: boxes scored below 0.5.
    """

    dataset: str
    sequence: str
    num_tracks: int
    num_boxes: int
    mean_score: float | None
    low_score: int


def run_label_statistics(conn: duckdb.DuckDBPyConnection, run_id: str) -> list[RunLabelStatistics]:
    """Per sequence, what run ``run_id`` wrote in its own units (one DuckDB query), by name."""
    rows = conn.execute(
        "SELECT dataset, sequence, count(DISTINCT track_id), count(*), avg(score), "
        "count(*) FILTER (WHERE score < 0.5) FROM boxes WHERE unit = ? AND dataset <> ? "
        "GROUP BY dataset, sequence ORDER BY dataset, sequence",
        [f"run-{check_name('run id', run_id)}", SEED_NAME],
    ).fetchall()
    return [
        RunLabelStatistics(d, s, int(t), int(b), None if m is None else float(m), int(low))
        for d, s, t, b, m, low in rows
    ]
