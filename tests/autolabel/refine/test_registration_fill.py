"""Keyframe gap-filling by registration of the keyframes' points from the interpolated pose."""

from __future__ import annotations

import numpy as np
import pytest

from autolabel.data.types import Frame, Sequence, Track
from autolabel.geometry import box_to_world, wrap_angle
from autolabel.refine.keyframes import interpolate_between_keyframes, keyframe_track
from autolabel.refine.registration_fill import fill_by_registration, interpolation_error_scale
from tests.autolabel.refine.scenes import car_sequence, truth_track, turning_boxes


def sampled_sequence(boxes: np.ndarray, points: int = 2000, seed: int = 0) -> Sequence:
    """Each frame: ``points`` new random points on the box's sides and top (a sweep samples a car anew)."""
    rng = np.random.default_rng(seed)
    frames = []
    for index, box in enumerate(boxes):
        local = rng.uniform(-0.5, 0.5, (points, 3))
        face = rng.integers(0, 5, points)  # +-x, +-y sides, top
        axis, sign = np.array([0, 0, 1, 1, 2])[face], np.array([1, -1, 1, -1, 1])[face]
        local[np.arange(points), axis] = 0.5 * sign
        local *= box[[4, 3, 5]]
        xyz = box_to_world(local, box)
        frames.append(Frame(index, np.column_stack([xyz, np.ones(points)]).astype(np.float32), 0.1 * index))
    return Sequence("sampled", frames)


def straight_boxes(n: int, speed: float = 1.2) -> np.ndarray:
    boxes = np.tile([8.0, -3.0, -0.9, 1.8, 4.2, 1.5, 0.4], (n, 1))
    boxes[:, 0] += speed * np.cos(0.4) * np.arange(n)
    boxes[:, 1] += speed * np.sin(0.4) * np.arange(n)
    return boxes


def test_interpolation_error_scale_is_zero_at_constant_velocity_and_grows_on_a_turn() -> None:
    straight = straight_boxes(31)
    frames = np.array([0, 10, 20, 30])
    assert interpolation_error_scale(frames, straight[frames], 1) == pytest.approx(0.0, abs=1e-9)
    turn = turning_boxes(31)
    # On a 15 m circle at 1 m/frame the heading turns 2/3 rad per 10 frames: a velocity change of ~0.65 m/frame.
    assert interpolation_error_scale(frames, turn[frames], 1) == pytest.approx(10 * 2 * np.sin(1 / 3), rel=0.05)


def test_registration_fill_beats_interpolation_on_a_turn_and_holds_the_keyframes() -> None:
    truth = turning_boxes(41)
    keys = keyframe_track(truth_track(truth), 10)
    filled = fill_by_registration(sampled_sequence(truth), keys)
    np.testing.assert_array_equal(filled.frames, np.arange(41))
    keyframe = np.isin(filled.frames, keys.frames)
    np.testing.assert_array_equal(filled.extras["keyframe"], keyframe)
    np.testing.assert_array_equal(filled.boxes[keyframe], keys.boxes)
    assert filled.source == "auto" and np.all(filled.scores[keyframe] == 1.0)
    assert np.all((filled.scores > 0) & (filled.scores <= 1))

    between = ~keyframe
    linear = interpolate_between_keyframes(keys.frames, keys.boxes, filled.frames)
    linear_error = np.linalg.norm(linear[between, :2] - truth[between, :2], axis=1)
    fill_error = np.linalg.norm(filled.boxes[between, :2] - truth[between, :2], axis=1)
    assert linear_error.mean() > 0.3  # the chords of a 15 m circle miss by up to ~0.8 m
    assert fill_error.mean() < 0.5 * linear_error.mean()
    assert np.abs(wrap_angle(filled.boxes[between, 6] - truth[between, 6])).mean() < 0.05


def test_registration_fill_keeps_the_interpolation_at_constant_velocity() -> None:
    truth = straight_boxes(21)
    keys = keyframe_track(truth_track(truth), 5)
    filled = fill_by_registration(sampled_sequence(truth), keys)
    np.testing.assert_allclose(filled.boxes, truth, atol=1e-3)


def test_registration_fill_without_points_falls_back_to_interpolation() -> None:
    truth = turning_boxes(21)
    sequence = car_sequence(truth)
    empty = car_sequence(truth + [100.0, 0, 0, 0, 0, 0, 0])  # the points are elsewhere
    keys = keyframe_track(truth_track(truth), 10)
    filled = fill_by_registration(empty, keys)
    np.testing.assert_allclose(filled.boxes, interpolate_between_keyframes(keys.frames, keys.boxes, filled.frames))
    assert np.all(filled.scores[~filled.extras["keyframe"]] < 1.0)
    assert fill_by_registration(sequence, truth_track(truth[:1])).boxes.shape == (1, 7)
    with pytest.raises(ValueError):
        fill_by_registration(sequence, Track(0, "Car", np.zeros(0, np.int64), np.zeros((0, 7))))
