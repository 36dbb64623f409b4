"""Fan a per-sequence task out through the configured task runner (threads, Dask or Ray).

The runner is built when the fan-out starts (flows.settings.build_task_runner), so one setting,
``AUTOLABEL_TASK_RUNNER``, moves every per-sequence task of every flow onto a cluster, and
Dask or Ray are imported only then. Results come back as each task finishes.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, TypeVar

from prefect import Task
from prefect.futures import as_completed

from flows.settings import FlowSettings, build_task_runner

R = TypeVar("R")


def map_sequences(
    settings: FlowSettings, per_sequence: Task[..., R], parameters: Mapping[str, dict[str, Any]]
) -> Iterator[tuple[str, R]]:
    """Run ``per_sequence`` once per entry of ``parameters`` (sequence name -> its parameters);
    yield (name, result) in the order the tasks finish. A task's error is raised here."""
    if not parameters:
        return
    with build_task_runner(settings) as runner:
        futures = {runner.submit(per_sequence, parameters=dict(p)): name for name, p in parameters.items()}
        for future in as_completed(list(futures)):
            yield futures[future], future.result()
