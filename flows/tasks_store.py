"""I/O tasks over the store: list, read and write sequences, tracks, models and metrics.

Each is a thin typed wrapper over one storage call and retries on I/O errors (the store may be
a network share; flows.io_retries). Reads return lazy sequences (frames read when used); writes are idempotent (a write
unit, model or metric step that is already there is left as it is), so a retry or a re-run
never duplicates rows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from prefect import task

from autolabel.data.types import BoxSource, LabelledSequence, Track
from autolabel.errors import InputError
from autolabel.semi.pseudo_label import FirstBoxes, first_boxes_of
from flows.io_retries import IO_RETRIES
from flows.run_records import child_run_id
from storage.connection import connect
from storage.corrections import read_corrections
from storage.datasets import list_sequences, sequences_with_ground_truth
from storage.frames import read_sequence
from storage.layout import MissingFromStore, Store, run_unit
from storage.models import ModelRecord, get_model, list_models, register_model
from storage.runs import (
    RunLabelStatistics,
    latest_metrics,
    list_runs,
    read_run,
    read_run_metrics,
    run_label_statistics,
    write_run_metrics_once,
)
from storage.tracks import read_tracks, write_tracks


@task(**IO_RETRIES)
def dataset_sequences(store: Store, dataset: str, names: list[str] | None = None) -> list[str]:
    """The ingested sequences of ``dataset`` (all, or ``names`` in that order); InputError if absent."""
    stored = [info.name for info in list_sequences(connect(store), dataset)]
    if not stored:
        raise InputError(None, f"dataset {dataset!r} holds no ingested sequence in the store at {store.location}")
    missing = [name for name in names or [] if name not in stored]
    if missing:
        raise InputError(None, f"dataset {dataset!r} has no sequence {', '.join(missing)} (it has {', '.join(stored)})")
    return list(names) if names else stored


def _tracks(store: Store, dataset: str, sequence: str, run_id: str | None, source: BoxSource | None) -> list[Track]:
    conn = connect(store)
    if run_id is not None:
        return read_tracks(conn, dataset, sequence, run_id=run_id, source=source)
    return read_tracks(conn, dataset, sequence, source=source or "ground_truth")


@task(**IO_RETRIES)
def read_labelled(
    store: Store, dataset: str, sequences: list[str], run_id: str | None = None, source: BoxSource | None = None
) -> list[LabelledSequence]:
    """Sequences with their tracks: ground truth, or the tracks of run ``run_id`` (frames lazy)."""
    return [
        LabelledSequence(read_sequence(store, dataset, name), tuple(_tracks(store, dataset, name, run_id, source)))
        for name in sequences
    ]


@task(**IO_RETRIES)
def read_reviewed(store: Store, dataset: str, sequences: list[str]) -> list[LabelledSequence]:
    """The sequences of ``dataset`` that hold corrections, each with its corrected tracks (the latest
    correction of each object, storage.corrections): what review adds to SEMIM's labelled data."""
    conn = connect(store)
    found = [(name, read_corrections(conn, dataset, name)) for name in sequences]
    return [LabelledSequence(read_sequence(store, dataset, name), tuple(tracks)) for name, tracks in found if tracks]


@task(**IO_RETRIES)
def read_first_boxes(
    store: Store, dataset: str, sequence: str, init_run_id: str | None = None, to_end: bool = False
) -> FirstBoxes:
    """An unlabelled sequence: only each track's first box (of run ``init_run_id``, else ground truth).

    to_end: follow each object to the sequence's last frame instead of over its labelled span.
    """
    labelled = LabelledSequence(
        read_sequence(store, dataset, sequence), tuple(_tracks(store, dataset, sequence, init_run_id, None))
    )
    return first_boxes_of(labelled, to_sequence_end=to_end)


@task(**IO_RETRIES)
def read_init_tracks(store: Store, dataset: str, sequence: str, init_run_id: str | None = None) -> list[Track]:
    """The tracks to start from: run ``init_run_id``'s, else the ground truth."""
    return _tracks(store, dataset, sequence, init_run_id, None)


@task(**IO_RETRIES)
def store_tracks(
    store: Store,
    dataset: str,
    sequence: str,
    tracks: list[Track],
    run_id: str,
    source: BoxSource,
    model_id: str | None = None,
    round: int | None = None,
) -> bool:
    """Commit ``tracks`` as run ``run_id``'s unit of the sequence; False when it was there already."""
    return write_tracks(store, dataset, sequence, tracks, run_id, source=source, model_id=model_id, round=round)


