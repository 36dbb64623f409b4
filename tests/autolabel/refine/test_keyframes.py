"""Keyframe gap-filling against linear interpolation, and the pieces it is built from."""

from __future__ import annotations

import numpy as np
import pytest

from autolabel.data.types import Frame, Sequence, Track
from autolabel.geometry import wrap_angle
from autolabel.refine.keyframes import (
    ReversedFrames,
    fill_gaps,
    fill_gaps_many,
    fuse_forward_backward,
    interpolate_between_keyframes,
    keyframe_track,
    reversed_sequence,
    select_keyframes,
    unreverse_track,
)
from autolabel.tracking import TrackingConfig
from tests.autolabel.refine.scenes import PoseFitTracker, car_sequence, truth_track, turning_boxes


def straight_track(n: int, frames: np.ndarray | None = None) -> Track:
    frames = np.arange(n) if frames is None else frames
    boxes = np.zeros((len(frames), 7))
    boxes[:, 0] = 3.0 + 0.9 * frames
    boxes[:, 1] = -2.0 + 0.2 * frames
    boxes[:, 2] = -0.9
    boxes[:, 3:6] = (1.8, 4.2, 1.5)
    boxes[:, 6] = wrap_angle(2.9 + 0.05 * frames)  # turns at a constant rate, through +-pi
    return Track(7, "Car", frames.astype(np.int64), boxes, scores=np.linspace(1, 0.5, len(frames)))


def test_select_keyframes_every_k_and_the_last() -> None:
    np.testing.assert_array_equal(select_keyframes(straight_track(25), 10), [0, 10, 20, 24])
    np.testing.assert_array_equal(select_keyframes(straight_track(21), 10), [0, 10, 20])
    np.testing.assert_array_equal(select_keyframes(straight_track(4), 1), [0, 1, 2, 3])
    np.testing.assert_array_equal(select_keyframes(straight_track(1), 10), [0])
    # Positions, not frame numbers: a track with a gap keeps counting its labelled boxes.
    gappy = straight_track(0, np.array([0, 1, 2, 10, 11, 12, 13]))
    np.testing.assert_array_equal(keyframe_track(gappy, 3).frames, [0, 10, 13])
    with pytest.raises(ValueError):
        select_keyframes(straight_track(5), 0)


def test_interpolation_is_exact_on_a_constant_velocity_track() -> None:
    track = straight_track(31)
    keys = keyframe_track(track, 10)
    boxes = interpolate_between_keyframes(keys.frames, keys.boxes, track.frames)
    np.testing.assert_allclose(boxes[:, :6], track.boxes[:, :6], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(boxes[:, 6] - track.boxes[:, 6]), 0.0, atol=1e-9)


def test_interpolation_takes_the_short_way_round() -> None:
    key_boxes = np.zeros((2, 7))
    key_boxes[:, 6] = np.deg2rad([170.0, -170.0])
    yaw = interpolate_between_keyframes(np.array([0, 2]), key_boxes, np.array([0, 1, 2, 3, -1]))[:, 6]
    np.testing.assert_allclose(
        np.rad2deg(wrap_angle(yaw - np.pi)), [-10.0, 0.0, 10.0, 10.0, -10.0], atol=1e-9
    )
    assert np.all((yaw >= -np.pi) & (yaw < np.pi))


def test_fusion_holds_keyframes_and_prefers_the_confident_side() -> None:
    forward = np.zeros((3, 7))
    backward = np.zeros((3, 7))
    backward[:, 0] = 1.0
    distance_f, distance_b = np.array([0.0, 1.0, 2.0]), np.array([2.0, 1.0, 0.0])
    fixed = np.array([True, False, False])
    equal, _ = fuse_forward_backward(forward, np.ones(3), backward, np.ones(3), distance_f, distance_b, fixed)
    np.testing.assert_allclose(equal[:, 0], [0.0, 0.5, 1.0], atol=1e-12)  # linear at equal confidence
    boxes, confidence = fuse_forward_backward(
        forward, np.full(3, 0.9), backward, np.full(3, 0.1), distance_f, distance_b, fixed
    )
    assert boxes[0, 0] == 0.0 and confidence[0] == 1.0  # held fixed
    assert boxes[1, 0] == pytest.approx((0.1 + 1e-3) / (1.0 + 2e-3))  # pulled towards the forward run
    assert confidence[1] == pytest.approx((0.9 * 0.901 + 0.1 * 0.101) / 1.002)
    zero, _ = fuse_forward_backward(forward, np.zeros(3), backward, np.zeros(3), distance_f, distance_b)
    np.testing.assert_allclose(zero[:, 0], [0.0, 0.5, 1.0], atol=1e-12)


