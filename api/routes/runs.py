"""POST /runs (start a Prefect deployment, 202) and GET /runs/{run_id} (its state and metrics).

POST /runs is guarded against task floods (COCO Annotator CVE-2026-2108): a write key is
needed, each key has a token bucket (429 past it), paths in the parameters must lie in the data
roots (400), and no run starts while ``max_queued_runs`` runs started here are unfinished (429;
counted and started under one lock). Parameters the Prefect server refuses are 422, with its reason.
Without a Prefect API configured or reachable it answers 503 and the label routes keep working.
"""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Path
from fastapi.concurrency import run_in_threadpool

from api.auth import ReadKey, WriteKey
from api.deps import AppState, StateDep
from api.errors import ServiceUnavailable, TooManyRequests, error_responses
from api.ids import RUN_ID_PATTERN, sequence_id
from api.paths import check_run_parameters
from api.runs_backend import FlowRunInfo
from api.schemas.runs import MetricPublic, RunAccepted, RunCreate, RunPublic, RunSequencePublic
from storage.layout import MissingFromStore
from storage.runs import MetricRecord, latest_metrics, read_run_metrics, run_sequences

router = APIRouter(tags=["runs"])
NO_PREFECT = (
    "no Prefect API is configured (set AUTOLABEL_PREFECT_API_URL or PREFECT_API_URL): runs cannot be "
    "started; the label routes still work"
)


@router.post(
    "/runs",
    response_model=RunAccepted,
    status_code=202,
    responses=error_responses(400, 401, 403, 413, 429, 503),
)
async def post_run(key: WriteKey, state: StateDep, body: RunCreate) -> RunAccepted:
    """Start the flow's Prefect deployment ('<flow>/<deployment>') and answer at once with the run id."""
    state.run_limiter.take(key.key_id)
    parameters = check_run_parameters(body.parameters, state.settings.data_roots)
    if state.runs is None:
        raise ServiceUnavailable(NO_PREFECT)
    deployment = f"{body.flow}/{state.settings.prefect_deployment}"
    async with state.run_start:  # the count and the start as one step: see AppState.run_start
        unfinished = await state.runs.count_unfinished()
        limit = state.settings.max_queued_runs
        if unfinished >= limit:
            raise TooManyRequests(
                f"{unfinished} runs are queued or running (the limit is {limit}); try again when some finished",
                retry_after_s=30,
            )
        started = await state.runs.start(deployment, parameters)
    return RunAccepted(run_id=started.run_id, flow=body.flow, deployment=deployment, state=started.state)


def _stored(state: AppState, run_id: str) -> tuple[list[MetricRecord], list[RunSequencePublic]]:
    metrics = read_run_metrics(state.store, run_id)
    sequences = [
        RunSequencePublic(
            sequence_id=sequence_id(s.dataset, s.sequence), num_tracks=s.num_tracks, num_boxes=s.num_boxes
        )
        for s in run_sequences(state.cursor(), run_id)
    ]
    return metrics, sequences


@router.get("/runs/{run_id}", response_model=RunPublic, responses=error_responses(401, 403, 404, 503))
async def get_run(
    _: ReadKey,
    state: StateDep,
    run_id: Annotated[str, Path(pattern=RUN_ID_PATTERN, examples=["0d7e6c1e-8f4b-4c3f-9a59-2b8e2f1f3c10"])],
) -> RunPublic:
    """A run's Prefect state, and the metrics and tracks it wrote into the store."""
    metrics, sequences = await run_in_threadpool(_stored, state, run_id)
    info: FlowRunInfo | None = None
    prefect = "absent"
    if state.runs is not None:
        try:
            run_uuid = uuid.UUID(run_id)
        except ValueError:
            run_uuid = None  # not a Prefect id: only the store can know this run
        prefect = "reachable"
        if run_uuid is not None:
            try:
                info = await state.runs.read(run_uuid)
            except ServiceUnavailable:
                if not metrics and not sequences:
                    raise
                prefect = "unreachable"
    if info is None and not metrics and not sequences:
        raise MissingFromStore(f"no run {run_id!r}: neither Prefect nor the store knows it")
    return RunPublic(
        run_id=run_id,
        prefect=prefect,
        name=info.name if info else None,
        state=info.state if info else None,
        state_name=info.state_name if info else None,
        created=info.created if info else None,
        start_time=info.start_time if info else None,
        end_time=info.end_time if info else None,
        metrics=latest_metrics(metrics),
        metric_history=[MetricPublic(**vars(m)) for m in metrics],
        sequences=sequences,
    )
