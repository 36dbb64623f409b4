"""Keys and scopes on every route, CORS, oversized bodies, and the documented OpenAPI schema."""

from __future__ import annotations

import re

import pytest

from api.main import create_app
from storage.api_keys import create_key, revoke_key
from tests.api.conftest import ApiEnv

READ_ROUTES = [
    "/ready",
    "/datasets",
    "/datasets/synth/sequences",
    "/sequences/synth:s1",
    "/sequences/synth:s1/tracks",
    "/sequences/synth:s1/frames/0/boxes",
    "/sequences/synth:s1/frames/0/points",
    "/tracks/synth:s1:ingest:1",
    "/review-queue",
    "/runs/r1",
    "/sequences/synth:s1/export?format=openlabel",
    "/openapi.json",
]
WRITE_ROUTES = [
    ("/runs", {"flow": "semim", "parameters": {}}),
    ("/tracks/synth:s1:run-r1:1/corrections", {"boxes": []}),
    ("/sequences/synth:s1/tracks", {"category": "Car", "boxes": []}),
    ("/sequences/synth:s1/exports", {"format": "openlabel", "target": "x.json"}),
]


def _concrete(path: str) -> str:
    """A real URL for a route template (its path parameters filled with existing ids)."""
    values = {"dataset": "synth", "sequence_id": "synth:s1", "track_id": "synth:s1:ingest:1", "frame": "0"}
    return re.sub(r"{(\w+)}", lambda m: values.get(m.group(1), "r1"), path)


def test_every_route_but_health_needs_a_key(api_env: ApiEnv) -> None:
    paths = api_env.client.app.openapi()["paths"]
    routes = [(m.upper(), path) for path, item in paths.items() for m in item] + [("GET", "/openapi.json")]
    assert len(routes) == 18  # 15, and the review page's points, fit-box and new-track routes
    for method, path in routes:
        response = api_env.client.request(method, _concrete(path), json={})
        if path == "/health":
            assert response.status_code == 200
        else:
            assert response.status_code == 401, (method, path, response.text)
            assert response.headers["www-authenticate"] == "Bearer"


@pytest.mark.parametrize("path", READ_ROUTES)
def test_read_key_reads_everything(api_env: ApiEnv, path: str) -> None:
    assert api_env.client.get(path, headers=api_env.read).status_code == 200


def test_key_in_x_api_key_header(api_env: ApiEnv) -> None:
    response = api_env.client.get("/datasets", headers={"X-API-Key": api_env.read_key})
    assert response.status_code == 200


@pytest.mark.parametrize("key", ["", "nonsense", "al_000000000000_" + "A" * 43])
def test_unknown_keys_get_401(api_env: ApiEnv, key: str) -> None:
    for headers in ({"Authorization": f"Bearer {key}"}, {"X-API-Key": key}):
        assert api_env.client.get("/datasets", headers=headers).status_code == 401


def test_a_tampered_key_is_refused(api_env: ApiEnv) -> None:
    key = api_env.read_key[:-1] + ("A" if api_env.read_key[-1] != "A" else "B")
    assert api_env.client.get("/datasets", headers={"X-API-Key": key}).status_code == 401


def test_revoked_key_stops_working(writable_env: ApiEnv) -> None:
    record, key = create_key(writable_env.store, "read", "temporary")
    headers = {"X-API-Key": key}
    assert writable_env.client.get("/datasets", headers=headers).status_code == 200
    assert revoke_key(writable_env.store, record.key_id)
    assert writable_env.client.get("/datasets", headers=headers).status_code == 401


@pytest.mark.parametrize("path", ["/runs", "/tracks/synth:s1:run-r1:1/corrections"])
def test_authentication_comes_before_body_validation(api_env: ApiEnv, path: str) -> None:
    """A caller without a valid key learns nothing about how bodies are checked: 401, never 422."""
    broken = {"content": b'{"flow": ', "headers": {"content-type": "application/json"}}
    assert api_env.client.post(path, **broken).status_code == 401
    assert api_env.client.post(path, json={"unexpected": 1}).status_code == 401
    wrong = api_env.client.post(path, content=broken["content"], headers=broken["headers"] | {"X-API-Key": "nonsense"})
    assert wrong.status_code == 401 and wrong.headers["www-authenticate"] == "Bearer"
    # A read key on a write route is refused for its scope (403), whatever the body holds.
    for body in ({"content": broken["content"]}, {"content": b'{"boxes": [{"x": NaN}]}'}):
        read = api_env.client.post(path, **body, headers=broken["headers"] | api_env.read)
        assert read.status_code == 403 and "needs a write key" in read.json()["detail"], read.text
    # With a write key the body is checked as usual.
    valid = api_env.client.post(path, content=broken["content"], headers=broken["headers"] | api_env.write)
    assert valid.status_code == 422 and valid.json()["detail"][0]["type"] == "json_invalid"


