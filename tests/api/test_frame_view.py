"""The review page's routes: /app, a frame's points as binary, fit-box, new tracks, queue filters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autolabel.data.types import Frame
from storage.connection import connect
from storage.frames import read_frame
from storage.ingest import ingest_sources
from storage.tracks import read_tracks
from tests.api.conftest import RUN_R1, RUN_R2, ApiEnv
from tests.autolabel.refine.lidar_scene import parked_car_boxes, parked_car_sweep
from tests.storage.samples import synthetic_source


def test_the_page_and_its_files_are_served_with_a_same_origin_policy(api_env: ApiEnv) -> None:
    page = api_env.client.get("/app")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert page.headers["content-security-policy"].startswith("default-src 'self'")
    assert '<script src="/app/app.js">' in page.text
    script = api_env.client.get("/app/app.js")
    assert script.status_code == 200 and "sessionStorage" in script.text
    for name, defines in (("views.js", "function boxView("), ("perspective.js", "function drawPerspective(")):
        assert f'<script src="/app/{name}">' in page.text
        served = api_env.client.get(f"/app/{name}")
        assert served.status_code == 200 and served.headers["content-type"].startswith("text/javascript")
        assert defines in served.text
    assert api_env.client.get("/app/index.py").status_code == 404
    assert api_env.client.get("/app/..%2Fmain.py").status_code == 404


def test_points_are_the_frames_xyz_as_little_endian_float32(api_env: ApiEnv) -> None:
    response = api_env.client.get("/sequences/synth:s1/frames/3/points", headers=api_env.read)
    assert response.status_code == 200
    assert response.headers["content-type"] == "application/octet-stream"
    assert response.headers["x-autolabel-point-count"] == "50"
    points = np.frombuffer(response.content, dtype="<f4").reshape(-1, 3)
    np.testing.assert_array_equal(points, read_frame(api_env.store, "synth", "s1", 3).points[:, :3])


def test_points_need_a_key_and_a_frame_of_the_sequence(api_env: ApiEnv) -> None:
    assert api_env.client.get("/sequences/synth:s1/frames/3/points").status_code == 401
    past = api_env.client.get("/sequences/synth:s1/frames/20/points", headers=api_env.read)
    assert past.status_code == 404 and past.json()["detail"] == "sequence synth:s1 has frames 0..19, not 20"
    assert api_env.client.get("/sequences/synth:nope/frames/0/points", headers=api_env.read).status_code == 404


@pytest.fixture()
def parked_env(writable_env: ApiEnv) -> ApiEnv:
    """writable_env plus sequence sim:parked: 2 frames of the simulator's parked-car sweep."""
    sweep = parked_car_sweep()
    frames = [Frame(i, sweep.copy(), 0.1 * i) for i in range(2)]
    ingest_sources(
        writable_env.store, "sim", "synthetic", Path("/synthetic"), [synthetic_source("parked", frames)], progress=False
    )
    return writable_env


def test_fit_box_boxes_the_clicked_car_with_a_read_key(parked_env: ApiEnv) -> None:
    for truth in parked_car_boxes():
        click = {"x": truth[0] + 0.5, "y": truth[1] - 0.3}
        response = parked_env.client.post("/sequences/sim:parked/frames/1/fit-box", json=click, headers=parked_env.read)
        assert response.status_code == 200, response.text
        box = response.json()
        assert np.hypot(box["x"] - truth[0], box["y"] - truth[1]) < 0.3
        assert abs((box["yaw"] - truth[6] + np.pi / 2) % np.pi - np.pi / 2) < np.radians(10)
        assert box["num_points"] > 300


def test_fit_box_on_the_open_road_is_a_one_line_422(parked_env: ApiEnv) -> None:
    response = parked_env.client.post(
        "/sequences/sim:parked/frames/0/fit-box", json={"x": 0, "y": 6}, headers=parked_env.read
    )
    assert response.status_code == 422
    assert response.json() == {"detail": "frame 0: nothing stands above the ground near the click"}
    bad = parked_env.client.post(
        "/sequences/sim:parked/frames/0/fit-box", json={"x": "NaN", "y": 0}, headers=parked_env.read
    )
    assert bad.status_code == 422


