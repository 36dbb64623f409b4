"""POST /runs and GET /runs/{run_id}: 503 without Prefect, scopes, rate and queue limits, paths.

No Prefect server is started here: runs go to RecordingRuns, a stand-in for the Prefect API
that records what it was asked and reports a configurable number of unfinished runs.
"""

from __future__ import annotations

import asyncio
import uuid
from datetime import UTC, datetime
from pathlib import Path

import httpx
import pytest

from api.errors import ServiceUnavailable
from api.runs_backend import FlowRunInfo
from storage.runs import write_run_metrics
from tests.api.conftest import ApiEnv, make_env


class RecordingRuns:
    """Records started runs; ``unfinished`` is what count_unfinished reports."""

    def __init__(self, unfinished: int = 0, reachable: bool = True) -> None:
        self.started: list[tuple[str, dict]] = []
        self.unfinished = unfinished
        self.reachable = reachable
        self.runs: dict[uuid.UUID, FlowRunInfo] = {}

    def _check(self) -> None:
        if not self.reachable:
            raise ServiceUnavailable("the Prefect API at http://prefect:4200/api did not answer (ConnectError)")

    async def start(self, deployment: str, parameters: dict) -> FlowRunInfo:
        self._check()
        self.started.append((deployment, parameters))
        run_id = uuid.uuid4()
        info = FlowRunInfo(str(run_id), "brave-fox", "SCHEDULED", "Scheduled", datetime.now(UTC), None, None)
        self.runs[run_id] = info
        return info

    async def count_unfinished(self) -> int:
        self._check()
        return self.unfinished + len(self.started)

    async def read(self, run_id: uuid.UUID) -> FlowRunInfo | None:
        self._check()
        return self.runs.get(run_id)

    async def healthy(self) -> bool:
        return self.reachable


def post_run(env: ApiEnv, body: dict, headers: dict | None = None) -> object:
    return env.client.post("/runs", json=body, headers=headers if headers is not None else env.write)


def test_without_prefect_post_runs_is_503_and_labels_still_serve(writable_env: ApiEnv) -> None:
    response = post_run(writable_env, {"flow": "semim", "parameters": {}})
    assert response.status_code == 503
    assert "no Prefect API is configured" in response.json()["detail"]
    assert writable_env.client.get("/sequences/synth:s1/tracks", headers=writable_env.read).status_code == 200


def test_unreachable_prefect_is_503(tmp_path: Path) -> None:
    env = make_env(tmp_path, runs_backend=RecordingRuns(reachable=False))
    response = post_run(env, {"flow": "semim"})
    assert response.status_code == 503
    assert "did not answer" in response.json()["detail"]


def test_run_is_started_by_deployment_name_and_answers_202(tmp_path: Path) -> None:
    runs = RecordingRuns()
    env = make_env(tmp_path, runs_backend=runs, prefect_deployment="prod")
    (tmp_path / "models").mkdir()
    body = {
        "flow": "auto_label",
        "parameters": {"sequence_id": "synth:s1", "checkpoint": "models/r2.pt", "rounds": 3},
    }
    response = post_run(env, body)
    assert response.status_code == 202, response.text
    accepted = response.json()
    assert accepted["deployment"] == "auto_label/prod" and accepted["state"] == "SCHEDULED"
    uuid.UUID(accepted["run_id"])
    # Paths come to the flow resolved inside the data root.
    assert runs.started == [
        (
            "auto_label/prod",
            {
                "sequence_id": "synth:s1",
                "checkpoint": str(tmp_path.resolve() / "models" / "r2.pt"),
                "rounds": 3,
            },
        )
    ]
    status = env.client.get(f"/runs/{accepted['run_id']}", headers=env.read).json()
    assert (status["state"], status["name"], status["prefect"]) == ("SCHEDULED", "brave-fox", "reachable")


def test_read_key_cannot_start_runs(tmp_path: Path) -> None:
    runs = RecordingRuns()
    env = make_env(tmp_path, runs_backend=runs)
    assert post_run(env, {"flow": "semim"}, headers=env.read).status_code == 403
    assert runs.started == []


def test_queue_limit_is_429(tmp_path: Path) -> None:
    runs = RecordingRuns(unfinished=2)
    env = make_env(tmp_path, runs_backend=runs, max_queued_runs=3, run_burst=10)
    assert post_run(env, {"flow": "evaluate"}).status_code == 202  # 2 unfinished < 3
    response = post_run(env, {"flow": "evaluate"})  # now 3 unfinished
    assert response.status_code == 429
    assert "limit is 3" in response.json()["detail"]
    assert response.headers["retry-after"]
    assert len(runs.started) == 1


def test_rate_limit_per_key_is_429(tmp_path: Path) -> None:
    """COCO Annotator CVE-2026-2108: one client must not flood the long-task endpoint."""
    runs = RecordingRuns()
    env = make_env(tmp_path, runs_backend=runs, run_burst=2, runs_per_minute=1, max_queued_runs=100)
    assert [post_run(env, {"flow": "semim"}).status_code for _ in range(4)] == [202, 202, 429, 429]
    limited = post_run(env, {"flow": "semim"})
    assert "too many runs" in limited.json()["detail"] and int(limited.headers["retry-after"]) > 0
    # The bucket is per key: another write key may still start one.
    from storage.api_keys import create_key

    _, other = create_key(env.store, "write", "other")
    assert post_run(env, {"flow": "semim"}, headers={"X-API-Key": other}).status_code == 202
    assert len(runs.started) == 3


