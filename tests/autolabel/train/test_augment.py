"""Motion augmentation, temporal flip and reference-box perturbation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel import geometry
from autolabel.config import config_from_dict
from autolabel.errors import ConfigError
from autolabel.train.augment import AugmentConfig, augment_pair, move_target, perturb_box
from tests.autolabel.train.synthetic import moving_box, surface_points

BOX = moving_box(0, 8.0, 0.0, -3.0, yaw=0.6)


def _scene(seed: int) -> np.ndarray:
    """(N, 4) float32: the target's surface plus background well away from it."""
    rng = np.random.default_rng(seed)
    target = surface_points(BOX, 200, rng)
    background = rng.uniform([20, 5, -1.7], [40, 15, 0], size=(300, 3))
    xyz = np.vstack([target, background])
    return np.hstack([xyz, rng.uniform(size=(len(xyz), 1))]).astype(np.float32)


@settings(max_examples=40, deadline=None)
@given(
    flip=st.booleans(),
    rotation=st.floats(-0.2, 0.2),
    translation=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.1, 0.1)),
)
def test_moved_points_stay_inside_the_moved_box(flip: bool, rotation: float, translation: tuple) -> None:
    points = _scene(0)
    inside_before = geometry.points_in_box(points[:, :3], BOX)
    moved, new_box = move_target(points, BOX, flip, rotation, np.array(translation))
    assert moved.dtype == np.float32 and moved.shape == points.shape
    assert np.all(geometry.points_in_box(moved[inside_before, :3], new_box, margin=1e-4))
    np.testing.assert_array_equal(moved[200:], points[200:])  # the background does not move
    np.testing.assert_array_equal(moved[:, 3], points[:, 3])  # extra channels ride along
    np.testing.assert_array_equal(new_box[3:6], BOX[3:6])
    rtm = geometry.rtm_between(BOX, new_box)
    np.testing.assert_allclose(rtm, [*translation, rotation], atol=1e-9)
    # In the moved box the points sit where they were in the old one, mirrored when flipped.
    before = geometry.world_to_box(points[inside_before, :3].astype(np.float64), BOX)
    after = geometry.world_to_box(moved[inside_before, :3].astype(np.float64), new_box)
    np.testing.assert_allclose(after, before * ([1, -1, 1] if flip else 1), atol=2e-5)


def test_perturbed_reference_box_stays_within_its_limits() -> None:
    config = AugmentConfig()
    rng = np.random.default_rng(0)
    offsets = np.array([geometry.rtm_between(BOX, perturb_box(BOX, rng, config)) for _ in range(500)])
    assert np.all(np.abs(offsets[:, :2]) <= 0.3) and np.all(offsets[:, 2] == 0)
    assert np.all(np.abs(offsets[:, 3]) <= np.deg2rad(5) + 1e-12)
    assert np.abs(offsets[:, :2]).max() > 0.28 and np.abs(offsets[:, 3]).max() > np.deg2rad(4.5)
    np.testing.assert_array_equal(perturb_box(BOX, rng, config)[3:6], BOX[3:6])


def test_without_motion_or_flip_only_the_reference_moves() -> None:
    config = AugmentConfig(motion_probability=0.0, temporal_flip_probability=0.0)
    prev, cur = _scene(1), _scene(2)
    gt_cur = BOX + np.array([1.0, 0, 0, 0, 0, 0, 0])
    pair = augment_pair(prev, cur, BOX, gt_cur, np.random.default_rng(3), config)
    assert pair.prev_points is prev and pair.cur_points is cur
    np.testing.assert_array_equal(pair.gt_prev, BOX)
    np.testing.assert_array_equal(pair.gt_cur, gt_cur)
    assert 0 < np.linalg.norm(pair.ref_box[:2] - BOX[:2]) <= 0.3 * np.sqrt(2)


