"""GET /sequences/{id}, its tracks (filters, pagination) and one frame's boxes."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from autolabel.data.types import Track
from storage.tracks import write_tracks
from tests.api.conftest import GROUND_TRUTH, RUN_R1, RUN_R2, S1_FRAMES, ApiEnv, make_track

ALL_TRACKS = len(GROUND_TRUTH) + len(RUN_R1) + len(RUN_R2)


def assert_track_equals(public: dict, track: Track, unit: str) -> None:
    assert public["id"] == f"synth:s1:{unit}:{track.track_id}"
    assert public["category"] == track.category
    assert public["num_boxes"] == len(track)
    assert [b["frame"] for b in public["boxes"]] == track.frames.tolist()
    boxes = np.array([[b[k] for k in ("x", "y", "z", "w", "l", "h", "yaw")] for b in public["boxes"]])
    np.testing.assert_allclose(boxes, track.boxes, atol=1e-6)
    if track.scores is None:
        assert all(b["score"] is None for b in public["boxes"])
        assert public["confidence"] is None
    else:
        np.testing.assert_allclose([b["score"] for b in public["boxes"]], track.scores, atol=1e-6)
        assert public["confidence"] == pytest.approx(track.scores.mean())


def test_sequence_detail_lists_frames_and_units(api_env: ApiEnv) -> None:
    body = api_env.client.get("/sequences/synth:s1", headers=api_env.read).json()
    assert body["id"] == "synth:s1"
    assert body["num_tracks"] == ALL_TRACKS
    assert body["num_boxes"] == sum(len(t) for t in (*GROUND_TRUTH, *RUN_R1, *RUN_R2))
    assert body["units"] == [
        {"unit": "ingest", "num_tracks": 3, "num_boxes": sum(len(t) for t in GROUND_TRUTH)},
        {"unit": "run-r1", "num_tracks": 5, "num_boxes": 75},
        {"unit": "run-r2", "num_tracks": 2, "num_boxes": 20},
    ]
    assert [f["index"] for f in body["frames"]] == list(range(S1_FRAMES))
    assert [f["timestamp"] for f in body["frames"]] == pytest.approx([0.1 * i for i in range(S1_FRAMES)])
    assert all(f["num_points"] == 50 and not f["missing"] for f in body["frames"])


def test_unknown_sequence_is_404_and_malformed_id_422(api_env: ApiEnv) -> None:
    assert api_env.client.get("/sequences/synth:nope", headers=api_env.read).status_code == 404
    assert api_env.client.get("/sequences/nope:s1/tracks", headers=api_env.read).status_code == 404
    response = api_env.client.get("/sequences/synth-s1", headers=api_env.read)
    assert response.status_code == 422
    assert "pattern" in response.json()["detail"][0]["msg"]


def test_tracks_carry_boxes_scores_and_provenance(api_env: ApiEnv) -> None:
    body = api_env.client.get("/sequences/synth:s1/tracks?limit=100", headers=api_env.read).json()
    assert body["total"] == ALL_TRACKS and body["next_cursor"] is None
    items = body["items"]
    assert [t["unit"] for t in items] == ["ingest"] * 3 + ["run-r1"] * 5 + ["run-r2"] * 2
    for public, track in zip(items[:3], GROUND_TRUTH, strict=True):
        assert_track_equals(public, track, "ingest")
        assert (public["source"], public["run_id"], public["model_id"]) == ("ground_truth", None, None)
    for public, track in zip(items[3:8], RUN_R1, strict=True):
        assert_track_equals(public, track, "run-r1")
        assert (public["source"], public["run_id"], public["model_id"], public["round"]) == (
            "auto",
            "r1",
            "m1",
            1,
        )
    for public, track in zip(items[8:], RUN_R2, strict=True):
        assert_track_equals(public, track, "run-r2")
        assert (public["source"], public["model_id"], public["round"]) == ("pseudo", "m2", None)


def test_cursor_pagination_visits_every_track_once(api_env: ApiEnv) -> None:
    seen, cursor, pages = [], None, 0
    while True:
        params = {"limit": 3, **({"cursor": cursor} if cursor else {})}
        body = api_env.client.get("/sequences/synth:s1/tracks", params=params, headers=api_env.read).json()
        assert body["total"] == ALL_TRACKS
        assert len(body["items"]) <= 3
        seen += [t["id"] for t in body["items"]]
        pages += 1
        cursor = body["next_cursor"]
        if cursor is None:
            break
    assert pages == 4
    everything = api_env.client.get("/sequences/synth:s1/tracks?limit=100", headers=api_env.read).json()
    assert seen == [t["id"] for t in everything["items"]]


@pytest.mark.parametrize(
    ("query", "expected"),
    [
        ("source=ground_truth", ["ingest:1", "ingest:2", "ingest:3"]),
        ("run_id=r2", ["run-r2:1", "run-r2:2"]),
        ("model_id=m1&category=Car", [f"run-r1:{i}" for i in range(1, 6)]),
        ("category=Pedestrian", ["ingest:2"]),
        ("category=Tram", []),
    ],
)
def test_track_filters(api_env: ApiEnv, query: str, expected: list[str]) -> None:
    body = api_env.client.get(f"/sequences/synth:s1/tracks?{query}", headers=api_env.read).json()
    assert [t["id"].removeprefix("synth:s1:") for t in body["items"]] == expected
    assert body["total"] == len(expected)


def test_min_confidence_keeps_confident_and_unscored_tracks(api_env: ApiEnv) -> None:
    threshold = 0.5
    body = api_env.client.get(f"/sequences/synth:s1/tracks?min_confidence={threshold}", headers=api_env.read).json()
    expected = [f"ingest:{t.track_id}" for t in GROUND_TRUTH]
    expected += [f"run-r1:{t.track_id}" for t in RUN_R1 if t.scores.mean() >= threshold]
    expected += [f"run-r2:{t.track_id}" for t in RUN_R2 if t.scores.mean() >= threshold]
    assert [t["id"].removeprefix("synth:s1:") for t in body["items"]] == expected
    assert len(expected) < ALL_TRACKS  # the threshold removed some


@pytest.mark.parametrize(
    "query",
    [
        "limit=0",
        "limit=x",
        "limit=100000",
        "min_confidence=2",
        "source=robot",
        "run_id=a/b",
        "cursor=%%%",
        "cursor=AAAA",
    ],
)
def test_malformed_track_parameters_are_422_with_a_message(api_env: ApiEnv, query: str) -> None:
    response = api_env.client.get(f"/sequences/synth:s1/tracks?{query}", headers=api_env.read)
    assert response.status_code == 422, query
    detail = response.json()["detail"]
    assert detail[0]["loc"][0] == "query" and detail[0]["msg"]


def test_frame_boxes_lists_every_box_of_the_frame(api_env: ApiEnv) -> None:
    frame = 5
    body = api_env.client.get(f"/sequences/synth:s1/frames/{frame}/boxes", headers=api_env.read).json()
    assert body["frame"] == frame and body["timestamp"] == pytest.approx(0.5) and body["missing"] is False
    expected = [
        (unit, t)
        for unit, tracks in (("ingest", GROUND_TRUTH), ("run-r1", RUN_R1), ("run-r2", RUN_R2))
        for t in tracks
        if frame in t.frames
    ]
    assert [b["track"] for b in body["boxes"]] == [f"synth:s1:{u}:{t.track_id}" for u, t in expected]
    for box, (_, track) in zip(body["boxes"], expected, strict=True):
        row = int(np.searchsorted(track.frames, frame))
        np.testing.assert_allclose([box[k] for k in ("x", "y", "z", "w", "l", "h", "yaw")], track.boxes[row], atol=1e-6)
    filtered = api_env.client.get(f"/sequences/synth:s1/frames/{frame}/boxes?run_id=r1", headers=api_env.read)
    assert {b["run_id"] for b in filtered.json()["boxes"]} == {"r1"}


def test_frame_out_of_range_is_404(api_env: ApiEnv) -> None:
    response = api_env.client.get(f"/sequences/synth:s1/frames/{S1_FRAMES}/boxes", headers=api_env.read)
    assert response.status_code == 404
    assert api_env.client.get("/sequences/synth:s1/frames/-1/boxes", headers=api_env.read).status_code == 422


def test_reads_never_see_a_half_written_run(writable_env: ApiEnv) -> None:
    """While runs are committed, each answer holds every run whole (all tracks, all boxes) or not at all."""
    tracks = [make_track(i, range(0, S1_FRAMES), seed=7, scored=True) for i in range(1, 21)]
    stop = threading.Event()
    written: list[str] = []

    def writer() -> None:
        for n in range(15):
            run = f"w{n}"
            write_tracks(writable_env.store, "synth", "s1", tracks, run, source="auto")
            written.append(run)
        stop.set()

    thread = threading.Thread(target=writer)
    thread.start()
    reads = 0
    while not stop.is_set() or reads < 5:
        body = writable_env.client.get("/sequences/synth:s1/tracks?limit=1000", headers=writable_env.read).json()
        reads += 1
        per_run: dict[str, int] = {}
        for track in body["items"]:
            assert len(track["boxes"]) == track["num_boxes"]
            if track["run_id"] and track["run_id"].startswith("w"):
                per_run[track["run_id"]] = per_run.get(track["run_id"], 0) + 1
                assert track["num_boxes"] == S1_FRAMES
        assert all(count == len(tracks) for count in per_run.values()), per_run
    thread.join()
    final = writable_env.client.get("/sequences/synth:s1/tracks?limit=1000", headers=writable_env.read).json()
    assert final["total"] == ALL_TRACKS + 15 * len(tracks)
    assert len(written) == 15
