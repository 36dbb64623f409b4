"""The model registry: every trained tracker, its checkpoint, config, parent, data and metrics.

One immutable file per model, written once (storage.runs.write_parquet_once), beside the
checkpoint a flow trains into the model's folder::

    ROOT/models/model=<model_id>/model.parquet    1 row (MODEL_SCHEMA)
    ROOT/models/model=<model_id>/checkpoint.pt    where flows put the weights (model_checkpoint_path),
                                                  or copy_checkpoint copies a file from elsewhere

A model becomes visible when its row is written, after its checkpoint is complete; registering
an id again writes nothing, so re-running a training run adds no model. A killed training run
leaves at most a checkpoint without a row, which no query sees. The ``parent`` of a model is
the model it started from (SEMIM's mixed-training model names its pre-trained model).
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa

from storage.atomic import fsync_path, write_parquet_once
from storage.layout import SEED_NAME, MissingFromStore, Store, check_name
from storage.s3_store import S3Store

MODELS_DIR = "models"
MODEL_FILE = "model.parquet"
CHECKPOINT_FILE = "checkpoint.pt"
MODEL_SCHEMA = pa.schema(
    [
        ("model_id", pa.string()),
        ("checkpoint", pa.string()),  # absolute path
        ("config", pa.string()),  # JSON object: the configuration it was trained with
        ("parent", pa.string()),  # model id it started from; null for a model trained from scratch
        ("datasets", pa.list_(pa.string())),  # datasets it was trained on
        ("metrics", pa.map_(pa.string(), pa.float64())),
        ("run_id", pa.string()),  # the run that trained it; null when registered by hand
        ("created_at", pa.timestamp("us", tz="UTC")),
    ]
)


@dataclass(frozen=True)
class ModelRecord:
    """One registered model (a row of the models table)."""

    model_id: str
    checkpoint: Path
    config: dict[str, Any]
    parent: str | None
    datasets: tuple[str, ...]
    metrics: dict[str, float]
    run_id: str | None
    created_at: datetime


def model_dir(store: Store, model_id: str) -> Path:
    return store.root / model_key(model_id)


def model_key(model_id: str) -> str:
    """The folder of model ``model_id``'s record and checkpoint, relative to the store root."""
    return f"{MODELS_DIR}/model={check_name('model id', model_id)}"


def model_checkpoint_path(store: Store, model_id: str) -> Path:
    """Where a flow writes the checkpoint of model ``model_id`` before registering it."""
    return model_dir(store, model_id) / CHECKPOINT_FILE


def copy_checkpoint(store: Store, model_id: str, source: str | Path) -> Path:
    """Copy checkpoint file ``source`` to model ``model_id``'s folder (atomically); -> the copy.

    For a model whose weights live outside the store (a checkpoint shipped with the package):
    the store then holds everything it names. An existing copy is kept when it has the same
    size (ids of such models are named by their content, so it is the same file).
    """
    source, target = Path(source), model_checkpoint_path(store, model_id)
    if target.is_file() and target.stat().st_size == source.stat().st_size:
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.with_name(f".{target.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:12]}")
    try:
        shutil.copyfile(source, temporary)
        fsync_path(temporary)
        os.replace(temporary, target)  # a reader sees the old file or the whole new one
    finally:
        temporary.unlink(missing_ok=True)
    fsync_path(target.parent)
    return target


def register_model(
    store: Store,
    model_id: str,
    checkpoint: str | Path,
    config: Mapping[str, Any],
    parent: str | None = None,
    datasets: Sequence[str] = (),
    metrics: Mapping[str, float] | None = None,
    run_id: str | None = None,
) -> bool:
    """Record model ``model_id``; False, writing nothing, when that id is already registered.

    checkpoint: an existing file (stored as an absolute path). parent: a registered model id.
    ValueError for a missing checkpoint, an unknown parent or a bad id.
    """
    path = Path(checkpoint).expanduser().resolve()
    if not path.is_file():
        raise ValueError(f"model {model_id!r}: no checkpoint file at {path}")
    if parent is not None and store.read_record(f"{model_key(parent)}/{MODEL_FILE}", columns=["model_id"]) is None:
        raise ValueError(f"model {model_id!r}: parent model {parent!r} is not registered")
    if store.read_record(f"{model_key(model_id)}/{MODEL_FILE}", columns=["model_id"]) is not None:
        return False  # registered already: its checkpoint is not uploaded again
    # On object storage the checkpoint is uploaded beside the record, which names its URL.
    kept = store.keep_file(f"{model_key(model_id)}/{CHECKPOINT_FILE}", path)
    values = {str(k): float(v) for k, v in (metrics or {}).items()}
    row = {
        "model_id": [check_name("model id", model_id)],
        "checkpoint": [kept],
        "config": [json.dumps(dict(config), sort_keys=True, default=str)],
        "parent": [parent],
        "datasets": [list(datasets)],
        "metrics": [list(values.items())],
        "run_id": [run_id],
        "created_at": [datetime.now(UTC)],
    }
    return store.write_record(f"{model_key(model_id)}/{MODEL_FILE}", pa.table(row, schema=MODEL_SCHEMA), once=True)


