"""auto_label follows a track a person started on the review page (issue 12's "follow" button).

The page's path without the browser: a click on a car in frame 0 of a simulated sequence gets
the box fitted to its points (autolabel.refine.cluster_box, what POST .../fit-box answers), it
is saved as a new track (storage.new_tracks, what POST /sequences/{id}/tracks does), and
auto_label runs with the parameters the page's button sends (init_run_id "first-boxes",
to_end). The simulator's ground truth says where the car really is in every frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autolabel.refine.cluster_box import fit_cluster_box
from flows.auto_label import auto_label
from storage.connection import connect
from storage.frames import read_frame
from storage.layout import Store
from storage.new_tracks import NEW_TRACK_RUN_ID, write_new_track
from storage.tracks import read_tracks
from tests.flows.conftest import LABELLED, make_flow_store

CARS = (14, 12)  # ground-truth ids of two parked cars 6-10 m from the sensor in sequence 0000 ("lab"), frames 0..11
CENTRE_TOLERANCE_M = 0.6  # every frame's box centre within this of the truth (bird's-eye)
DRIFT_TOLERANCE_M = 0.3  # and within this of frame 0's error (the fitted box's own offset)


@pytest.fixture(scope="module")
def store(prefect_harness: None, sim_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Store:
    return make_flow_store(tmp_path_factory.mktemp("follow"), sim_root)


@pytest.mark.slow
def test_auto_label_follows_page_made_first_boxes_to_the_sequence_end(store: Store) -> None:
    conn = connect(store)
    truth = {t.track_id: t for t in read_tracks(conn, LABELLED, "0000", source="ground_truth")}
    sweep = read_frame(store, LABELLED, "0000", 0).points[:, :3]
    started = []
    for car in CARS:
        click = truth[car].boxes[0, :2]  # a click on the car's middle
        fitted = fit_cluster_box(sweep, (float(click[0]), float(click[1]))).box
        saved = write_new_track(store, conn, LABELLED, "0000", "Car", np.array([0]), fitted[None], reviewer="page")
        started.append((saved.track.track_id, car))
    assert [new for new, _ in started] == [1, 2]

    result = auto_label(sequence_id=f"{LABELLED}:0000", init_run_id=NEW_TRACK_RUN_ID, to_end=True,
                        labeller="registration", run_id="follow-page", store_root=str(store.root))  # fmt: skip
    assert result.sequences == ("0000",)
    followed = {t.track_id: t for t in read_tracks(connect(store), LABELLED, "0000", run_id="follow-page")}
    assert sorted(followed) == [1, 2]
    for new, car in started:
        label, gt = followed[new], truth[car]
        assert (label.source, label.category) == ("auto", "Car")
        np.testing.assert_array_equal(label.frames, np.arange(12))
        errors = np.hypot(*(label.boxes[gt.frames, :2] - gt.boxes[:, :2]).T)
        print(f"car {car}: centre error per frame (m)", np.round(errors, 3))
        assert errors.max() < CENTRE_TOLERANCE_M, errors
        assert np.abs(errors - errors[0]).max() < DRIFT_TOLERANCE_M, errors
        # The sensor drives past: in its frame the car moves over 4 m, so a box left at frame 0's place fails.
        assert np.ptp(gt.boxes[:, 0]) > 4.0
