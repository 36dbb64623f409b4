"""GET /datasets and GET /datasets/{dataset}/sequences over the synthetic store."""

from __future__ import annotations

import pytest

from tests.api.conftest import S1_FRAMES, S2_FRAMES, ApiEnv


def test_datasets_sum_their_sequences(api_env: ApiEnv) -> None:
    response = api_env.client.get("/datasets", headers=api_env.read)
    assert response.status_code == 200
    assert response.json() == {
        "items": [
            {
                "name": "synth",
                "num_sequences": 2,
                "num_frames": S1_FRAMES + S2_FRAMES,
                "num_points": 20 * 50 + 10 * 30,
            }
        ]
    }


def test_sequences_of_a_dataset(api_env: ApiEnv) -> None:
    body = api_env.client.get("/datasets/synth/sequences", headers=api_env.read).json()
    assert body["dataset"] == "synth"
    assert [(s["id"], s["name"], s["num_frames"]) for s in body["items"]] == [
        ("synth:s1", "s1", S1_FRAMES),
        ("synth:s2", "s2", S2_FRAMES),
    ]
    first = body["items"][0]
    assert first["channels"] == ["x", "y", "z", "r"]
    assert first["source_format"] == "synthetic"
    assert first["num_points"] == 20 * 50


def test_unknown_dataset_is_404(api_env: ApiEnv) -> None:
    response = api_env.client.get("/datasets/nope/sequences", headers=api_env.read)
    assert response.status_code == 404
    assert "nope" in response.json()["detail"]


@pytest.mark.parametrize("name", ["_schema", "a b", "-a", "a;b", "x" * 129])
def test_malformed_dataset_name_is_422(api_env: ApiEnv, name: str) -> None:
    response = api_env.client.get(f"/datasets/{name}/sequences", headers=api_env.read)
    assert response.status_code == 422, response.text
    assert response.json()["detail"][0]["loc"] == ["path", "dataset"]


def test_dot_dot_never_reaches_a_dataset_route(api_env: ApiEnv) -> None:
    """The client normalises ``/datasets/../sequences`` to ``/sequences``: no dataset route."""
    response = api_env.client.get("/datasets/../sequences", headers=api_env.read)
    assert response.status_code == 404 and "detail" in response.json()
