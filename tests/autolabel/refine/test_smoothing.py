"""Temporal smoothing and forward/backward refinement of finished tracks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.data.types import Track
from autolabel.errors import ConfigError
from autolabel.geometry import wrap_angle
from autolabel.refine.smoothing import (
    SmoothingConfig,
    refine_track,
    smooth_boxes,
    smooth_track,
    track_backward,
)
from tests.autolabel.refine.scenes import PoseFitTracker, car_sequence, truth_track, turning_boxes


def line_boxes(frames: np.ndarray, velocity=(0.9, 0.2, 0.0), yaw_rate: float = 0.04) -> np.ndarray:
    """(T, 7) a constant-velocity box (centre and yaw linear in the frame number), through yaw = pi."""
    frames = np.asarray(frames, dtype=np.float64)
    boxes = np.zeros((len(frames), 7))
    boxes[:, :3] = np.array([3.0, -2.0, -0.9]) + np.outer(frames, velocity)
    boxes[:, 3:6] = (1.8, 4.2, 1.5)
    boxes[:, 6] = wrap_angle(2.9 + yaw_rate * frames)
    return boxes


def yaw_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(wrap_angle(a[:, 6] - b[:, 6]))


@settings(max_examples=30, deadline=None)
@given(
    half_window=st.integers(1, 5),
    order=st.integers(1, 3),
    seed=st.integers(0, 1000),
)
def test_constant_velocity_is_kept_exactly(half_window: int, order: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    frames = np.sort(rng.choice(60, size=25, replace=False))  # gaps of unequal length
    boxes = line_boxes(frames)
    confidence = rng.uniform(0, 1, len(frames))
    smoothed = smooth_boxes(frames, boxes, confidence, SmoothingConfig(half_window=half_window, order=order))
    np.testing.assert_allclose(smoothed[:, :6], boxes[:, :6], atol=1e-8)
    assert yaw_error(smoothed, boxes).max() < 1e-9


def test_smoothing_reduces_jitter_on_a_straight_line() -> None:
    frames = np.arange(80)
    truth = line_boxes(frames, yaw_rate=0.0)
    rng = np.random.default_rng(0)
    noisy = truth.copy()
    noisy[:, :3] += rng.normal(0, 0.15, (80, 3))
    noisy[:, 6] = wrap_angle(noisy[:, 6] + rng.normal(0, 0.05, 80))
    smoothed = smooth_boxes(frames, noisy, None, SmoothingConfig(half_window=4, order=2))
    before = np.sqrt(np.mean(np.sum((noisy[:, :3] - truth[:, :3]) ** 2, axis=1)))
    after = np.sqrt(np.mean(np.sum((smoothed[:, :3] - truth[:, :3]) ** 2, axis=1)))
    assert after < 0.7 * before
    assert np.sqrt(np.mean(yaw_error(smoothed, truth) ** 2)) < 0.7 * np.sqrt(
        np.mean(yaw_error(noisy, truth) ** 2)
    )


def test_confidence_weighting_and_fixed_frames() -> None:
    frames = np.arange(21)
    truth = line_boxes(frames)
    outlier = truth.copy()
    outlier[10, 1] += 2.0
    trusted, doubted = np.ones(21), np.ones(21)
    doubted[10] = 0.0
    config = SmoothingConfig(half_window=3, order=2)
    kept = smooth_boxes(frames, outlier, trusted, config)
    pulled = smooth_boxes(frames, outlier, doubted, config)
    assert abs(pulled[10, 1] - truth[10, 1]) < 0.25 * abs(kept[10, 1] - truth[10, 1])
    fixed = np.zeros(21, bool)
    fixed[[0, 10]] = True
    held = smooth_boxes(frames, outlier, doubted, config, fixed)
    np.testing.assert_array_equal(held[fixed], outlier[fixed])


def test_degenerate_inputs() -> None:
    boxes = line_boxes(np.arange(2))
    np.testing.assert_array_equal(smooth_boxes(np.arange(2), boxes, None, SmoothingConfig(order=2)), boxes)
    np.testing.assert_array_equal(
        smooth_boxes(np.arange(2), boxes, None, SmoothingConfig(half_window=0)), boxes
    )
    assert smooth_boxes(np.zeros(0), np.zeros((0, 7))).shape == (0, 7)
    with pytest.raises(ValueError):
        smooth_boxes(np.arange(3), boxes)
    with pytest.raises(ConfigError):
        SmoothingConfig(confidence_floor=0.0)


def test_smooth_track_keeps_everything_but_the_boxes() -> None:
    frames = np.arange(15)
    track = Track(3, "Van", frames, line_boxes(frames) + 0.01 * np.sin(frames)[:, None], scores=np.ones(15))
    smoothed = smooth_track(track)
    assert (smoothed.track_id, smoothed.category, smoothed.source) == (3, "Van", "ground_truth")
    assert not np.array_equal(smoothed.boxes, track.boxes)


def test_track_backward_recovers_the_path() -> None:
    truth = turning_boxes(12)
    backward = track_backward(
        car_sequence(truth), replace(truth_track(truth), scores=np.full(12, 0.5)), PoseFitTracker()
    )
    np.testing.assert_array_equal(backward.frames, np.arange(12))
    np.testing.assert_allclose(backward.boxes[:, :3], truth[:, :3], atol=1e-6)
    assert backward.scores[-1] == pytest.approx(0.5)  # the start box's confidence carries over


def test_refine_track_corrects_a_drifting_forward_run() -> None:
    truth = turning_boxes(25)
    drifted = truth.copy()
    drift = np.linspace(0.0, 1.0, 25)  # the forward tracker drifts away, losing confidence
    drifted[:, 0] += drift
    drifted[-1] = truth[-1]  # ... and found the target again at the end
    scores = np.clip(1.0 - drift, 0.05, 1.0)
    scores[-1] = 1.0
    forward = Track(0, "Car", np.arange(25), drifted, scores=scores, source="auto")
    refined = refine_track(
        car_sequence(truth), forward, PoseFitTracker(), smoothing=SmoothingConfig(half_window=2)
    )
    np.testing.assert_array_equal(refined.boxes[0], truth[0])  # the given first box is held
    before = np.linalg.norm(drifted[:, :2] - truth[:, :2], axis=1)
    after = np.linalg.norm(refined.boxes[:, :2] - truth[:, :2], axis=1)
    assert after.mean() < 0.3 * before.mean()
    assert refined.scores.shape == (25,) and np.all((refined.scores >= 0) & (refined.scores <= 1))