@pytest.mark.parametrize(("path", "body"), WRITE_ROUTES)
def test_read_key_changes_nothing(writable_env: ApiEnv, path: str, body: dict) -> None:
    """COCO Annotator CVE-2026-2109: a low-privileged key must not change data."""
    before = sorted(p.relative_to(writable_env.data_root) for p in writable_env.data_root.rglob("*"))
    response = writable_env.client.post(path, json=body, headers=writable_env.read)
    assert response.status_code == 403
    assert "needs a write key" in response.json()["detail"]
    after = sorted(p.relative_to(writable_env.data_root) for p in writable_env.data_root.rglob("*"))
    assert after == before


def test_cors_allows_only_configured_origins(api_env: ApiEnv) -> None:
    from fastapi.testclient import TestClient

    settings = api_env.settings.model_copy(update={"cors_origins": ("http://viewer.local",)})
    client = TestClient(create_app(settings))
    preflight = {"Access-Control-Request-Method": "GET", "Access-Control-Request-Headers": "authorization"}
    allowed = client.options("/datasets", headers={"Origin": "http://viewer.local", **preflight})
    assert allowed.headers["access-control-allow-origin"] == "http://viewer.local"
    other = client.options("/datasets", headers={"Origin": "http://evil.example", **preflight})
    assert "access-control-allow-origin" not in other.headers
    # The default configuration allows no cross-origin reads at all.
    default = api_env.client.get("/datasets", headers={"Origin": "http://viewer.local", **api_env.read})
    assert "access-control-allow-origin" not in default.headers


def test_oversized_bodies_are_refused(writable_env: ApiEnv) -> None:
    limit = writable_env.settings.max_body_bytes
    body = b'{"flow": "semim", "parameters": {"x": "' + b"a" * limit + b'"}}'
    headers = {**writable_env.write, "Content-Type": "application/json"}
    response = writable_env.client.post("/runs", content=body, headers=headers)
    assert response.status_code == 413
    assert str(limit) in response.json()["detail"]

    def chunked() -> object:  # no Content-Length: the limit is counted while reading
        yield body[: limit // 2]
        yield body[limit // 2 :]

    response = writable_env.client.post("/runs", content=chunked(), headers=headers)
    assert response.status_code == 413


def test_openapi_documents_routes_errors_and_examples(api_env: ApiEnv) -> None:
    schema = api_env.client.get("/openapi.json", headers=api_env.read).json()
    paths = schema["paths"]
    assert set(paths) >= {
        "/health",
        "/ready",
        "/datasets",
        "/datasets/{dataset}/sequences",
        "/sequences/{sequence_id}",
        "/sequences/{sequence_id}/tracks",
        "/sequences/{sequence_id}/frames/{frame}/boxes",
        "/sequences/{sequence_id}/export",
        "/sequences/{sequence_id}/exports",
        "/tracks/{track_id}",
        "/tracks/{track_id}/corrections",
        "/review-queue",
        "/runs",
        "/runs/{run_id}",
    }
    assert set(schema["components"]["securitySchemes"]) == {"HTTPBearer", "APIKeyHeader"}
    assert {"401", "403", "404"} <= set(paths["/tracks/{track_id}"]["get"]["responses"])
    assert "429" in paths["/runs"]["post"]["responses"]
    components = schema["components"]["schemas"]
    assert components["TrackPublic"]["examples"][0]["id"] == "kitti:0000:run-3f2a:12"
    assert components["RunCreate"]["examples"]
    assert paths["/sequences/{sequence_id}"]["get"]["parameters"][0]["schema"]["examples"] == ["kitti:0000"]