def test_fusion_averages_yaw_on_the_circle() -> None:
    forward, backward = np.zeros((1, 7)), np.zeros((1, 7))
    forward[0, 6], backward[0, 6] = np.deg2rad(179.0), np.deg2rad(-179.0)
    boxes, _ = fuse_forward_backward(forward, [1.0], backward, [1.0], [1.0], [1.0])
    assert abs(wrap_angle(boxes[0, 6] - np.pi)) < 1e-9


def test_reversed_frames_and_unreversing() -> None:
    frames = [Frame(i, np.full((i + 1, 3), i, np.float32), 0.1 * i) for i in range(4)]
    reversed_frames = ReversedFrames(frames)
    assert len(reversed_frames) == 4
    assert reversed_frames[0].index == 0 and len(reversed_frames[0].points) == 4
    assert reversed_frames[1].timestamp == pytest.approx(-0.2)
    with pytest.raises(IndexError):
        reversed_frames[4]
    sequence = reversed_sequence(Sequence("s", frames))
    assert [len(frame.points) for frame in sequence] == [4, 3, 2, 1]
    backward = straight_track(3)
    back = unreverse_track(Track(1, "Car", np.array([1, 2, 3]), backward.boxes, backward.scores), 4)
    np.testing.assert_array_equal(back.frames, [0, 1, 2])
    np.testing.assert_array_equal(back.boxes, backward.boxes[::-1])


def test_fill_gaps_beats_linear_interpolation_on_a_turn() -> None:
    truth = turning_boxes(32)
    sequence = car_sequence(truth)
    keys = keyframe_track(truth_track(truth), 10)  # frames 0, 10, 20, 30, 31
    filled = fill_gaps(sequence, keys, PoseFitTracker(), TrackingConfig())
    np.testing.assert_array_equal(filled.frames, np.arange(32))
    keyframe = np.isin(filled.frames, keys.frames)
    np.testing.assert_array_equal(filled.extras["keyframe"], keyframe)
    np.testing.assert_array_equal(filled.boxes[keyframe], keys.boxes)  # held exactly
    np.testing.assert_array_equal(filled.scores[keyframe], 1.0)
    assert filled.source == "auto"

    between = ~keyframe
    interpolated = interpolate_between_keyframes(keys.frames, keys.boxes, filled.frames)
    fill_error = np.linalg.norm(filled.boxes[between, :2] - truth[between, :2], axis=1)
    interpolation_error = np.linalg.norm(interpolated[between, :2] - truth[between, :2], axis=1)
    assert fill_error.max() < 1e-6
    assert interpolation_error.max() > 0.5  # the chord of a 10 m arc on a 15 m circle misses by ~0.8 m
    assert np.all(np.abs(wrap_angle(filled.boxes[:, 6] - truth[:, 6])) < 1e-6)


def test_fill_gaps_with_a_single_keyframe_or_adjacent_keyframes() -> None:
    truth = turning_boxes(3)
    sequence = car_sequence(truth)
    single = fill_gaps(sequence, truth_track(truth[:1]), PoseFitTracker())
    np.testing.assert_array_equal(single.boxes, truth[:1])
    adjacent = fill_gaps(sequence, truth_track(truth), PoseFitTracker())
    np.testing.assert_array_equal(adjacent.boxes, truth)
    with pytest.raises(ValueError):
        fill_gaps(sequence, truth_track(truth[:0]), PoseFitTracker())


def test_fill_gaps_many_fills_every_track_as_fill_gaps_does_one() -> None:
    truth = turning_boxes(32)
    sequence = car_sequence(truth)
    tracks = [keyframe_track(truth_track(truth, 0), 10), keyframe_track(truth_track(truth[5:27], 1), 5)]
    tracks[1] = Track(1, "Car", tracks[1].frames + 5, tracks[1].boxes, tracks[1].scores)
    together = fill_gaps_many(sequence, tracks, PoseFitTracker(), TrackingConfig())
    assert [t.track_id for t in together] == [0, 1]
    np.testing.assert_array_equal(together[1].frames, np.arange(5, 27))
    for keys, filled in zip(tracks, together, strict=True):
        alone = fill_gaps(sequence, keys, PoseFitTracker(), TrackingConfig())
        np.testing.assert_array_equal(filled.frames, alone.frames)
        np.testing.assert_allclose(filled.boxes, alone.boxes, atol=1e-9)
        np.testing.assert_allclose(filled.scores, alone.scores, atol=1e-9)
    assert fill_gaps_many(sequence, [], PoseFitTracker()) == []