@pytest.mark.parametrize(
    "parameters",
    [
        {"data_root": "../../etc"},
        {"config": "/etc/passwd"},
        {"checkpoint": "https://example.com/model.pt"},
        {"out": "file:///tmp/x"},
        {"nested": {"labels_path": "/root/.ssh/id_rsa"}},
        {"sequences": ["ok", "../../../x"]},
        {"dataset_root": "~/kitti"},
    ],
)
def test_run_parameters_naming_paths_outside_the_data_roots_are_400(tmp_path: Path, parameters: dict) -> None:
    runs = RecordingRuns()
    env = make_env(tmp_path, runs_backend=runs, run_burst=100)
    response = post_run(env, {"flow": "semim", "parameters": parameters})
    assert response.status_code == 400, response.text
    assert "parameter" in response.json()["detail"]
    assert runs.started == []


def test_run_parameter_symlinked_out_is_400(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    runs = RecordingRuns()
    env = make_env(tmp_path / "data", runs_backend=runs)
    (tmp_path / "data" / "kitti").symlink_to(tmp_path_factory.mktemp("elsewhere"), target_is_directory=True)
    response = post_run(env, {"flow": "semim", "parameters": {"dataset_root": "kitti/training"}})
    assert response.status_code == 400
    assert "symlink" in response.json()["detail"]


@pytest.mark.parametrize(
    "body",
    [
        {"flow": "rm -rf", "parameters": {}},
        {"parameters": {}},
        {"flow": "semim", "parameters": {"bad key": 1}},
        {"flow": "semim", "parameters": {"a": {"b": {"c": {"d": {"e": 1}}}}}},
        {"flow": "semim", "parameters": [1, 2]},
        {"flow": "semim", "extra": 1},
    ],
)
def test_malformed_run_requests_are_422(writable_env: ApiEnv, body: dict) -> None:
    response = post_run(writable_env, body)
    assert response.status_code == 422
    assert response.json()["detail"][0]["msg"]


def test_get_run_reads_metrics_and_tracks_from_the_store(writable_env: ApiEnv) -> None:
    write_run_metrics(writable_env.store, "r1", {"success": 0.61, "precision": 0.72}, round=1)
    write_run_metrics(writable_env.store, "r1", {"success": 0.64}, round=2)
    body = writable_env.client.get("/runs/r1", headers=writable_env.read).json()
    assert body["prefect"] == "absent" and body["state"] is None
    assert body["metrics"] == {"success": 0.64, "precision": 0.72}
    assert [(m["name"], m["round"]) for m in body["metric_history"]] == [
        ("success", 1),
        ("precision", 1),
        ("success", 2),
    ]
    assert body["sequences"] == [{"sequence_id": "synth:s1", "num_tracks": 5, "num_boxes": 75}]


def test_unknown_run_is_404_and_bad_id_422(writable_env: ApiEnv) -> None:
    assert writable_env.client.get("/runs/nope", headers=writable_env.read).status_code == 404
    assert writable_env.client.get(f"/runs/{uuid.uuid4()}", headers=writable_env.read).status_code == 404
    assert writable_env.client.get("/runs/a%20b", headers=writable_env.read).status_code == 422


def test_get_run_with_prefect_down_still_reports_the_store(tmp_path: Path) -> None:
    env = make_env(tmp_path, runs_backend=RecordingRuns(reachable=False))
    run_id = str(uuid.uuid4())
    write_run_metrics(env.store, run_id, {"loss": 0.5})
    body = env.client.get(f"/runs/{run_id}", headers=env.read).json()
    assert (body["prefect"], body["metrics"]) == ("unreachable", {"loss": 0.5})
    assert env.client.get(f"/runs/{uuid.uuid4()}", headers=env.read).status_code == 503


def test_real_prefect_client_on_a_dead_url_is_503(tmp_path: Path) -> None:
    """The Prefect client itself (no stand-in), pointed at a port where nothing listens."""
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = make_env(tmp_path, prefect_api_url=f"http://127.0.0.1:{port}/api", prefect_timeout_s=2)
    response = post_run(env, {"flow": "semim"})
    assert response.status_code == 503
    assert f"127.0.0.1:{port}" in response.json()["detail"]
    ready = env.client.get("/ready", headers=env.read).json()
    assert (ready["status"], ready["prefect"]) == ("degraded", "unreachable")
    assert env.client.get("/sequences/synth:s1", headers=env.read).status_code == 200


class SlowRuns(RecordingRuns):
    """RecordingRuns whose server takes a while to count and to start (as a real one does)."""

    async def start(self, deployment: str, parameters: dict) -> FlowRunInfo:
        await asyncio.sleep(0.02)
        return await super().start(deployment, parameters)

    async def count_unfinished(self) -> int:
        await asyncio.sleep(0.02)
        return await super().count_unfinished()


def test_queue_limit_holds_under_concurrent_posts(tmp_path: Path) -> None:
    """Twelve POST /runs at once with room for three: exactly three start, the rest get 429."""
    runs = SlowRuns()
    env = make_env(tmp_path, runs_backend=runs, max_queued_runs=3, run_burst=50)
    app = env.client.app

    async def post_all() -> list[int]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://api") as client:
            answers = await asyncio.gather(
                *(client.post("/runs", json={"flow": "evaluate"}, headers=env.write) for _ in range(12))
            )
        return [answer.status_code for answer in answers]

    codes = asyncio.run(post_all())
    assert sorted(codes) == [202] * 3 + [429] * 9
    assert len(runs.started) == 3
