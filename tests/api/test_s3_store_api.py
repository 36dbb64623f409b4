"""The API over a store on a real S3 endpoint (moto's server on loopback) answers what it answers
over the same store on disk; keys, corrections and the damage report work there too."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.main import create_app
from api.settings import Settings
from storage.api_keys import create_key, list_keys, revoke_key
from storage.layout import Store
from tests.api.conftest import S1_FRAMES, ApiEnv, build_store, wait_until_checked

READ_ONLY = [
    "/datasets",
    "/datasets/synth/sequences",
    "/sequences/synth:s1/tracks?limit=50",
    "/sequences/synth:s1/tracks?source=auto&min_confidence=0.3",
    "/sequences/synth:s1/frames/4/boxes",
    "/tracks/synth:s1:run-r1:2",
    "/review-queue?limit=7",
    "/review-queue?dataset=synth&sequence=s1&limit=3",
    "/review-queue?category=Van&limit=4",
    "/sequences/synth:nope/tracks",
    "/tracks/synth:s1:run-zz:1",
]


def s3_env(s3_url: str, data_root: Path) -> ApiEnv:
    store = build_store(s3_url)
    settings = Settings(store_root=store.location, data_roots=(data_root,), export_burst=10_000)
    client = TestClient(create_app(settings), raise_server_exceptions=False)
    wait_until_checked(client)
    _, read_key = create_key(store, "read", "reader")
    _, write_key = create_key(store, "write", "writer")
    return ApiEnv(store, data_root.resolve(), settings, client, read_key, write_key)


def without_ingest_time(value: object) -> object:
    """``value`` without its ``ingested_at`` fields (the two stores were written seconds apart)."""
    if isinstance(value, dict):
        return {k: without_ingest_time(v) for k, v in value.items() if k != "ingested_at"}
    if isinstance(value, list):
        return [without_ingest_time(v) for v in value]
    return value


def answers(env: ApiEnv, urls: list[str]) -> dict[str, tuple[int, object]]:
    found = {}
    for url in urls:
        response = env.client.get(url, headers=env.read)
        found[url] = (response.status_code, without_ingest_time(response.json()))
    return found


@pytest.fixture
def env(s3_url: str, tmp_path: Path) -> ApiEnv:
    return s3_env(s3_url, tmp_path)


def test_every_read_answers_as_over_the_local_store(env: ApiEnv, api_env: ApiEnv) -> None:
    remote, local = answers(env, READ_ONLY), answers(api_env, READ_ONLY)
    assert [status for status, _ in remote.values()] == [200] * 9 + [404, 404]
    assert remote == local
    points = env.client.get("/sequences/synth:s1/frames/7/points", headers=env.read)
    assert points.status_code == 200
    assert points.content == api_env.client.get("/sequences/synth:s1/frames/7/points", headers=api_env.read).content
    detail = env.client.get("/sequences/synth:s1", headers=env.read).json()
    assert (detail["num_frames"], detail["num_tracks"]) == (S1_FRAMES, 10)
    assert env.client.get("/ready", headers=env.read).json()["store"] == "ok"


def test_a_correction_is_committed_to_object_storage(env: ApiEnv) -> None:
    boxes = [{"frame": f, "x": 1.0, "y": 2.0, "z": 0.0, "w": 1.8, "l": 4.2, "h": 1.5, "yaw": 0.1} for f in (2, 3)]
    response = env.client.post(
        "/tracks/synth:s1:run-r1:1/corrections", json={"boxes": boxes, "comment": "moved"}, headers=env.write
    )
    assert response.status_code == 201, response.text
    unit = response.json()["unit"]
    store: Store = env.store
    assert unit in store.committed_units("synth", "s1")
    reviewed = env.client.get(f"/tracks/synth:s1:{unit}:1", headers=env.read).json()
    assert reviewed["source"] == "human_reviewed" and reviewed["review"]["comment"] == "moved"
    queue = env.client.get("/review-queue?dataset=synth&sequence=s1&limit=100", headers=env.read).json()
    assert queue["items"], "the review queue still answers after the commit"


def test_keys_live_in_the_bucket_and_revoking_one_takes_effect_at_once(env: ApiEnv) -> None:
    assert {key.name for key in list_keys(env.store)} == {"reader", "writer"}
    assert env.client.get("/datasets", headers=env.read).status_code == 200
    reader = next(key for key in list_keys(env.store) if key.name == "reader")
    assert revoke_key(env.store, reader.key_id)
    assert env.client.get("/datasets", headers=env.read).status_code == 401
    assert not revoke_key(env.store, reader.key_id)


def test_a_damaged_object_is_reported_by_ready_and_left_out(env: ApiEnv) -> None:
    manifest = env.store.manifest("synth", "s1", "run-r2")
    assert manifest is not None
    boxes = manifest.file("boxes.parquet")
    assert boxes is not None
    env.store.objects.put(boxes.key, b"not parquet")
    ready = env.client.get("/ready", headers=env.read)
    assert ready.status_code == 200
    assert ready.json()["status"] == "degraded" and ready.json()["damaged"][0]["unit"] == "synth:s1:run-r2"
    queue = env.client.get("/review-queue?category=Van&limit=4", headers=env.read)
    assert queue.status_code == 200 and queue.json()["items"] == []


def test_an_unreachable_endpoint_is_503_and_the_service_stays_up(s3_url: str, tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    store = build_store(s3_url)
    _, key = create_key(store, "read", "reader")
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9")  # nothing listens there
    client = TestClient(create_app(Settings(store_root=s3_url, data_roots=(tmp_path,))), raise_server_exceptions=False)
    assert client.get("/health").status_code == 200
    for url in ("/datasets", "/sequences/synth:s1/tracks"):
        response = client.get(url, headers={"Authorization": f"Bearer {key}"})
        assert response.status_code == 503, response.text
        assert response.json()["detail"] == "the store's object storage cannot be reached; try again"
        assert "127.0.0.1" not in response.text
