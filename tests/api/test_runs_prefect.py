"""POST /runs against a real Prefect server: the session's test harness, a deployment of the project's
``evaluate`` flow, the API's real Prefect client, and the flow run executed as a worker would.

The harness runs no worker, so a started run stays SCHEDULED until this test executes it with
``prefect flow-run execute`` (what a process worker runs for each flow run it picks up).
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from autolabel.data.types import Track
from autolabel.iou import center_distance, iou_3d
from autolabel.metrics import precision, success
from storage.runs import read_run_metrics
from storage.tracks import write_tracks
from tests.api.conftest import GROUND_TRUTH, make_env

REPO = Path(__file__).resolve().parents[2]


def _near(track: Track, shift_m: float, keep: slice) -> Track:
    """``track``'s frames ``keep``, every box moved ``shift_m`` along x."""
    boxes = track.boxes[keep].copy()
    boxes[:, 0] += shift_m
    return replace(track, frames=track.frames[keep], boxes=boxes, scores=np.ones(len(boxes)), source="auto")


# A prediction with partial overlap and missing frames: track 1 0.4 m off, track 2 exact for
# its first 4 of 6 frames, track 3 exact on every frame.
NEAR_TRUTH = (_near(GROUND_TRUTH[0], 0.4, slice(None)), _near(GROUND_TRUTH[1], 0.0, slice(0, 4)),
              _near(GROUND_TRUTH[2], 0.0, slice(None)))  # fmt: skip


def _pooled_scores(truth: tuple[Track, ...], predicted: tuple[Track, ...]) -> tuple[float, float]:
    """OPE Success / Precision computed by hand: every ground-truth frame pooled, a frame the
    prediction of the same track id lacks scoring IoU 0 and an infinite centre error."""
    by_id = {track.track_id: track for track in predicted}
    ious, errors = [], []
    for track in truth:
        guess = by_id[track.track_id]
        for frame, box in zip(track.frames, track.boxes, strict=True):
            hit = np.flatnonzero(guess.frames == frame)
            ious.append(iou_3d(guess.boxes[hit[0]], box).item() if hit.size else 0.0)
            errors.append(center_distance(guess.boxes[hit[0]], box).item() if hit.size else np.inf)
    return success(np.array(ious)), precision(np.array(errors))


@pytest.mark.slow
def test_post_runs_starts_the_deployment_and_get_runs_follows_it_to_completion(
    evaluate_deployment: str, tmp_path: Path
) -> None:
    env = make_env(tmp_path, prefect_api_url=evaluate_deployment, max_queued_runs=1)
    assert env.client.get("/ready", headers=env.read).json()["prefect"] == "reachable"
    write_tracks(env.store, "synth", "s1", NEAR_TRUTH, "near", source="auto", model_id="m1")
    parameters = {"dataset": "synth", "predictions_run_id": "near", "store_root": str(env.store.root)}
    started = env.client.post("/runs", json={"flow": "evaluate", "parameters": parameters}, headers=env.write)
    assert started.status_code == 202, started.text
    body = started.json()
    assert (body["flow"], body["deployment"], body["state"]) == ("evaluate", "evaluate/autolabel", "SCHEDULED")
    run_id = body["run_id"]

    status = env.client.get(f"/runs/{run_id}", headers=env.read).json()
    assert (status["prefect"], status["state"], status["metrics"]) == ("reachable", "SCHEDULED", {})
    # The server counts this run as queued: the limit of one refuses the next.
    again = env.client.post("/runs", json={"flow": "evaluate", "parameters": parameters}, headers=env.write)
    assert again.status_code == 429 and "queued or running" in again.json()["detail"]

    environment = os.environ | {"PREFECT_API_URL": evaluate_deployment, "AUTOLABEL_PROGRESS": "false"}
    executed = subprocess.run(
        [sys.executable, "-m", "prefect", "flow-run", "execute", run_id],
        cwd=REPO, env=environment, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert executed.returncode == 0, executed.stdout[-2000:] + executed.stderr[-2000:]

    done = env.client.get(f"/runs/{run_id}", headers=env.read).json()
    assert (done["state"], done["state_name"]) == ("COMPLETED", "Completed")
    stored = {m.name: m.value for m in read_run_metrics(env.store, run_id)}
    # Every ground-truth track of s1 is scored against run near's prediction of the same id.
    assert done["metrics"]["tracks"] == stored["tracks"] == len(GROUND_TRUTH) == 3
    reference = _pooled_scores(GROUND_TRUTH, NEAR_TRUTH)
    assert done["metrics"]["success"] == pytest.approx(reference[0]) and 20 < reference[0] < 90
    assert done["metrics"]["precision"] == pytest.approx(reference[1])
    assert done["end_time"] is not None
    # Finished, it no longer counts against the queue.
    later = env.client.post("/runs", json={"flow": "evaluate", "parameters": parameters}, headers=env.write)
    assert later.status_code == 202
