"""Numpy box geometry: hand-computed values and round-trip properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from autolabel.geometry import (
    apply_rtm,
    apply_rtm_to_points,
    box_aware_features,
    box_corners,
    box_to_world,
    center_distance,
    compose_rtm,
    count_in_box,
    in_square,
    invert_rtm,
    iou_3d,
    iou_bev,
    points_in_box,
    points_in_boxes,
    rtm_between,
    world_to_box,
    wrap_angle,
)

coordinate = st.floats(-50.0, 50.0, allow_nan=False)
size = st.floats(0.2, 10.0, allow_nan=False)
angle = st.floats(-10.0, 10.0, allow_nan=False)
boxes = st.tuples(coordinate, coordinate, coordinate, size, size, size, angle).map(np.array)
shift = st.floats(-5.0, 5.0)
rtms = st.tuples(shift, shift, st.floats(-2.0, 2.0), st.floats(-4.0, 4.0)).map(np.array)
point_sets = arrays(np.float64, (6, 3), elements=coordinate)


def assert_same_box(actual: np.ndarray, expected: np.ndarray) -> None:
    """Boxes equal up to float error, yaw compared modulo 2*pi."""
    np.testing.assert_allclose(actual[..., :6], expected[..., :6], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(actual[..., 6] - expected[..., 6]), 0.0, atol=1e-9)


def assert_same_rtm(actual: np.ndarray, expected: np.ndarray) -> None:
    np.testing.assert_allclose(actual[..., :3], expected[..., :3], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(actual[..., 3] - expected[..., 3]), 0.0, atol=1e-9)


def test_wrap_angle_values() -> None:
    np.testing.assert_allclose(
        wrap_angle(np.array([0.0, math.pi, -math.pi, 3 * math.pi / 2, -7.0, 2 * math.pi])),
        [0.0, -math.pi, -math.pi, -math.pi / 2, -7.0 + 2 * math.pi, 0.0],
        atol=1e-12,
    )


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_is_in_range_and_same_direction(a: float) -> None:
    wrapped = float(wrap_angle(a))
    assert -math.pi <= wrapped < math.pi
    assert math.cos(wrapped) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(wrapped) == pytest.approx(math.sin(a), abs=1e-9)


def test_box_corners_hand_computed() -> None:
    box = np.array([1.0, 2.0, 3.0, 2.0, 4.0, 6.0, math.pi / 2])  # w=2, l=4, h=6, heading +y
    corners = box_corners(box)
    # Box (+l/2, +w/2, -h/2) = (2, 1, -3) turned 90 degrees is (-1, 2, -3), plus the centre.
    np.testing.assert_allclose(corners[0], [0.0, 4.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(corners[1], [2.0, 4.0, 0.0], atol=1e-12)  # (+l/2, -w/2, -h/2)
    np.testing.assert_allclose(corners[2], [2.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(corners[3], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(corners[4:], corners[:4] + [0.0, 0.0, 6.0], atol=1e-12)
    assert box_corners(np.zeros((2, 3, 7))).shape == (2, 3, 8, 3)


def test_box_corners_rejects_wrong_shape() -> None:
    with pytest.raises(ValueError, match="last dimension 7"):
        box_corners(np.zeros((3, 6)))


def test_points_in_box_scale_and_margin() -> None:
    box = np.array([0.0, 0.0, 0.0, 2.0, 4.0, 2.0, 0.0])  # 4 m long (x), 2 m wide (y)
    points = np.array([[1.9, 0.0, 0.0], [0.0, 1.05, 0.0], [2.0, 1.0, 1.0], [1.5, 0.0, 0.0], [0, 0, 1.15]])
    # The boundary counts as inside: (2, 1, 1) is a corner.
    np.testing.assert_array_equal(points_in_box(points, box), [True, False, True, True, False])
    np.testing.assert_array_equal(points_in_box(points, box, margin=0.2), [True, True, True, True, True])
    np.testing.assert_array_equal(points_in_box(points, box, scale=0.5), [False, False, False, False, False])
    # scale first (half sizes 1, 0.5, 0.5), then the margin: half sizes 1.6, 1.1, 1.1.
    np.testing.assert_array_equal(
        points_in_box(points, box, scale=0.5, margin=0.6), [False, True, False, True, False]
    )


def test_points_in_box_follows_yaw() -> None:
    box = np.array([10.0, 0.0, 0.0, 2.0, 4.0, 2.0, math.pi / 2])  # heading +y: long along y
    points = np.array([[10.0, 1.9, 0.0], [11.9, 0.0, 0.0]])
    np.testing.assert_array_equal(points_in_box(points, box), [True, False])


def test_points_in_boxes_matches_one_box_at_a_time() -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-4, 4, size=(200, 3))
    many = np.concatenate([rng.normal(size=(5, 3)), rng.uniform(1, 4, (5, 3)), rng.uniform(-3, 3, (5, 1))], 1)
    mask = points_in_boxes(points, many, scale=1.1, margin=0.1)
    assert mask.shape == (5, 200) and mask.any()
    for i, box in enumerate(many):
        np.testing.assert_array_equal(mask[i], points_in_box(points, box, scale=1.1, margin=0.1))


def test_world_to_box_hand_computed() -> None:
    box = np.array([5.0, 5.0, 1.0, 2.0, 4.0, 1.5, math.pi / 2])
    points = np.array([[5.0, 5.0, 1.0], [5.0, 7.0, 1.0], [4.0, 5.0, 2.0]])
    np.testing.assert_allclose(
        world_to_box(points, box), [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 1.0]], atol=1e-12
    )


@given(arrays(np.float64, (40, 4), elements=coordinate), boxes, st.floats(0.0, 30.0),
       st.sampled_from([np.float32, np.float64]))  # fmt: skip
def test_in_square_finds_exactly_the_points_of_the_square(points, box, half_side, dtype) -> None:
    points = points.astype(dtype)
    found = in_square(points, box[:2], half_side)
    half, centre = dtype(half_side), box[:2].astype(dtype)
    expected = np.flatnonzero(np.all(np.abs(points[:, :2] - centre) <= half, axis=1))
    np.testing.assert_array_equal(found, expected)  # ascending: the sweep's order


@given(arrays(np.float64, (60, 4), elements=st.floats(-12.0, 12.0)), boxes.map(lambda b: b * [0.2, 0.2, 1, 1, 1, 1, 1]))
def test_count_in_box_is_the_exact_count(points, box) -> None:
    for dtype in (np.float32, np.float64):
        cast = points.astype(dtype)
        assert count_in_box(cast, box) == int(points_in_box(cast[:, :3], box).sum())


@given(point_sets, boxes)
def test_world_box_round_trip(points: np.ndarray, box: np.ndarray) -> None:
    np.testing.assert_allclose(box_to_world(world_to_box(points, box), box), points, atol=1e-9)
    np.testing.assert_allclose(world_to_box(box_to_world(points, box), box), points, atol=1e-9)


@given(boxes)
def test_corners_in_canonical_frame_are_half_sizes(box: np.ndarray) -> None:
    local = world_to_box(box_corners(box), box)
    np.testing.assert_allclose(np.abs(local), np.broadcast_to(box[[4, 3, 5]] / 2, (8, 3)), atol=1e-9)
    assert points_in_box(box_corners(box), box, margin=1e-9).all()


def test_apply_rtm_hand_computed() -> None:
    box = np.array([1.0, 0.0, 0.0, 2.0, 4.0, 1.5, math.pi / 2])
    moved = apply_rtm(box, np.array([1.0, 0.0, 0.5, math.pi]))  # 1 m forward = +y in the world
    np.testing.assert_allclose(moved, [1.0, 1.0, 0.5, 2.0, 4.0, 1.5, -math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(rtm_between(box, moved), [1.0, 0.0, 0.5, -math.pi], atol=1e-12)


@given(boxes, rtms)
def test_apply_then_inverse_is_identity(box: np.ndarray, rtm: np.ndarray) -> None:
    assert_same_box(apply_rtm(apply_rtm(box, rtm), invert_rtm(rtm)), box)
    assert_same_rtm(invert_rtm(invert_rtm(rtm)), rtm)
    assert_same_rtm(compose_rtm(rtm, invert_rtm(rtm)), np.zeros(4))


@given(rtms, rtms, rtms)
def test_compose_is_associative(r1: np.ndarray, r2: np.ndarray, r3: np.ndarray) -> None:
    assert_same_rtm(compose_rtm(compose_rtm(r1, r2), r3), compose_rtm(r1, compose_rtm(r2, r3)))


@given(boxes, rtms, rtms)
def test_compose_means_apply_first_then_second(box: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> None:
    assert_same_box(apply_rtm(box, compose_rtm(r1, r2)), apply_rtm(apply_rtm(box, r1), r2))


@given(boxes, boxes)
def test_rtm_between_takes_a_to_b(box_a: np.ndarray, box_b: np.ndarray) -> None:
    moved = apply_rtm(box_a, rtm_between(box_a, box_b))
    np.testing.assert_allclose(moved[:3], box_b[:3], atol=1e-9)
    np.testing.assert_allclose(wrap_angle(moved[6] - box_b[6]), 0.0, atol=1e-9)
    np.testing.assert_allclose(moved[3:6], box_a[3:6])  # sizes come from the reference box


@given(boxes, rtms, st.floats(-20, 20), st.floats(-20, 20), angle)
def test_rtm_is_independent_of_the_scene_pose(
    box: np.ndarray, rtm: np.ndarray, shift_x: float, shift_y: float, turn: float
) -> None:
    """The same motion seen after a rigid move of the whole scene is the same RTM."""
    scene = np.array([shift_x, shift_y, 0.0, 0.0, 0.0, 0.0, turn])
    moved = apply_rtm(box, rtm)
    box_w = np.concatenate([box_to_world(box[None, :3], scene)[0], box[3:6], [box[6] + turn]])
    moved_w = np.concatenate([box_to_world(moved[None, :3], scene)[0], moved[3:6], [moved[6] + turn]])
    assert_same_rtm(rtm_between(box_w, moved_w), rtm)


@given(point_sets, boxes, rtms)
def test_points_move_rigidly_with_the_box(points: np.ndarray, box: np.ndarray, rtm: np.ndarray) -> None:
    moved_points = apply_rtm_to_points(points, box, rtm)
    moved_box = apply_rtm(box, rtm)
    np.testing.assert_allclose(world_to_box(moved_points, moved_box), world_to_box(points, box), atol=1e-8)
    pairwise = np.linalg.norm(points[:, None] - points[None], axis=-1)
    moved_pairwise = np.linalg.norm(moved_points[:, None] - moved_points[None], axis=-1)
    np.testing.assert_allclose(moved_pairwise, pairwise, atol=1e-8)


def test_apply_rtm_to_points_hand_computed() -> None:
    box = np.array([2.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0])
    points = np.array([[4.0, 0.0, 0.0]])  # the front face centre
    moved = apply_rtm_to_points(points, box, np.array([1.0, 0.0, 0.0, math.pi / 2]))
    np.testing.assert_allclose(moved, [[3.0, 2.0, 0.0]], atol=1e-12)  # box at (3, 0) facing +y


def test_box_aware_features_hand_computed() -> None:
    box = np.array([1.0, 1.0, 1.0, 2.0, 4.0, 2.0, 0.3])
    features = box_aware_features(np.array([[1.0, 1.0, 1.0], box_corners(box)[2]]), box)
    assert features.shape == (2, 9)
    np.testing.assert_allclose(features[0], [math.sqrt(6.0)] * 8 + [0.0], atol=1e-12)
    assert features[1, 2] == pytest.approx(0.0, abs=1e-12)
    assert features[1, 8] == pytest.approx(math.sqrt(6.0))
    assert features[1, 4] == pytest.approx(math.sqrt(16 + 4 + 4))  # the opposite top corner
    assert box_aware_features(np.zeros((3, 5, 3)), np.zeros((3, 7))).shape == (3, 5, 9)


@settings(max_examples=30)
@given(point_sets, boxes)
def test_box_aware_features_match_corners(points: np.ndarray, box: np.ndarray) -> None:
    expected = np.linalg.norm(points[:, None] - box_corners(box)[None], axis=-1)
    np.testing.assert_allclose(box_aware_features(points, box)[:, :8], expected, atol=1e-9)


def random_box_pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs that overlap about half the time, with some identical, parallel and 90-degree pairs."""
    rng = np.random.default_rng(seed)

    def draw() -> np.ndarray:
        return np.concatenate(
            [rng.uniform(-3, 3, (n, 3)), rng.uniform(0.2, 6, (n, 3)), rng.uniform(-4, 4, (n, 1))], axis=1
        )

    boxes_a, boxes_b = draw(), draw()
    boxes_b[:100] = boxes_a[:100]  # identical
    boxes_b[100:200, 6] = boxes_a[100:200, 6]  # parallel edges
    boxes_b[200:300, 6] = boxes_a[200:300, 6] + np.pi / 2  # perpendicular edges
    boxes_b[300:400, :3] = boxes_a[300:400, :3]  # same centre, other size and heading
    return boxes_a, boxes_b