def _model_record(row: dict[str, Any], checkpoint: Path | None = None) -> ModelRecord:
    metrics = row["metrics"]
    pairs = metrics.items() if isinstance(metrics, dict) else (metrics or [])
    return ModelRecord(
        model_id=row["model_id"],
        checkpoint=checkpoint if checkpoint is not None else Path(row["checkpoint"]),
        config=json.loads(row["config"]),
        parent=row["parent"],
        datasets=tuple(row["datasets"] or ()),
        metrics={str(k): float(v) for k, v in pairs},
        run_id=row["run_id"],
        created_at=row["created_at"],
    )


def get_model(store: Store, model_id: str) -> ModelRecord:
    """The registered model ``model_id``; MissingFromStore when there is none.

    Its checkpoint is a local file (on object storage: downloaded into the scratch folder once).
    """
    table = store.read_record(f"{model_key(model_id)}/{MODEL_FILE}")
    if table is None:
        known = ", ".join(m.model_id for m in list_models(store)) or "none"
        raise MissingFromStore(f"no model {model_id!r} in the store at {store.location} (registered: {known})")
    row = table.to_pylist()[0]
    return _model_record(row, store.local_file(row["checkpoint"]))


def model_lineage(store: Store, model_id: str) -> list[ModelRecord]:
    """The model and its ancestors, newest first (parent, grandparent, ...)."""
    chain = [get_model(store, model_id)]
    while chain[-1].parent is not None and len(chain) <= 1000:
        chain.append(get_model(store, chain[-1].parent))
    return chain


def create_models_view(conn: duckdb.DuckDBPyConnection, store: Store) -> None:
    """View ``models`` (MODEL_SCHEMA columns) over every registered model of ``store``.

    A zero-row seed (``models/model=_schema``, never a valid id) gives it columns before any
    model is registered.
    """
    seed = store.root / MODELS_DIR / f"model={SEED_NAME}" / MODEL_FILE
    if not seed.is_file():
        write_parquet_once(seed, MODEL_SCHEMA.empty_table())
    glob = str(store.root / MODELS_DIR / "model=*" / MODEL_FILE).replace("'", "''")
    conn.execute(f"CREATE OR REPLACE VIEW models AS SELECT * FROM read_parquet('{glob}', hive_partitioning = false)")


def list_models(store: Store, dataset: str | None = None) -> list[ModelRecord]:
    """Every registered model (trained on ``dataset``, when given), oldest first.

    On object storage the checkpoints are named by URL, not downloaded (get_model downloads one).
    """
    if isinstance(store, S3Store):
        keys = [key for key in store.list_records(f"{MODELS_DIR}/") if key.endswith(f"/{MODEL_FILE}")]
        rows = [row for key in keys if (t := store.read_record(key)) is not None for row in t.to_pylist()]
        chosen = [row for row in rows if dataset is None or dataset in (row["datasets"] or ())]
        return [_model_record(row) for row in sorted(chosen, key=lambda r: (r["created_at"], r["model_id"]))]
    conn = duckdb.connect(":memory:")
    create_models_view(conn, store)
    query = "SELECT * FROM models"
    params: list[object] = []
    if dataset is not None:
        query += " WHERE list_contains(datasets, ?)"
        params.append(dataset)
    table = conn.sql(query + " ORDER BY created_at, model_id", params=params).to_arrow_table()
    return [_model_record(row) for row in table.to_pylist()]
