"""The offline labeller: forward and backward registration passes, fused, smoothed and scored."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from autolabel.baselines import IcpTracker
from autolabel.data.types import Frame, LabelledSequence, Sequence, Track
from autolabel.errors import ConfigError
from autolabel.iou import iou_3d
from autolabel.refine.offline_labeller import OfflineLabellerConfig, label_offline
from autolabel.refine.offline_pass import PassConfig
from autolabel.tracking import TrackingConfig, TrackRequest, track
from autolabel.train.engine import score_predictions
from tests.autolabel.refine.scenes import street_sequence, turn_then_brake


def requests_for(sequence: Sequence, boxes: np.ndarray, track_id: int = 0) -> list[TrackRequest]:
    return [TrackRequest(sequence, track_id, "Car", 0, boxes[0], len(boxes) - 1)]


def test_the_offline_labeller_beats_icp_on_a_turning_and_braking_car() -> None:
    """80 points a sweep on a car that turns at 1.2 m/frame, then brakes, beside a parked car.

    Measured: offline 83.5 / 90.6 (Success / Precision), median centre error 0.22 m; the ICP
    baseline 12.1 / 8.6: registering one sweep's few points onto the next loses the car within
    a few frames, where the accumulated template and the constant-velocity prior keep it.
    """
    boxes = turn_then_brake()
    sequence = street_sequence(boxes, object_points=80)
    truth = [LabelledSequence(sequence, (Track(0, "Car", np.arange(len(boxes)), boxes),))]
    requests = requests_for(sequence, boxes)
    icp = score_predictions(truth, requests, track(requests, IcpTracker(), TrackingConfig(ensemble_frames=2)))
    (labelled,) = label_offline(requests)
    offline = score_predictions(truth, requests, [labelled])
    assert offline.mean.success > 75 and offline.mean.precision > 80
    assert offline.mean.success > icp.mean.success + 40
    assert np.median(offline.tracks[0].center_errors) < 0.3
    np.testing.assert_array_equal(labelled.boxes[0], boxes[0])  # the given box is kept exactly
    np.testing.assert_allclose(labelled.boxes[:, 3:6], np.tile(boxes[0, 3:6], (len(boxes), 1)))
    assert labelled.source == "auto" and labelled.scores[0] == 1.0


def test_confidence_is_low_where_the_car_is_hidden_and_ranks_the_errors() -> None:
    boxes = turn_then_brake()
    visible = street_sequence(boxes, object_points=200)
    hidden = range(18, 22)  # the car drops out of four sweeps (an occlusion)
    frames = [
        Frame(f.index, f.points[:6000].copy() if f.index in hidden else f.points, f.timestamp)
        for f in visible.frames
    ]
    sequence = Sequence("occluded", frames)
    (labelled,) = label_offline(requests_for(sequence, boxes))
    hidden_confidence = labelled.scores[list(hidden)]
    assert hidden_confidence.max() < 0.2 < np.median(labelled.scores)
    # The review queue (lowest confidence first) meets the worst boxes first: measured, the two
    # lowest IoUs (0.71, 0.73, in the gap, where constant velocity and the backward pass guess)
    # hold confidence 0, the boxes the car's points confirm 0.5-0.8.
    ious = iou_3d(boxes, labelled.boxes)
    worst = np.argsort(ious)[:2]
    queue = np.argsort(labelled.scores, kind="stable")[: len(labelled.scores) // 4]
    assert set(worst.tolist()) <= set(queue.tolist())


def test_every_request_gets_its_own_track_in_order_across_sequences() -> None:
    boxes = turn_then_brake(n_turn=8, n_brake=4)
    first, second = street_sequence(boxes, 150, seed=1), street_sequence(boxes[::-1].copy(), 150, seed=2)
    requests = [
        TrackRequest(first, 7, "Car", 2, boxes[2], 9),
        TrackRequest(second, 3, "Van", 0, boxes[::-1][0], len(boxes) - 1),
        TrackRequest(first, 8, "Car", 0, boxes[0], 5),
    ]
    tracks = label_offline(requests)
    assert [(t.track_id, t.category) for t in tracks] == [(7, "Car"), (3, "Van"), (8, "Car")]
    assert [(int(t.frames[0]), int(t.frames[-1])) for t in tracks] == [(2, 9), (0, 11), (0, 5)]
    np.testing.assert_array_equal(tracks[1].boxes[0], boxes[::-1][0])


def test_the_backward_pass_sets_the_confidence_and_optionally_the_boxes() -> None:
    boxes = turn_then_brake(n_turn=10, n_brake=6)
    sequence = street_sequence(boxes, object_points=200)
    requests = requests_for(sequence, boxes)
    (default,) = label_offline(requests)
    (forward_only,) = label_offline(requests, config=replace(OfflineLabellerConfig(), backward=False))
    (blended,) = label_offline(requests, config=replace(OfflineLabellerConfig(), fuse_backward=True))
    # By default the boxes are the forward pass's: only the smoothing's weights (the confidences) differ.
    assert np.abs(default.boxes[:, :3] - forward_only.boxes[:, :3]).max() < 0.05
    assert not np.allclose(blended.boxes[1:-1], default.boxes[1:-1])
    # Forward only: no agreement to check, so every estimated box gets at most half confidence;
    # with the backward pass agreeing on a clean track, most get more.
    assert forward_only.scores[1:].max() <= 0.5 < np.median(default.scores[1:])


def test_configs_refuse_unknown_priors_and_bad_ranges() -> None:
    with pytest.raises(ConfigError, match="priors"):
        PassConfig(priors=("velocity", "teleport"))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="backward_start_confidence"):
        OfflineLabellerConfig(backward_start_confidence=1.5)
