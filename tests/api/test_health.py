"""GET /health and GET /ready."""

from __future__ import annotations

import shutil
import uuid
from pathlib import Path

from api.runs_backend import FlowRunInfo
from tests.api.conftest import ApiEnv, make_env


class DownPrefect:
    """A Prefect API that never answers."""

    async def start(self, deployment: str, parameters: dict) -> FlowRunInfo:
        raise AssertionError("not called")

    async def count_unfinished(self) -> int:
        raise AssertionError("not called")

    async def read(self, run_id: uuid.UUID) -> FlowRunInfo | None:
        return None

    async def healthy(self) -> bool:
        return False


def test_health_needs_no_key(api_env: ApiEnv) -> None:
    response = api_env.client.get("/health")
    assert response.status_code == 200
    assert response.json() == {"status": "ok"}


def test_ready_reports_store_and_absent_prefect(api_env: ApiEnv) -> None:
    response = api_env.client.get("/ready", headers=api_env.read)
    assert response.status_code == 200
    assert response.json() == {"status": "ready", "store": "ok", "prefect": "absent", "sequences": 2, "damaged": []}


def test_ready_needs_a_key(api_env: ApiEnv) -> None:
    assert api_env.client.get("/ready").status_code == 401


def test_ready_is_degraded_when_prefect_does_not_answer(tmp_path: Path) -> None:
    env = make_env(tmp_path, runs_backend=DownPrefect())
    body = env.client.get("/ready", headers=env.read).json()
    assert body["status"] == "degraded"
    assert body["prefect"] == "unreachable"


def test_ready_is_503_when_the_store_cannot_be_read(tmp_path: Path) -> None:
    env = make_env(tmp_path)
    shutil.rmtree(env.store.root / "sequences")  # the seeds too: no table can be read
    response = env.client.get("/ready", headers=env.read)
    assert response.status_code == 503
    assert "cannot be read" in response.json()["detail"]
