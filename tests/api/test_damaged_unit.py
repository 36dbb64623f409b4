"""One damaged file takes down only its unit: the API starts, the rest serves, its routes answer 503."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.main import create_app
from tests.api.conftest import ApiEnv, make_env, wait_until_checked
from tests.storage.samples import damage_pages


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def started_after(env: ApiEnv) -> TestClient:
    client = TestClient(create_app(env.settings), raise_server_exceptions=False)
    wait_until_checked(client)
    return client


@pytest.mark.parametrize(
    ("sequence", "unit", "file"),
    [("s2", "ingest", "sequence.parquet"), ("s2", "ingest", "frames.parquet"), ("s1", "run-r1", "boxes.parquet")],
)
def test_the_api_starts_and_serves_everything_but_the_damaged_unit(
    tmp_path: Path, sequence: str, unit: str, file: str
) -> None:
    env = make_env(tmp_path)
    truncate(env.store.unit_dir("synth", sequence, unit) / file)
    client = started_after(env)
    datasets = client.get("/datasets", headers=env.read)
    assert datasets.status_code == 200
    assert datasets.json()["items"][0]["num_sequences"] == (1 if unit == "ingest" else 2)
    other = "s1" if sequence == "s2" else "s2"
    assert client.get(f"/sequences/synth:{other}", headers=env.read).status_code == 200
    queue = client.get("/review-queue", headers=env.read)
    assert queue.status_code == 200 and queue.json()["items"]
    if unit == "run-r1":  # its boxes are off the queue, r2's stay on it
        assert {item["lowest_track"].split(":")[2] for item in queue.json()["items"]} == {"run-r2"}
    for route in ("", "/tracks", "/export?format=openlabel"):
        answer = client.get(f"/sequences/synth:{sequence}{route}", headers=env.read)
        assert answer.status_code == 503, route
        detail = answer.json()["detail"]
        assert detail.startswith(f"unit synth:{sequence}:{unit} is damaged: {file}: not a readable Parquet file")
        assert str(tmp_path) not in detail
    ready = client.get("/ready", headers=env.read).json()
    assert ready["status"] == "degraded"
    assert [(d["unit"], d["file"]) for d in ready["damaged"]] == [(f"synth:{sequence}:{unit}", file)]
    assert str(tmp_path) not in str(ready)


def test_damage_at_run_time_and_its_repair_are_seen_without_a_restart(tmp_path: Path) -> None:
    env = make_env(tmp_path, store_recheck_s=0.2)
    assert env.client.get("/ready", headers=env.read).json()["damaged"] == []
    points = env.store.unit_dir("synth", "s1", "ingest") / "points.bin"
    truncate(points)
    time.sleep(0.3)  # a file damaged in place is seen within store_recheck_s (commits at once)
    assert env.client.get("/datasets", headers=env.read).json()["items"][0]["num_sequences"] == 1
    answer = env.client.get("/sequences/synth:s1/export?format=mcap", headers=env.read)
    assert answer.status_code == 503
    assert answer.json()["detail"].startswith("unit synth:s1:ingest is damaged: points.bin: has ")
    ready = env.client.get("/ready", headers=env.read).json()
    assert ready["status"] == "degraded" and ready["damaged"][0]["unit"] == "synth:s1:ingest"
    assert env.client.get("/sequences/synth:s2", headers=env.read).status_code == 200


def test_a_truncated_file_and_a_damaged_page_are_both_reported(tmp_path: Path) -> None:
    env = make_env(tmp_path)
    truncate(env.store.unit_dir("synth", "s2", "ingest") / "frames.parquet")
    damage_pages(env.store.unit_dir("synth", "s1", "run-r1") / "boxes.parquet")  # its footer stays whole
    client = started_after(env)
    ready = client.get("/ready", headers=env.read).json()
    # The check after start-up reads footers: it finds the truncated file, not the damaged page.
    assert [(d["unit"], d["file"]) for d in ready["damaged"]] == [("synth:s2:ingest", "frames.parquet")]
    first = client.get("/review-queue", headers=env.read)  # reads r1's boxes: fails on the page
    assert first.status_code == 503 and first.json()["detail"] == "the store changed while it was read; try again"
    wait_until_checked(client)  # the failed query started a deep check of every unit
    ready = client.get("/ready", headers=env.read).json()
    assert ready["status"] == "degraded"
    assert [(d["unit"], d["file"]) for d in ready["damaged"]] == [
        ("synth:s1:run-r1", "boxes.parquet"),
        ("synth:s2:ingest", "frames.parquet"),
    ]
    assert "not a readable Parquet file" in ready["damaged"][0]["problem"]
    queue = client.get("/review-queue", headers=env.read)
    assert queue.status_code == 200
    assert {item["lowest_track"].split(":")[2] for item in queue.json()["items"]} == {"run-r2"}
    answer = client.get("/sequences/synth:s1/tracks", headers=env.read)  # the route that needs the unit
    assert answer.status_code == 503
    assert answer.json()["detail"].startswith("unit synth:s1:run-r1 is damaged: boxes.parquet: not a readable Parquet")


def test_ready_says_checking_while_the_store_check_runs(tmp_path: Path) -> None:
    env = make_env(tmp_path)
    views = env.client.app.state.autolabel.cursors.views
    with views._lock:  # a check asked for now cannot publish its result while this is held
        views.check_in_background()
        assert env.client.get("/ready", headers=env.read).json()["status"] == "checking"
    wait_until_checked(env.client)
    assert env.client.get("/ready", headers=env.read).json()["status"] == "ready"
