"""What a run shows in Prefect: markdown and table artifacts of its metrics, and its progress.

Artifact keys are the flow and the run id (lowercase letters, digits and dashes, as Prefect
requires), so a run's latest report is found under one key in the UI.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any
from uuid import UUID

from prefect import get_run_logger, task
from prefect.artifacts import (
    create_markdown_artifact,
    create_progress_artifact,
    create_table_artifact,
    update_progress_artifact,
)
from prefect.cache_policies import NO_CACHE

_NOT_IN_KEY = re.compile(r"[^a-z0-9-]+")


def artifact_key(flow: str, run_id: str, part: str = "") -> str:
    """A valid Prefect artifact key naming the flow, the run and (optionally) what it shows."""
    raw = "-".join(p for p in (flow, run_id, part) if p).lower()
    return _NOT_IN_KEY.sub("-", raw).strip("-")[:200]


def markdown_report(title: str, metrics: Mapping[str, float], notes: Sequence[str] = ()) -> str:
    """A markdown page: a heading, a metric/value table and notes (one paragraph each)."""
    lines = [f"# {title}", "", "| metric | value |", "|---|---:|"]
    lines += [f"| {name} | {value:.4g} |" for name, value in metrics.items()]
    return "\n".join([*lines, "", *notes])


@task(cache_policy=NO_CACHE)
def publish_report(
    flow: str,
    run_id: str,
    title: str,
    metrics: Mapping[str, float],
    rows: list[dict[str, Any]] | None = None,
    notes: list[str] | None = None,
) -> str:
    """Create the run's markdown artifact (its metrics) and, with ``rows``, a table artifact."""
    key = artifact_key(flow, run_id)
    create_markdown_artifact(markdown_report(title, metrics, notes or ()), key=key, description=title)
    if rows:
        create_table_artifact(rows, key=artifact_key(flow, run_id, "table"), description=f"{title}: details")
    get_run_logger().info("%s: %s", title, ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))
    return key


class Progress:
    """A Prefect progress artifact (0-100 %) plus a log line per finished item."""

    def __init__(self, flow: str, run_id: str, total: int, what: str) -> None:
        self.total, self.done, self.what = max(total, 1), 0, what
        self.artifact_id: UUID = create_progress_artifact(
            0.0, key=artifact_key(flow, run_id, "progress"), description=f"{what}: {total} to do"
        )

    def advance(self, item: str) -> None:
        self.done += 1
        update_progress_artifact(self.artifact_id, 100.0 * self.done / self.total)
        get_run_logger().info("%s %d/%d: %s", self.what, self.done, self.total, item)
