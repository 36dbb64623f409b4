"""What the runs routes need from an orchestrator: start a run, count unfinished ones, read one.

api.prefect_runs.PrefectRuns implements it over the Prefect API; create_app takes another
implementation for tests, which must not start a Prefect server.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Protocol


@dataclass(frozen=True)
class FlowRunInfo:
    """What the Prefect server says about one flow run."""

    run_id: str
    name: str | None
    state: str | None
    state_name: str | None
    created: datetime | None
    start_time: datetime | None
    end_time: datetime | None


class RunsBackend(Protocol):
    """Where runs are started and read (PrefectRuns; tests may pass another)."""

    async def start(self, deployment: str, parameters: dict[str, Any]) -> FlowRunInfo: ...

    async def count_unfinished(self) -> int: ...

    async def read(self, run_id: uuid.UUID) -> FlowRunInfo | None: ...

    async def healthy(self) -> bool: ...