def shapely_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference BEV and 3D IoU: shapely polygon intersection times an independent z overlap."""
    footprint_a = shapely.polygons(box_corners(boxes_a)[:, :4, :2])
    footprint_b = shapely.polygons(box_corners(boxes_b)[:, :4, :2])
    area = shapely.area(shapely.intersection(footprint_a, footprint_b))
    area_a, area_b = boxes_a[:, 3] * boxes_a[:, 4], boxes_b[:, 3] * boxes_b[:, 4]
    low = np.maximum(boxes_a[:, 2] - boxes_a[:, 5] / 2, boxes_b[:, 2] - boxes_b[:, 5] / 2)
    high = np.minimum(boxes_a[:, 2] + boxes_a[:, 5] / 2, boxes_b[:, 2] + boxes_b[:, 5] / 2)
    volume = area * np.clip(high - low, 0, None)
    bev = area / (area_a + area_b - area)
    iou = volume / (area_a * boxes_a[:, 5] + area_b * boxes_b[:, 5] - volume)
    return bev, iou


@pytest.mark.parametrize("offset", [0.0, 5000.0])
def test_iou_matches_shapely_on_10000_pairs(offset: float) -> None:
    boxes_a, boxes_b = random_box_pairs(10_000, seed=3)
    boxes_a[:, :2] += offset  # far from the sensor: the IoU must not lose precision
    boxes_b[:, :2] += offset
    expected_bev, expected_3d = shapely_iou(boxes_a, boxes_b)
    assert 0.3 < np.mean(expected_3d > 0) < 0.7
    assert np.abs(iou_bev(boxes_a, boxes_b) - expected_bev).max() < 1e-6
    assert np.abs(iou_3d(boxes_a, boxes_b) - expected_3d).max() < 1e-6


def test_iou_hand_computed() -> None:
    cube = np.array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0])
    half_length_ahead = np.array([1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0])
    half_height_up = np.array([0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0])
    turned = np.array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, np.pi / 4])
    touching = np.array([2.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0])
    inner = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    others = np.stack([cube, half_length_ahead, half_height_up, turned, touching, inner])
    # A square turned 45 degrees on itself leaves a regular octagon of area 2 s^2 (sqrt 2 - 1).
    octagon = 8 * (math.sqrt(2) - 1)
    expected_3d = [1.0, 1 / 3, 1 / 3, octagon / (8 - octagon), 0.0, 1 / 8]
    expected_bev = [1.0, 1 / 3, 1.0, octagon / (8 - octagon), 0.0, 1 / 4]
    np.testing.assert_allclose(iou_3d(cube[None], others), expected_3d, atol=1e-12)
    np.testing.assert_allclose(iou_bev(cube[None], others), expected_bev, atol=1e-12)
    np.testing.assert_allclose(iou_3d(others, cube), expected_3d, atol=1e-12)  # symmetric


def test_iou_is_invariant_to_yaw_by_pi() -> None:
    boxes_a, boxes_b = random_box_pairs(500, seed=5)
    flipped = boxes_b.copy()
    flipped[:, 6] += np.pi  # the same cuboid, heading reversed
    np.testing.assert_allclose(iou_3d(boxes_a, flipped), iou_3d(boxes_a, boxes_b), atol=1e-9)


def test_iou_degenerate_boxes_give_zero_not_nan() -> None:
    empty = np.zeros((1, 7))
    assert iou_3d(empty, empty).tolist() == [0.0]
    assert iou_bev(empty, np.array([[0, 0, 0, 1, 1, 1, 0.0]])).tolist() == [0.0]


def test_iou_broadcasts_and_rejects_bad_shapes() -> None:
    boxes_a, boxes_b = random_box_pairs(12, seed=1)
    assert iou_3d(boxes_a.reshape(3, 4, 7), boxes_b.reshape(3, 4, 7)).shape == (3, 4)
    assert iou_3d(boxes_a[0], boxes_b[0]).shape == ()
    with pytest.raises(ValueError, match=r"\(\.\.\., 7\)"):
        iou_3d(np.zeros((3, 6)), np.zeros((3, 7)))


def test_center_distance() -> None:
    boxes_a = np.array([[0.0, 0.0, 0.0, 1, 1, 1, 0], [1.0, 1.0, 1.0, 1, 1, 1, 0]])
    boxes_b = np.array([[3.0, 4.0, 0.0, 2, 2, 2, 1], [1.0, 1.0, 3.0, 1, 1, 1, 2]])
    np.testing.assert_allclose(center_distance(boxes_a, boxes_b), [5.0, 2.0])