def test_motion_augmentation_moves_the_current_target_only() -> None:
    config = AugmentConfig(motion_probability=1.0, temporal_flip_probability=0.0)
    prev, cur = _scene(1), _scene(2)
    prev_copy, cur_copy = prev.copy(), cur.copy()
    pair = augment_pair(prev, cur, BOX, BOX, np.random.default_rng(4), config)
    np.testing.assert_array_equal(pair.prev_points, prev)
    np.testing.assert_array_equal(pair.gt_prev, BOX)
    assert not np.allclose(pair.gt_cur, BOX)  # a static target got a synthetic motion
    inside = geometry.points_in_box(cur[:, :3], BOX)
    assert np.all(geometry.points_in_box(pair.cur_points[inside, :3], pair.gt_cur, margin=1e-4))
    np.testing.assert_array_equal(prev, prev_copy)  # inputs untouched
    np.testing.assert_array_equal(cur, cur_copy)


@pytest.mark.parametrize("allowed", [True, False])
def test_temporal_flip_swaps_the_frames(allowed: bool) -> None:
    config = AugmentConfig(motion_probability=0.0, temporal_flip_probability=1.0)
    prev, cur = _scene(1), _scene(2)
    gt_cur = BOX + np.array([1.0, 0, 0, 0, 0, 0, 0])
    pair = augment_pair(prev, cur, BOX, gt_cur, np.random.default_rng(5), config, allow_temporal_flip=allowed)
    if allowed:
        assert pair.prev_points is cur and pair.cur_points is prev
        np.testing.assert_array_equal(pair.gt_prev, gt_cur)
        np.testing.assert_array_equal(pair.gt_cur, BOX)
    else:
        assert pair.prev_points is prev
    assert np.linalg.norm(pair.ref_box[:2] - pair.gt_prev[:2]) <= 0.3 * np.sqrt(2)


def test_coin_flip_keeps_about_half_of_the_real_motions() -> None:
    config = AugmentConfig(temporal_flip_probability=0.0)
    points = _scene(1)
    moved = [
        not np.array_equal(
            augment_pair(points, points, BOX, BOX, np.random.default_rng(i), config).gt_cur, BOX
        )
        for i in range(400)
    ]
    assert 0.42 < np.mean(moved) < 0.58


def test_same_rng_seed_same_augmentation() -> None:
    prev, cur = _scene(1), _scene(2)
    first = augment_pair(prev, cur, BOX, BOX, np.random.default_rng(9))
    second = augment_pair(prev, cur, BOX, BOX, np.random.default_rng(9))
    for name in ("prev_points", "cur_points", "gt_prev", "gt_cur", "ref_box"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))


def test_probabilities_outside_zero_one_are_errors() -> None:
    with pytest.raises(ConfigError, match="motion_probability"):
        config_from_dict(AugmentConfig, {"motion_probability": 1.5})
    with pytest.raises(ConfigError, match="unknown key"):
        config_from_dict(AugmentConfig, {"rotation_deg": 10})


def test_ego_augmentation_shifts_the_whole_current_sweep_and_its_box() -> None:
    """Another ego speed: every point of sweep t and its box move by one translation, so the
    target's points stay in its box, frame t-1 stays, and the motion target changes by that shift."""
    points = _scene(5)
    config = replace(AugmentConfig(), motion_probability=0.0, temporal_flip_probability=0.0, ego_probability=1.0)
    pair = augment_pair(points, points, BOX, BOX, np.random.default_rng(3), config)
    shift = pair.gt_cur[:2] - BOX[:2]
    assert 0 < abs(shift[0]) <= config.ego_shift_m and abs(shift[1]) <= config.ego_lateral_shift_m
    np.testing.assert_allclose(pair.gt_cur[2:], BOX[2:])
    np.testing.assert_allclose(pair.cur_points[:, :2] - points[:, :2], np.broadcast_to(shift, (len(points), 2)),
                               atol=1e-5)  # fmt: skip
    np.testing.assert_array_equal(pair.prev_points, points)
    inside = geometry.points_in_box(points[:, :3], BOX)
    np.testing.assert_array_equal(geometry.points_in_box(pair.cur_points[:, :3], pair.gt_cur), inside)
    # Off (the default): sweep t and its box stay where they are.
    plain = augment_pair(points, points, BOX, BOX, np.random.default_rng(3), replace(config, ego_probability=0.0))
    np.testing.assert_array_equal(plain.gt_cur, BOX)
    assert plain.cur_points is points
