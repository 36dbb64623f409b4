"""How I/O tasks retry: on what a flaky disk or network share raises (OSError), never on bad input.

A missing dataset, an unknown model or a malformed label file fails the same way on every try,
so retrying it would only delay the error; a timed-out or interrupted read of the store may not.
"""

from __future__ import annotations

from typing import Any

from prefect.cache_policies import NO_CACHE


def is_io_failure(task: Any, task_run: Any, state: Any) -> bool:
    """Prefect retry condition: retry a failed task run only when it raised an OSError."""
    error = state.result(raise_on_failure=False)
    return isinstance(error, OSError)


IO_RETRIES: dict[str, Any] = {
    "retries": 3,
    "retry_delay_seconds": [1, 5, 15],
    "retry_condition_fn": is_io_failure,
    # Results are not cached: idempotence comes from the store (units and models written once).
    "cache_policy": NO_CACHE,
}
"""Keyword arguments of ``@task`` for every task that reads or writes the store or files."""
