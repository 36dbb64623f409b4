"""Starting and reading flow runs on the Prefect server, for the runs routes.

The API only enqueues: ``run_deployment(name="<flow>/<deployment>", timeout=0)`` creates a flow
run that a Prefect worker picks up, and returns at once. Runs started here are tagged
``autolabel-api`` so the queue limit counts exactly them. The client is built from the
configured URL (never Prefect's ephemeral in-process server, which the default ``get_client()``
would start when no URL is set). A 4xx answer of the server to a start (parameters that do not
fit the flow's schema: 409, 400, 422) is UpstreamRefused (422, with the server's reason); any
failure to reach the server, and its 5xx, is ServiceUnavailable (503).
Imported only when a Prefect URL is configured (importing prefect takes seconds).
"""

from __future__ import annotations

import uuid
from typing import Any

import httpx
from prefect.client.orchestration import PrefectClient
from prefect.client.schemas.filters import (
    FlowRunFilter,
    FlowRunFilterState,
    FlowRunFilterStateType,
    FlowRunFilterTags,
)
from prefect.client.schemas.objects import StateType
from prefect.deployments import run_deployment
from prefect.exceptions import ObjectNotFound, PrefectHTTPStatusError

from api.errors import ServiceUnavailable, UpstreamRefused
from api.runs_backend import FlowRunInfo

API_TAG = "autolabel-api"
UNFINISHED = [
    StateType.SCHEDULED,
    StateType.PENDING,
    StateType.RUNNING,
    StateType.PAUSED,
    StateType.CANCELLING,
]


def _info(flow_run: Any) -> FlowRunInfo:
    state = flow_run.state
    return FlowRunInfo(
        run_id=str(flow_run.id),
        name=flow_run.name,
        state=state.type.value if state is not None else None,
        state_name=state.name if state is not None else None,
        created=flow_run.created,
        start_time=flow_run.start_time,
        end_time=flow_run.end_time,
    )


class PrefectRuns:
    """RunsBackend over the Prefect API at ``api_url`` (e.g. http://prefect-server:4200/api)."""

    def __init__(self, api_url: str, timeout_s: float = 5.0) -> None:
        self.api_url = api_url
        self.timeout_s = timeout_s

    def _client(self) -> PrefectClient:
        return PrefectClient(self.api_url, httpx_settings={"timeout": self.timeout_s})

    def _refusal(self, deployment: str, error: PrefectHTTPStatusError) -> UpstreamRefused | None:
        """UpstreamRefused with the server's reason when it answered 4xx, else None."""
        status = error.response.status_code
        if not 400 <= status < 500:
            return None
        try:
            reason = error.response.json().get("detail", error.response.text)
        except ValueError:
            reason = error.response.text
        return UpstreamRefused(f"the Prefect server refused a run of {deployment!r} ({status}): {reason}")

    def _unreachable(self, error: Exception) -> ServiceUnavailable:
        return ServiceUnavailable(f"the Prefect API at {self.api_url} did not answer ({type(error).__name__})")

    async def start(self, deployment: str, parameters: dict[str, Any]) -> FlowRunInfo:
        """Create a flow run of ``deployment`` ('<flow>/<name>') and return without waiting."""
        try:
            async with self._client() as client:
                flow_run = await run_deployment(
                    name=deployment,
                    client=client,
                    parameters=parameters,
                    timeout=0,
                    tags=[API_TAG],
                    as_subflow=False,
                )
        except ObjectNotFound as error:
            raise ServiceUnavailable(
                f"deployment {deployment!r} is not registered on the Prefect server; deploy the flows first"
            ) from error
        except PrefectHTTPStatusError as error:
            refused = self._refusal(deployment, error)
            raise (refused if refused is not None else self._unreachable(error)) from error
        except (httpx.HTTPError, OSError) as error:
            raise self._unreachable(error) from error
        return _info(flow_run)

    async def count_unfinished(self) -> int:
        """Flow runs started by this API that have not finished (scheduled, pending, running...)."""
        flow_filter = FlowRunFilter(
            tags=FlowRunFilterTags(all_=[API_TAG]),
            state=FlowRunFilterState(type=FlowRunFilterStateType(any_=UNFINISHED)),
        )
        try:
            async with self._client() as client:
                return await client.count_flow_runs(flow_run_filter=flow_filter)
        except (httpx.HTTPError, PrefectHTTPStatusError, OSError) as error:
            raise self._unreachable(error) from error

    async def read(self, run_id: uuid.UUID) -> FlowRunInfo | None:
        """The flow run ``run_id``, or None when the server has none by that id."""
        try:
            async with self._client() as client:
                return _info(await client.read_flow_run(run_id))
        except ObjectNotFound:
            return None
        except (httpx.HTTPError, PrefectHTTPStatusError, OSError) as error:
            raise self._unreachable(error) from error

    async def healthy(self) -> bool:
        try:
            async with self._client() as client:
                return await client.api_healthcheck() is None
        except (httpx.HTTPError, PrefectHTTPStatusError, OSError):
            return False
