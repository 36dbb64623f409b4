"""GET /health (liveness, no key) and GET /ready (the store answers; the Prefect API too, or is absent)."""

from __future__ import annotations

import duckdb
from fastapi import APIRouter
from fastapi.concurrency import run_in_threadpool

from api.auth import ReadKey
from api.deps import AppState, StateDep
from api.errors import ServiceUnavailable, error_responses
from api.schemas.service import Health, Ready
from storage.datasets import list_datasets

router = APIRouter(tags=["service"])


@router.get("/health", response_model=Health)
async def health() -> Health:
    """Liveness: the process answers. Needs no key."""
    return Health(status="ok")


def _count_sequences(state: AppState) -> int:
    try:
        return sum(d.num_sequences for d in list_datasets(state.cursor()))
    except (duckdb.Error, OSError) as error:
        raise ServiceUnavailable(f"the store at {state.store.root} cannot be read: {error}") from error


@router.get("/ready", response_model=Ready, responses=error_responses(401, 403, 503))
async def ready(_: ReadKey, state: StateDep) -> Ready:
    """Readiness: the store can be queried, and whether the Prefect API answers ('absent' if unset)."""
    sequences = await run_in_threadpool(_count_sequences, state)
    if state.runs is None:
        prefect = "absent"
    else:
        prefect = "reachable" if await state.runs.healthy() else "unreachable"
    status = "degraded" if prefect == "unreachable" else "ready"
    return Ready(status=status, store="ok", prefect=prefect, sequences=sequences)
