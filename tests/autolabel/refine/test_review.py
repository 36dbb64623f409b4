"""The review queue: worst frames first, by confidence then by motion jump."""

from __future__ import annotations

import numpy as np
import pytest

from autolabel.data.types import Track
from autolabel.refine.review import ReviewConfig, ReviewItem, motion_jumps, rank_frames_for_review


def line(n: int, frames: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    frames = np.arange(n) if frames is None else np.asarray(frames)
    boxes = np.zeros((len(frames), 7))
    boxes[:, 0] = 1.0 * frames
    boxes[:, 3:6] = (1.8, 4.2, 1.5)
    return frames, boxes


def test_motion_jumps_measure_the_distance_to_the_neighbours_path() -> None:
    frames, boxes = line(6, [0, 1, 2, 4, 5, 6])  # a gap between 2 and 4: interpolation uses frames
    np.testing.assert_allclose(motion_jumps(frames, boxes), 0.0, atol=1e-12)
    boxes[3, 1] += 0.8  # the box at frame 4 jumps sideways
    jumps = motion_jumps(frames, boxes)
    assert jumps[3] == pytest.approx(0.8)
    # Its neighbours see it as half (frame 2: between 1 and 4 -> 1/3; frame 5: between 4 and 6 -> 1/2).
    assert jumps[2] == pytest.approx(0.8 / 3) and jumps[4] == pytest.approx(0.4)
    assert jumps[5] == pytest.approx(0.4)  # the end box: half its miss of the extrapolation of 4 and 5
    assert jumps[0] == 0.0
    np.testing.assert_array_equal(motion_jumps(*line(2)), [0.0, 0.0])


def test_ranking_is_by_confidence_then_jump() -> None:
    frames, boxes = line(5)
    boxes[2, 1] += 1.0  # frame 2 jumps
    scores = np.array([1.0, 0.3, 0.3, 0.9, 0.1])
    a = Track(1, "Car", frames, boxes, scores=scores, source="auto")
    b = Track(2, "Car", *line(3), scores=np.array([0.3, 0.95, 0.99]), source="pseudo")
    items = rank_frames_for_review([a, b])
    order = [(item.track_id, item.frame) for item in items]
    # 0.1 first; of the three 0.3s, track 1 frame 2 jumps most (1 m), then its frame 1 (0.5 m), then track 2.
    assert order[:4] == [(1, 4), (1, 2), (1, 1), (2, 0)]
    assert len(items) == 8
    confidences = [item.confidence for item in items]
    assert confidences == sorted(confidences)
    assert items[1].reason == "low confidence, motion jump" and items[1].jump == pytest.approx(1.0)
    assert items[0].reason == "low confidence"
    assert items[-2] == ReviewItem(2, 2, 0.99, "lowest ranked", 0.0)
    assert items[-1] == ReviewItem(1, 0, 1.0, "lowest ranked", 0.5)
    assert [(i.track_id, i.frame) for i in rank_frames_for_review([a, b], limit=2)] == order[:2]
    assert rank_frames_for_review([a, b], limit=0) == []


def test_reviewed_tracks_and_keyframes_are_not_queued() -> None:
    frames, boxes = line(4)
    labelled = Track(1, "Car", frames, boxes, scores=np.zeros(4), source="ground_truth")
    reviewed = Track(2, "Car", frames, boxes, scores=np.zeros(4), source="human_reviewed")
    keyframe = np.array([True, False, False, True])
    filled = Track(
        3,
        "Car",
        frames,
        boxes,
        scores=np.array([1.0, 0.4, 0.6, 1.0]),
        source="auto",
        extras={"keyframe": keyframe},
    )
    unscored = Track(4, "Car", frames, boxes, source="auto")
    items = rank_frames_for_review([labelled, reviewed, filled, unscored])
    assert [(i.track_id, i.frame) for i in items[:2]] == [(3, 1), (3, 2)]
    assert {i.track_id for i in items} == {3, 4}
    assert all(i.confidence == 1.0 for i in items if i.track_id == 4)
    everything = rank_frames_for_review([labelled], config=ReviewConfig(skip_sources=()))
    assert len(everything) == 4
    with pytest.raises(ValueError):
        rank_frames_for_review([filled], limit=-1)
    assert rank_frames_for_review([]) == []
