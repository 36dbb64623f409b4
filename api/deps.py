"""What routes depend on, as ``Annotated`` aliases: the app's state, a sequence's snapshot and
track index, and the track filters shared by the track, frame and export routes.

DuckDB cursors are per thread (storage.connection.ThreadCursors), and FastAPI may run a
dependency and its route on different threads, so routes take ``state.cursor()`` themselves.
"""

from __future__ import annotations

import asyncio
import threading
from dataclasses import dataclass, field
from typing import Annotated

import duckdb
from fastapi import Depends, Path, Query, Request
from fastapi.concurrency import run_in_threadpool

from api.ids import RUN_ID_PATTERN, SEQUENCE_ID_EXAMPLE, SEQUENCE_ID_PATTERN, parse_sequence_id
from api.limits import KeyRateLimiter
from api.runs_backend import RunsBackend
from api.schemas.tracks import Source
from api.settings import Settings
from api.track_index import TrackFilter, TrackIndex, TrackIndexCache
from storage.api_keys import KeyRing
from storage.connection import ThreadCursors
from storage.layout import Store
from storage.sequence_snapshot import SequenceSnapshot, SnapshotCache


@dataclass
class AppState:
    """Everything create_app builds once and the routes share."""

    settings: Settings
    store: Store
    cursors: ThreadCursors
    snapshots: SnapshotCache
    indexes: TrackIndexCache
    keys: KeyRing
    run_limiter: KeyRateLimiter
    correction_limiter: KeyRateLimiter
    export_limiter: KeyRateLimiter
    runs: RunsBackend | None
    exports: threading.BoundedSemaphore  # MCAP exports being written (each reads every frame)
    # POST /runs counts the unfinished runs and starts one under this lock, so concurrent
    # requests cannot all pass the count before any start (the queue limit holds in-process).
    run_start: asyncio.Lock = field(default_factory=asyncio.Lock)

    def cursor(self) -> duckdb.DuckDBPyConnection:
        """The calling thread's DuckDB cursor over the store's views."""
        return self.cursors.get()


def _state(request: Request) -> AppState:
    return request.app.state.autolabel


StateDep = Annotated[AppState, Depends(_state)]
SequenceIdPath = Annotated[
    str,
    Path(
        pattern=SEQUENCE_ID_PATTERN,
        description="Sequence id DATASET:SEQUENCE.",
        examples=[SEQUENCE_ID_EXAMPLE],
    ),
]


async def _snapshot(state: StateDep, sequence_id: SequenceIdPath) -> SequenceSnapshot:
    dataset, sequence = parse_sequence_id(sequence_id)
    # While one request reads a newly committed unit, the others get the previous whole snapshot.
    cached = state.snapshots.current_or_loading(dataset, sequence)
    if cached is not None:
        return cached
    return await run_in_threadpool(state.snapshots.get, dataset, sequence)


SnapshotDep = Annotated[SequenceSnapshot, Depends(_snapshot)]


async def _index(state: StateDep, snapshot: SnapshotDep) -> TrackIndex:
    return state.indexes.get(snapshot)


IndexDep = Annotated[TrackIndex, Depends(_index)]


async def _track_filter(
    category: Annotated[str | None, Query(max_length=64, description="Only this category, e.g. Car.")] = None,
    source: Annotated[Source | None, Query(description="Only boxes of this origin.")] = None,
    run_id: Annotated[str | None, Query(pattern=RUN_ID_PATTERN, description="Only this run's tracks.")] = None,
    model_id: Annotated[str | None, Query(max_length=128, description="Only this model's tracks.")] = None,
    min_confidence: Annotated[
        float | None,
        Query(ge=0, le=1, description="Only tracks whose mean score is at least this (unscored tracks pass)."),
    ] = None,
) -> TrackFilter:
    return TrackFilter(category, source, run_id, model_id, min_confidence)


TrackFilterDep = Annotated[TrackFilter, Depends(_track_filter)]