@task(**IO_RETRIES)
def find_model(store: Store, model_id: str) -> ModelRecord | None:
    """The registered model ``model_id``, or None when it is not registered (yet)."""
    try:
        return get_model(store, model_id)
    except MissingFromStore:
        return None


@task(**IO_RETRIES)
def require_model(store: Store, model_id: str) -> ModelRecord:
    """The registered model ``model_id``; InputError naming the registered ones when absent."""
    try:
        return get_model(store, model_id)
    except MissingFromStore as error:
        raise InputError(None, str(error)) from error


@task(**IO_RETRIES)
def store_model(
    store: Store,
    model_id: str,
    checkpoint: Path,
    config: dict[str, Any],
    parent: str | None,
    datasets: list[str],
    metrics: dict[str, float],
    run_id: str,
) -> ModelRecord:
    """Register the model (once) and return its record."""
    register_model(store, model_id, checkpoint, config, parent, datasets, metrics, run_id)
    return get_model(store, model_id)


@task(**IO_RETRIES)
def store_metrics(
    store: Store, run_id: str, step: str, metrics: Mapping[str, float], round: int | None = None
) -> dict[str, float]:
    """Record the finite ``metrics`` of one step of the run (once); returns what was recorded."""
    finite = {k: float(v) for k, v in metrics.items() if math.isfinite(float(v))}
    write_run_metrics_once(store, run_id, step, finite, round)
    return finite


@task(**IO_RETRIES)
def sequences_written(store: Store, dataset: str, sequences: list[str], run_id: str) -> list[str]:
    """Those of ``sequences`` that run ``run_id`` already committed tracks for (a re-run skips them)."""
    unit = run_unit(run_id)
    return [name for name in sequences if unit in store.committed_units(dataset, name)]


@task(**IO_RETRIES)
def run_statistics(store: Store, run_id: str) -> list[RunLabelStatistics]:
    """Per sequence, the tracks, boxes and confidence that run ``run_id`` wrote."""
    return run_label_statistics(connect(store), run_id)


def summarize_statistics(statistics: list[RunLabelStatistics]) -> dict[str, float]:
    """Totals over sequences: sequences, tracks, boxes, box-weighted mean score, share scored < 0.5."""
    boxes = sum(s.num_boxes for s in statistics)
    scored = [(s.mean_score, s.num_boxes) for s in statistics if s.mean_score is not None]
    weight = sum(n for _, n in scored)
    summary = {
        "sequences": float(len(statistics)),
        "tracks": float(sum(s.num_tracks for s in statistics)),
        "boxes": float(boxes),
        "low_score_fraction": sum(s.low_score for s in statistics) / boxes if boxes else 0.0,
    }
    if weight:
        summary["mean_score"] = sum(m * n for m, n in scored) / weight
    return summary


@task(**IO_RETRIES)
def run_metrics(store: Store, run_id: str) -> dict[str, float]:
    """The latest value of each metric recorded for run ``run_id``."""
    return latest_metrics(read_run_metrics(store, run_id))


@task(**IO_RETRIES)
def latest_model(store: Store) -> ModelRecord | None:
    """The most recently registered model, or None when there is none."""
    models = list_models(store)
    return models[-1] if models else None


@task(**IO_RETRIES)
def sequences_to_label(store: Store, run_id: str, flow: str, dataset: str | None = None) -> dict[str, list[str]]:
    """dataset -> its sequences ingested since the last run: those with ground-truth tracks to start
    from that no other completed run of ``flow`` with this run's parameters labelled after their
    (latest) ingest. A run labels dataset D as subflow run "<run id>.D" (flows.run_records.child_run_id).

    Going by the units the runs committed, not by clock windows, no ingest is missed (one that
    commits while a run is listing is simply left to the next run) and a re-ingested sequence
    is labelled again.
    """
    current = read_run(store, run_id)
    if current is None:
        raise RuntimeError(f"run {run_id!r} has not been started in the store")
    done = {
        r.run_id: r.started_at or r.created_at
        for r in list_runs(store, flow=flow, status="completed")
        if r.parameters == current.parameters and r.run_id != run_id
    }
    found: dict[str, list[str]] = {}
    for ingested in sequences_with_ground_truth(connect(store), dataset):
        units = store.committed_units(ingested.dataset, ingested.name)
        labelled = any(
            run_unit(child_run_id(other, ingested.dataset)) in units and started >= ingested.ingested_at
            for other, started in done.items()
        )
        if not labelled:
            found.setdefault(ingested.dataset, []).append(ingested.name)
    return found
