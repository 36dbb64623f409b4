"""A flow run's record in the store: started, then completed or failed, never twice completed.

Every flow begins with ``begin_run``: its store run id is the ``run_id`` parameter, or Prefect's
flow run id (what POST /runs answers, so GET /runs/{id} finds the run's metrics and tracks).
A run id already completed comes back with ``completed`` set and the flow returns what the
store holds without writing anything; otherwise the body runs inside ``run.recording()``,
which records "completed" or "failed" (with the error) when it ends. Parameters are recorded
without ``run_id`` and ``store_root`` (where a run is stored is not what it is).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from prefect import get_run_logger, task
from prefect.runtime import flow_run

from flows.io_retries import IO_RETRIES
from flows.settings import FlowSettings, load_settings, settings_store
from storage.layout import Store, check_name
from storage.runs import RunStatus, record_run_start, record_run_status

UNRECORDED_PARAMETERS = ("run_id", "store_root")
MAX_MESSAGE = 2000


@task(**IO_RETRIES)
def record_start(store: Store, run_id: str, flow: str, parameters: dict[str, Any]) -> bool:
    """Mark the run as running; True when it had completed already (then nothing is written)."""
    return record_run_start(store, run_id, flow, parameters).status == "completed"


@task(**IO_RETRIES)
def record_end(store: Store, run_id: str, status: RunStatus, message: str | None = None) -> None:
    """Record how the run ended."""
    record_run_status(store, run_id, status, message)


@dataclass(frozen=True)
class FlowRunRecord:
    """The store, settings and run id of the flow run in progress; ``completed``: done before."""

    flow: str
    run_id: str
    store: Store
    settings: FlowSettings
    completed: bool

    @contextmanager
    def recording(self) -> Iterator[None]:
        """Run the flow's body: record "completed" after it, "failed" (and re-raise) if it raises."""
        try:
            yield
        except BaseException as error:
            message = f"{type(error).__name__}: {error}"[:MAX_MESSAGE]
            record_end(self.store, self.run_id, "failed", message)
            raise
        record_end(self.store, self.run_id, "completed")


def recorded_parameters(parameters: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in parameters.items() if k not in UNRECORDED_PARAMETERS}


def begin_run(flow: str, run_id: str | None, store_root: str | None) -> FlowRunRecord:
    """Record the start of the current flow run (``flow``) and say whether it already completed."""
    settings = load_settings(store_root)
    store = settings_store(settings)
    resolved = check_name("run id", run_id or str(flow_run.id))
    parameters = recorded_parameters(flow_run.parameters or {})
    completed = record_start(store, resolved, flow, parameters)
    if completed:
        get_run_logger().info("run %s of %s already completed: nothing to do, the store is unchanged", resolved, flow)
    return FlowRunRecord(flow, resolved, store, settings, completed)


def child_run_id(run_id: str, step: str) -> str:
    """The run id of a subflow of run ``run_id`` (e.g. "<id>.pretrain"): the same on every re-run."""
    return check_name("run id", f"{run_id}.{step}")
