"""POST /runs against a real Prefect server: the session's test harness, a deployment of the project's
``evaluate`` flow, the API's real Prefect client, and the flow run executed as a worker would.

The harness runs no worker, so a started run stays SCHEDULED until this test executes it with
``prefect flow-run execute`` (what a process worker runs for each flow run it picks up).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from storage.runs import read_run_metrics
from tests.api.conftest import GROUND_TRUTH, make_env

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def evaluate_deployment(prefect_harness: None) -> str:
    """Register the project's evaluate flow as deployment 'evaluate/autolabel'; -> the Prefect API URL."""
    from prefect.settings import PREFECT_API_URL

    from flows.evaluate import evaluate

    evaluate.to_deployment(name="autolabel").apply()
    return str(PREFECT_API_URL.value())


def test_post_runs_starts_the_deployment_and_get_runs_follows_it_to_completion(
    evaluate_deployment: str, tmp_path: Path
) -> None:
    env = make_env(tmp_path, prefect_api_url=evaluate_deployment, max_queued_runs=1)
    assert env.client.get("/ready", headers=env.read).json()["prefect"] == "reachable"
    parameters = {"dataset": "synth", "predictions_run_id": "r1", "store_root": str(env.store.root)}
    started = env.client.post("/runs", json={"flow": "evaluate", "parameters": parameters}, headers=env.write)
    assert started.status_code == 202, started.text
    body = started.json()
    assert (body["flow"], body["deployment"], body["state"]) == ("evaluate", "evaluate/autolabel", "SCHEDULED")
    run_id = body["run_id"]

    status = env.client.get(f"/runs/{run_id}", headers=env.read).json()
    assert (status["prefect"], status["state"], status["metrics"]) == ("reachable", "SCHEDULED", {})
    # The server counts this run as queued: the limit of one refuses the next.
    again = env.client.post("/runs", json={"flow": "evaluate", "parameters": parameters}, headers=env.write)
    assert again.status_code == 429 and "queued or running" in again.json()["detail"]

    environment = os.environ | {"PREFECT_API_URL": evaluate_deployment, "AUTOLABEL_PROGRESS": "false"}
    executed = subprocess.run(
        [sys.executable, "-m", "prefect", "flow-run", "execute", run_id],
        cwd=REPO, env=environment, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert executed.returncode == 0, executed.stdout[-2000:] + executed.stderr[-2000:]

    done = env.client.get(f"/runs/{run_id}", headers=env.read).json()
    assert (done["state"], done["state_name"]) == ("COMPLETED", "Completed")
    stored = {m.name: m.value for m in read_run_metrics(env.store, run_id)}
    # Every ground-truth track of s1 is scored against run r1's prediction of the same id.
    assert done["metrics"]["tracks"] == stored["tracks"] == len(GROUND_TRUTH) == 3
    assert 0.0 <= done["metrics"]["success"] <= 100.0 and done["end_time"] is not None
    # Finished, it no longer counts against the queue.
    later = env.client.post("/runs", json={"flow": "evaluate", "parameters": parameters}, headers=env.write)
    assert later.status_code == 202
