"""GET /review-queue: lowest-confidence frames first, reviewed tracks left out."""

from __future__ import annotations

import numpy as np
import pytest

from tests.api.conftest import RUN_R1, RUN_R2, ApiEnv


def expected_queue(tracks: list[tuple[str, object]], excluded: set[tuple[str, int]] = frozenset()) -> list[tuple]:
    """(frame, min score, mean score, boxes, lowest track) per frame, lowest first, from the tracks."""
    by_frame: dict[int, list[tuple[float, str]]] = {}
    for unit, track in tracks:
        if (unit, track.track_id) in excluded:
            continue
        for frame, score in zip(track.frames.tolist(), track.scores.tolist(), strict=True):
            by_frame.setdefault(frame, []).append((score, f"synth:s1:{unit}:{track.track_id}"))
    rows = [
        (frame, min(s for s, _ in boxes), float(np.mean([s for s, _ in boxes])), len(boxes), min(boxes)[1])
        for frame, boxes in by_frame.items()
    ]
    return sorted(rows, key=lambda r: (r[1], r[0]))


SCORED = [("run-r1", t) for t in RUN_R1] + [("run-r2", t) for t in RUN_R2]


def queue(env: ApiEnv, query: str) -> list[tuple]:
    response = env.client.get(f"/review-queue?{query}", headers=env.read)
    assert response.status_code == 200, response.text
    return [
        (q["frame"], q["min_confidence"], q["mean_confidence"], q["num_boxes"], q["lowest_track"])
        for q in response.json()["items"]
    ]


def test_lowest_confidence_frames_come_first(api_env: ApiEnv) -> None:
    got = queue(api_env, "sequence_id=synth:s1&limit=100")
    expected = expected_queue(SCORED)
    assert [(f, n, t) for f, _, _, n, t in got] == [(f, n, t) for f, _, _, n, t in expected]
    np.testing.assert_allclose([g[1] for g in got], [e[1] for e in expected])
    np.testing.assert_allclose([g[2] for g in got], [e[2] for e in expected])


def test_limit_and_whole_store(api_env: ApiEnv) -> None:
    assert len(queue(api_env, "limit=3")) == 3
    assert queue(api_env, "limit=3") == queue(api_env, "sequence_id=synth:s1&limit=3")
    assert queue(api_env, "sequence_id=synth:s2") == []  # no scored boxes there


@pytest.mark.parametrize(
    ("query", "status"), [("sequence_id=synth:nope", 404), ("sequence_id=bad", 422), ("limit=0", 422)]
)
def test_bad_queue_parameters(api_env: ApiEnv, query: str, status: int) -> None:
    assert api_env.client.get(f"/review-queue?{query}", headers=api_env.read).status_code == status


def test_a_corrected_track_leaves_the_queue(writable_env: ApiEnv) -> None:
    lowest = queue(writable_env, "sequence_id=synth:s1&limit=1")[0][4]
    unit, number = lowest.split(":")[2], int(lowest.split(":")[3])
    response = writable_env.client.post(f"/tracks/{lowest}/corrections", json={"boxes": []}, headers=writable_env.write)
    assert response.status_code == 201
    got = queue(writable_env, "sequence_id=synth:s1&limit=100")
    assert all(row[4] != lowest for row in got)
    expected = expected_queue(SCORED, excluded={(unit, number)})
    assert [(f, n, t) for f, _, _, n, t in got] == [(f, n, t) for f, _, _, n, t in expected]
