"""GET /health (liveness, no key) and GET /ready (the store answers, which units are damaged, the Prefect API)."""

from __future__ import annotations

import duckdb
from fastapi import APIRouter
from fastapi.concurrency import run_in_threadpool

from api.auth import ReadKey
from api.deps import AppState, StateDep
from api.errors import ServiceUnavailable, error_responses
from api.schemas.service import DamagedUnit, Health, Ready
from storage.datasets import list_datasets

router = APIRouter(tags=["service"])


@router.get("/health", response_model=Health)
async def health() -> Health:
    """Liveness: the process answers. Needs no key."""
    return Health(status="ok")


def _store_facts(state: AppState) -> tuple[int, list[DamagedUnit], bool]:
    """Ingested (healthy) sequences, the damaged units the views leave out, and whether a check runs."""
    try:
        sequences = sum(d.num_sequences for d in list_datasets(state.cursor()))
    except (duckdb.Error, OSError) as error:
        # Never the server path: the store root is the operator's business, not the client's.
        raise ServiceUnavailable(f"the store cannot be read: {type(error).__name__}") from error
    views = state.cursors.views
    checking = views is not None and not views.checked.is_set()
    # Readiness lists every file now, unless the background check is still at it (then: found so far).
    problems = () if views is None else views.report.problems if checking else views.refresh(full=True).problems
    damaged = [DamagedUnit(unit=p.unit.name, file=p.file, problem=p.problem) for p in problems]
    return sequences, damaged, checking


@router.get("/ready", response_model=Ready, responses=error_responses(401, 403, 503))
async def ready(_: ReadKey, state: StateDep) -> Ready:
    """Readiness: the store can be queried (its files checked?), and whether the Prefect API answers."""
    sequences, damaged, checking = await run_in_threadpool(_store_facts, state)
    if state.runs is None:
        prefect = "absent"
    else:
        prefect = "reachable" if await state.runs.healthy() else "unreachable"
    status = "checking" if checking else "degraded" if prefect == "unreachable" or damaged else "ready"
    return Ready(status=status, store="ok", prefect=prefect, sequences=sequences, damaged=damaged)
