"""GET /tracks/{id} and POST /tracks/{id}/corrections (stored as human-reviewed labels)."""

from __future__ import annotations

import numpy as np
import pytest

from storage.connection import connect
from storage.tracks import read_tracks
from tests.api.conftest import RUN_R1, S1_FRAMES, ApiEnv
from tests.api.test_sequences import assert_track_equals


def test_get_track_by_id(api_env: ApiEnv) -> None:
    response = api_env.client.get("/tracks/synth:s1:run-r1:3", headers=api_env.read)
    assert response.status_code == 200
    body = response.json()
    assert_track_equals(body, RUN_R1[2], "run-r1")
    assert body["first_frame"] == 3 and body["last_frame"] == 17 and body["review"] is None


@pytest.mark.parametrize(
    ("track", "status"),
    [
        ("synth:s1:run-r1:99", 404),
        ("synth:s1:run-zz:1", 404),
        ("synth:s9:ingest:1", 404),
        ("nope:s1:ingest:1", 404),
        ("synth:s1:ingest", 422),
        ("synth:s1:ingest:-1", 422),
        ("synth:s1:ingest:1x", 422),
        ("synth:s1:ing est:1", 422),
    ],
)
def test_unknown_track_404_malformed_422(api_env: ApiEnv, track: str, status: int) -> None:
    assert api_env.client.get(f"/tracks/{track}", headers=api_env.read).status_code == status


def correction(frames: list[int], dx: float = 0.5) -> dict:
    boxes = []
    original = RUN_R1[0]
    for frame in frames:
        row = int(np.searchsorted(original.frames, frame))
        x, y, z, w, length, h, yaw = original.boxes[min(row, len(original) - 1)]
        boxes.append({"frame": frame, "x": x + dx, "y": y, "z": z, "w": w, "l": length, "h": h, "yaw": yaw})
    return {"boxes": boxes, "comment": "moved it"}


def test_correction_is_stored_as_a_human_reviewed_track(writable_env: ApiEnv) -> None:
    frames = [3, 1, 2, 5]  # any order; frame 4 left out: there was no object
    response = writable_env.client.post(
        "/tracks/synth:s1:run-r1:1/corrections", json=correction(frames), headers=writable_env.write
    )
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["unit"].startswith("review-")
    assert body["id"] == f"synth:s1:{body['unit']}:1"
    assert (body["source"], body["run_id"], body["model_id"], body["confidence"]) == (
        "human_reviewed",
        "r1",
        "m1",
        None,
    )
    assert [b["frame"] for b in body["boxes"]] == [1, 2, 3, 5]
    assert body["review"]["reviewer"] == "writer"
    assert body["review"]["corrects"] == "synth:s1:run-r1:1"
    assert body["review"]["comment"] == "moved it"
    # The next SEMIM round reads it from the store like any other label.
    reviewed = read_tracks(connect(writable_env.store), "synth", "s1", source="human_reviewed")
    assert len(reviewed) == 1 and reviewed[0].track_id == 1 and reviewed[0].run_id == "r1"
    expected = np.array(
        [[b[k] for k in ("x", "y", "z", "w", "l", "h", "yaw")] for b in correction([1, 2, 3, 5])["boxes"]]
    )
    np.testing.assert_allclose(reviewed[0].boxes, expected)
    assert reviewed[0].scores is None
    # The corrected track stays as it was, and the new one is served like every track.
    again = writable_env.client.get(f"/tracks/{body['id']}", headers=writable_env.read).json()
    assert again == body
    assert_track_equals(
        writable_env.client.get("/tracks/synth:s1:run-r1:1", headers=writable_env.read).json(),
        RUN_R1[0],
        "run-r1",
    )


def test_boxes_left_unreviewed_keep_their_scores_and_the_reviewed_ones_have_none(writable_env: ApiEnv) -> None:
    """The review page marks the boxes a person moved or accepted; SEMIM trusts only those fully."""
    original = RUN_R1[0]  # frames 1..15
    moved = correction([1])["boxes"]
    kept = [{**box, "reviewed": False} for box in correction([2, 3], dx=0.0)["boxes"]]
    response = writable_env.client.post(
        "/tracks/synth:s1:run-r1:1/corrections", json={"boxes": moved + kept}, headers=writable_env.write
    )
    assert response.status_code == 201, response.text
    body = response.json()
    scores = [b["score"] for b in body["boxes"]]
    assert scores[0] is None and scores[1:] == pytest.approx(original.scores[1:3].tolist(), abs=1e-6)
    assert body["confidence"] == pytest.approx(original.scores[1:3].mean())
    stored = read_tracks(connect(writable_env.store), "synth", "s1", source="human_reviewed")[0]
    assert np.isnan(stored.scores[0]) and stored.scores[1:] == pytest.approx(original.scores[1:3])


def test_correction_may_change_the_category_or_empty_the_track(writable_env: ApiEnv) -> None:
    url = "/tracks/synth:s1:run-r1:2/corrections"
    response = writable_env.client.post(url, json={"boxes": [], "category": "Van"}, headers=writable_env.write)
    assert response.status_code == 201
    assert (response.json()["category"], response.json()["num_boxes"]) == ("Van", 0)


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (
            {"boxes": [{"frame": S1_FRAMES, "x": 0, "y": 0, "z": 0, "w": 1, "l": 1, "h": 1, "yaw": 0}]},
            "boxes",
        ),
        ({"boxes": [{"frame": 0, "x": 0, "y": 0, "z": 0, "w": -1, "l": 1, "h": 1, "yaw": 0}]}, "w"),
        ({"boxes": [{"frame": 0, "x": "nan", "y": 0, "z": 0, "w": 1, "l": 1, "h": 1, "yaw": 0}]}, "x"),
        ({"boxes": [{"frame": 0, "x": 0, "y": 0, "z": 0, "w": 1, "l": 1, "h": 1}]}, "yaw"),
        (
            {"boxes": [{"frame": 0, "x": 0, "y": 0, "z": 0, "w": 1, "l": 1, "h": 1, "yaw": 0, "extra": 1}]},
            "extra",
        ),
        ({"boxes": correction([1, 1])["boxes"]}, "boxes"),
        ({"boxes": [], "category": "Spaceship"}, "category"),
        ({"boxes": [{**correction([1])["boxes"][0], "reviewed": False}]}, "boxes"),  # moved, yet "not reviewed"
        ({"boxes": [{**correction([20], dx=0.0)["boxes"][0], "reviewed": False}]}, "boxes"),  # a frame it lacks
        ({"frames": []}, "boxes"),
    ],
)
def test_bad_corrections_are_422_and_write_nothing(writable_env: ApiEnv, body: dict, field: str) -> None:
    response = writable_env.client.post("/tracks/synth:s1:run-r1:1/corrections", json=body, headers=writable_env.write)
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert any(field in [str(part) for part in error["loc"]] or field in error["msg"] for error in detail), detail
    assert not list(writable_env.store.sequence_dir("synth", "s1").glob("unit=review-*"))


def test_correction_of_unknown_track_is_404(writable_env: ApiEnv) -> None:
    response = writable_env.client.post(
        "/tracks/synth:s1:run-r1:42/corrections", json={"boxes": []}, headers=writable_env.write
    )
    assert response.status_code == 404


def test_malformed_json_body_is_422(writable_env: ApiEnv) -> None:
    headers = {**writable_env.write, "Content-Type": "application/json"}
    response = writable_env.client.post("/tracks/synth:s1:run-r1:1/corrections", content=b"{nope", headers=headers)
    assert response.status_code == 422
