"""api.prefect_runs.PrefectRuns against a real Prefect server (the session's test harness) with a
deployment of the project's evaluate flow: starting, counting, reading, health, and how the
server's refusals and its absence are reported (UpstreamRefused 422, ServiceUnavailable 503).

Runs started here are deleted again, so the queue count other tests see is unchanged.
"""

from __future__ import annotations

import asyncio
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from api.errors import ServiceUnavailable, UpstreamRefused
from api.prefect_runs import PrefectRuns
from tests.api.conftest import make_env

DEAD_URL = "http://127.0.0.1:9/api"  # the discard port: nothing listens


@pytest.fixture()
def runs(evaluate_deployment: str) -> Iterator[PrefectRuns]:
    """A PrefectRuns on the harness; every run it started is deleted afterwards."""
    backend = PrefectRuns(evaluate_deployment, timeout_s=10)
    started: list[str] = []
    original = backend.start

    async def recording_start(deployment: str, parameters: dict) -> object:
        info = await original(deployment, parameters)
        started.append(info.run_id)
        return info

    backend.start = recording_start  # type: ignore[method-assign]
    yield backend

    async def delete_all() -> None:
        async with backend._client() as client:
            for run_id in started:
                await client.delete_flow_run(uuid.UUID(run_id))

    asyncio.run(delete_all())


def test_start_count_and_read_a_run(runs: PrefectRuns) -> None:
    async def scenario() -> tuple[int, object, int, object, bool]:
        before = await runs.count_unfinished()
        info = await runs.start("evaluate/autolabel", {"dataset": "synth", "predictions_run_id": "r1"})
        after = await runs.count_unfinished()
        return before, info, after, await runs.read(uuid.UUID(info.run_id)), await runs.healthy()

    before, info, after, read_back, healthy = asyncio.run(scenario())
    assert (info.state, info.state_name) == ("SCHEDULED", "Scheduled")
    assert after == before + 1
    assert read_back.run_id == info.run_id and read_back.state == "SCHEDULED" and healthy


def test_unknown_run_reads_as_none(runs: PrefectRuns) -> None:
    assert asyncio.run(runs.read(uuid.uuid4())) is None


@pytest.mark.parametrize(
    "parameters",
    [{"dataset": 12345}, {"dataset": "synth", "ensemble": {"not": "a bool"}}],
)
def test_parameters_the_server_refuses_are_upstream_refused_with_its_reason(
    runs: PrefectRuns, parameters: dict
) -> None:
    with pytest.raises(UpstreamRefused) as refused:
        asyncio.run(runs.start("evaluate/autolabel", parameters))
    message = str(refused.value)
    assert "refused a run of 'evaluate/autolabel' (409)" in message
    assert "Validation failed" in message, message


def test_unregistered_deployment_is_unavailable(runs: PrefectRuns) -> None:
    with pytest.raises(ServiceUnavailable, match="'semim/nowhere' is not registered"):
        asyncio.run(runs.start("semim/nowhere", {}))


def test_a_dead_server_is_unavailable_and_unhealthy() -> None:
    dead = PrefectRuns(DEAD_URL, timeout_s=2)
    assert asyncio.run(dead.healthy()) is False
    for call in (dead.count_unfinished(), dead.read(uuid.uuid4()), dead.start("evaluate/autolabel", {})):
        with pytest.raises(ServiceUnavailable, match="did not answer"):
            asyncio.run(call)


def test_post_runs_with_refused_parameters_is_422_with_prefects_reason(
    evaluate_deployment: str, tmp_path: Path
) -> None:
    env = make_env(tmp_path, prefect_api_url=evaluate_deployment)
    body = {"flow": "evaluate", "parameters": {"dataset": "synth", "sequences": "not-a-list"}}
    response = env.client.post("/runs", json=body, headers=env.write)
    assert response.status_code == 422, response.text
    (error,) = response.json()["detail"]  # in the form of a body validation error (FastAPI's 422 schema)
    assert (error["loc"], error["type"]) == (["body", "parameters"], "prefect_refused")
    assert "Validation failed" in error["msg"] and "did not answer" not in error["msg"]
