"""autolabel.refine.sequence_labeller: the three labellers, keyframes and ``to_end`` on a still object."""

from __future__ import annotations

import numpy as np
import pytest

from autolabel.baselines import ZeroMotionTracker
from autolabel.data.types import Frame, Sequence, Track
from autolabel.errors import InputError
from autolabel.refine.sequence_labeller import label_sequence
from autolabel.tracking import TrackingConfig


def still_sequence(n: int = 10) -> Sequence:
    """n sweeps of one static 2 m cube of points at x = 10 m (every tracker should keep it put)."""
    rng = np.random.default_rng(0)
    cube = (rng.uniform(-1, 1, (200, 3)) + [10.0, 0.0, 0.0]).astype(np.float32)
    return Sequence("still", [Frame(i, cube, 0.1 * i) for i in range(n)])


def truth_track(frames: list[int], track_id: int = 1) -> Track:
    boxes = np.tile([10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0], (len(frames), 1))
    boxes[:, 0] += 0.01 * np.arange(len(frames))  # distinct boxes, to see which ones are kept
    return Track(track_id, "Car", np.array(frames, dtype=np.int64), boxes)


def test_labelling_without_keyframes_follows_the_first_box_over_the_span_or_to_the_end() -> None:
    sequence, init = still_sequence(), [truth_track([2, 3, 4, 5])]
    config = TrackingConfig()
    (span,) = label_sequence(sequence, init, ZeroMotionTracker(), config, labeller="online")
    (to_end,) = label_sequence(sequence, init, ZeroMotionTracker(), config, to_end=True, labeller="online")
    np.testing.assert_array_equal(span.frames, [2, 3, 4, 5])
    np.testing.assert_array_equal(to_end.frames, np.arange(2, 10))
    np.testing.assert_allclose(span.boxes, np.tile(init[0].boxes[0], (4, 1)))  # zero motion: stays put


def test_the_model_free_labellers_need_no_tracker_and_keep_a_still_object_put() -> None:
    sequence, init = still_sequence(), [truth_track([2, 3, 4, 5])]
    (offline,) = label_sequence(sequence, init, None, TrackingConfig(), to_end=True, labeller="registration")
    np.testing.assert_array_equal(offline.frames, np.arange(2, 10))
    # The cube never moves: registration keeps every box within a centimetre of the first one.
    assert np.abs(offline.boxes[:, :3] - init[0].boxes[0, :3]).max() < 0.01
    assert offline.scores[0] == 1.0 and np.all(offline.scores[1:] > 0.5)
    (filled,) = label_sequence(sequence, init, None, TrackingConfig(), keyframes=2, to_end=True)
    np.testing.assert_array_equal(filled.frames, np.arange(2, 10))
    np.testing.assert_array_equal(filled.boxes[[0, 2, 3]], init[0].boxes[[0, 2, 3]])  # the keyframes
    with pytest.raises(InputError, match="online labeller needs a tracker"):
        label_sequence(sequence, init, None, TrackingConfig(), labeller="online")


def test_keyframes_every_k_th_and_the_last_are_kept_and_the_gaps_filled() -> None:
    sequence, truth = still_sequence(), truth_track([1, 2, 3, 4, 5, 6, 7])
    (label,) = label_sequence(sequence, [truth], ZeroMotionTracker(), TrackingConfig(), keyframes=3)
    np.testing.assert_array_equal(label.frames, np.arange(1, 8))
    kept = [0, 3, 6]  # positions 0, 3 and the last (6) of the labelled frames
    np.testing.assert_array_equal(label.boxes[kept], truth.boxes[kept])
    np.testing.assert_array_equal(label.extras["keyframe"], np.isin(np.arange(7), kept))
    assert np.all(label.scores[kept] == 1.0)
    # Between two keyframes each box lies between them (a blend of the forward and backward runs).
    assert truth.boxes[0, 0] <= label.boxes[1, 0] <= truth.boxes[3, 0]
    (tail,) = label_sequence(
        sequence, [truth], ZeroMotionTracker(), TrackingConfig(), keyframes=3, to_end=True, labeller="online"
    )
    np.testing.assert_array_equal(tail.frames, np.arange(1, 10))
    np.testing.assert_array_equal(tail.boxes[:7], label.boxes)
    np.testing.assert_allclose(tail.boxes[7:], np.tile(truth.boxes[6], (2, 1)))
    assert not tail.extras["keyframe"][7:].any()


def test_a_keyframes_only_file_with_k_1_keeps_every_box() -> None:
    sequence, keyframes = still_sequence(), truth_track([0, 4, 8])
    (label,) = label_sequence(sequence, [keyframes], ZeroMotionTracker(), TrackingConfig(), keyframes=1)
    np.testing.assert_array_equal(label.frames, np.arange(0, 9))
    np.testing.assert_array_equal(label.boxes[[0, 4, 8]], keyframes.boxes)
