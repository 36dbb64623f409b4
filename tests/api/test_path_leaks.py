"""No answer names a server folder: a store under a distinctive path, every error route hit, and
the path's distinctive part must appear in no body (404s, 400s, 409s, 422s, /ready).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.api.conftest import ApiEnv, make_env

MARK = "srv-9f3c2a-secret"


@pytest.fixture()
def env(tmp_path: Path) -> ApiEnv:
    return make_env(tmp_path / MARK, export_burst=10_000)


def test_error_answers_never_name_server_folders(env: ApiEnv) -> None:
    root = str(env.data_root)
    outside = str(env.data_root.parent / "elsewhere" / "x.txt")
    (env.settings.exports_folder).mkdir(parents=True, exist_ok=True)
    (env.settings.exports_folder / "taken.txt").write_text("x")
    answers = [
        env.client.get("/sequences/synth:nope", headers=env.read),
        env.client.get("/sequences/nope:s1/tracks", headers=env.read),
        env.client.get("/tracks/synth:s1:run-zz:1", headers=env.read),
        env.client.get("/sequences/synth:s1/frames/999/boxes", headers=env.read),
        env.client.get("/runs/no-such-run", headers=env.read),
        env.client.get("/ready", headers=env.read),
        env.client.post("/sequences/synth:s1/exports", json={"format": "kitti", "target": outside}, headers=env.write),
        env.client.post("/sequences/synth:s1/exports", json={"format": "kitti", "target": root}, headers=env.write),
        env.client.post(
            "/sequences/synth:s1/exports", json={"format": "kitti", "target": "taken.txt"}, headers=env.write
        ),
        env.client.post(
            "/sequences/synth:s1/exports",
            json={"format": "kitti", "target": str(env.store.root / "x.txt")},
            headers=env.write,
        ),
        env.client.post("/runs", json={"flow": "evaluate", "parameters": {"checkpoint": outside}}, headers=env.write),
        env.client.post("/runs", json={"flow": "evaluate", "parameters": {"checkpoint": root}}, headers=env.write),
    ]
    codes = [answer.status_code for answer in answers]
    assert codes == [404, 404, 404, 404, 404, 200, 400, 400, 409, 400, 400, 503], codes
    for answer in answers:
        assert MARK not in answer.text, answer.text


def test_a_damaged_sweep_is_reported_without_its_server_path(env: ApiEnv) -> None:
    """A frame whose points file is truncated: the error names the unit's file, not where it lies."""
    points = next(env.store.unit_dir("synth", "s1", "ingest").rglob("points*"))
    points.write_bytes(points.read_bytes()[:37])
    answer = env.client.get("/sequences/synth:s1/export?format=mcap&run_id=r1", headers=env.read)
    assert answer.status_code in (400, 503), answer.text
    assert MARK not in answer.text, answer.text
