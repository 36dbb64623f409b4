"""NaN and Infinity in a JSON body (Python's json reads them; JSON has no such numbers): 422 with a
readable message, never a 500 from the error handler trying to echo them back.
"""

from __future__ import annotations

import json

import pytest

from tests.api.conftest import ApiEnv

JSON = {"content-type": "application/json"}
BOX = '{{"frame": 1, "x": {x}, "y": 0, "z": 0, "w": {w}, "l": 4, "h": 1.5, "yaw": 0}}'
CORRECTIONS = "/tracks/synth:s1:run-r1:1/corrections"


def _not_json(constant: str) -> None:
    raise AssertionError(f"the answer holds {constant}, which is not JSON")


@pytest.mark.parametrize(
    ("path", "body", "field"),
    [
        (CORRECTIONS, '{"boxes": [' + BOX.format(x="NaN", w="2") + "]}", "x"),
        (CORRECTIONS, '{"boxes": [' + BOX.format(x="1", w="Infinity") + "]}", "w"),
        (CORRECTIONS, '{"boxes": [' + BOX.format(x="-Infinity", w="NaN") + "]}", "x"),
        (
            "/sequences/synth:s1/exports",
            '{"format": "kitti", "target": "a.txt", "min_confidence": NaN}',
            "min_confidence",
        ),
        ("/runs", '{"flow": "evaluate", "parameters": {"threshold": Infinity}}', "parameters"),
    ],
)
def test_non_finite_numbers_in_a_body_are_422(writable_env: ApiEnv, path: str, body: str, field: str) -> None:
    before = sorted(writable_env.data_root.rglob("*"))
    response = writable_env.client.post(path, content=body.encode(), headers=JSON | writable_env.write)
    assert response.status_code == 422, response.text
    errors = response.json()["detail"]
    assert any(field in error["loc"] for error in errors), errors
    assert all(isinstance(error["msg"], str) and error["msg"] for error in errors)
    json.loads(response.text, parse_constant=_not_json)  # the answer itself is strict JSON
    assert sorted(writable_env.data_root.rglob("*")) == before


def test_non_finite_query_numbers_are_422(api_env: ApiEnv) -> None:
    for value in ("nan", "inf", "-Infinity"):
        response = api_env.client.get(f"/sequences/synth:s1/tracks?min_confidence={value}", headers=api_env.read)
        assert response.status_code == 422, (value, response.text)
        assert response.json()["detail"][0]["loc"] == ["query", "min_confidence"]