def _new_track(env: ApiEnv, headers: dict[str, str], **body: object) -> object:
    box = {"frame": 0, "x": 13.0, "y": -2.5, "z": -0.98, "w": 1.8, "l": 4.3, "h": 1.5, "yaw": 0.0}
    return env.client.post(
        "/sequences/sim:parked/tracks", json={"category": "Car", "boxes": [box], **body}, headers=headers
    )


def test_a_new_track_needs_a_write_key_and_is_stored_human_reviewed(parked_env: ApiEnv) -> None:
    refused = _new_track(parked_env, parked_env.read)
    assert refused.status_code == 403
    assert read_tracks(connect(parked_env.store), "sim", "parked") == []
    first = _new_track(parked_env, parked_env.write)
    second = _new_track(parked_env, parked_env.write, comment="the van behind")
    assert first.status_code == second.status_code == 201, first.text
    made = [first.json(), second.json()]
    assert [(t["source"], t["run_id"], t["track_id"]) for t in made] == [
        ("human_reviewed", "first-boxes", 1),
        ("human_reviewed", "first-boxes", 2),
    ]
    assert made[0]["boxes"][0]["score"] is None and made[0]["review"]["reviewer"] == "writer"
    stored = read_tracks(connect(parked_env.store), "sim", "parked", run_id="first-boxes")
    assert [t.track_id for t in stored] == [1, 2]
    np.testing.assert_allclose(stored[0].boxes, [[13.0, -2.5, -0.98, 1.8, 4.3, 1.5, 0.0]])


def test_a_new_track_with_an_unknown_category_or_frame_is_refused(parked_env: ApiEnv) -> None:
    assert _new_track(parked_env, parked_env.write, category="Tank").status_code == 422
    box = {"frame": 2, "x": 1.0, "y": 1.0, "z": 0.0, "w": 1.0, "l": 1.0, "h": 1.0, "yaw": 0.0}
    late = parked_env.client.post(
        "/sequences/sim:parked/tracks", json={"category": "Car", "boxes": [box]}, headers=parked_env.write
    )
    assert late.status_code == 422 and "outside the sequence's frames 0..1" in late.text
    twice = {"frame": 0, "x": 1.0, "y": 1.0, "z": 0.0, "w": 1.0, "l": 1.0, "h": 1.0, "yaw": 0.0}
    doubled = parked_env.client.post(
        "/sequences/sim:parked/tracks", json={"category": "Car", "boxes": [twice, twice]}, headers=parked_env.write
    )
    assert doubled.status_code == 422 and "each frame may have at most one box" in doubled.text
    assert read_tracks(connect(parked_env.store), "sim", "parked") == []


def _lowest_units(env: ApiEnv, query: str) -> set[str]:
    response = env.client.get(f"/review-queue?limit=100&{query}", headers=env.read)
    assert response.status_code == 200, response.text
    return {item["lowest_track"].split(":")[2] for item in response.json()["items"]}


def test_the_queue_filters_by_category_run_and_dataset(api_env: ApiEnv) -> None:
    assert _lowest_units(api_env, "") == {"run-r1", "run-r2"}
    assert _lowest_units(api_env, "category=Van") == {"run-r2"}
    assert _lowest_units(api_env, "category=Car") == {"run-r1"}
    assert _lowest_units(api_env, "run_id=r1") == {"run-r1"}
    assert _lowest_units(api_env, "dataset=synth&category=Pedestrian") == set()
    vans = api_env.client.get("/review-queue?limit=100&category=Van", headers=api_env.read).json()["items"]
    assert len(vans) == len(set(RUN_R2[0].frames.tolist()) | set(RUN_R2[1].frames.tolist()))
    assert min(item["min_confidence"] for item in vans) == pytest.approx(min(t.scores.min() for t in RUN_R2))
    assert len(RUN_R1) == 5
