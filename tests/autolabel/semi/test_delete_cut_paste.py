"""Delete-cut-paste (Alg. 1): background kept, exactly the source object pasted, the box fits it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.errors import ConfigError
from autolabel.geometry import apply_rtm, box_to_world, points_in_box, rtm_between, world_to_box
from autolabel.semi.delete_cut_paste import (
    BoxedPair,
    MotionAugmentConfig,
    cut_and_center,
    delete_cut_paste,
    delete_cut_paste_pair,
    delete_points,
    paste,
    resize_box,
)

DEST_BOX = np.array([12.0, -3.0, -0.9, 1.7, 4.0, 1.5, 0.4])
SRC_BOX = np.array([-6.0, 8.0, -0.8, 1.9, 4.6, 1.7, -2.5])


def scene(
    box: np.ndarray, rng: np.random.Generator, n_object: int = 300, n_background: int = 2000
) -> np.ndarray:
    """(N, 4) float32: points filling the box scaled by 1.4 (some between 1 and gamma), then background."""
    local = rng.uniform(-0.7, 0.7, (n_object, 3)) * box[[4, 3, 5]]
    near = box_to_world(local, box)
    far = np.column_stack([rng.uniform(-50, 50, (n_background, 2)), rng.uniform(-2, 1, n_background)])
    xyz = np.concatenate([near, far])
    return np.column_stack([xyz, rng.uniform(0, 1, len(xyz))]).astype(np.float32)


def test_delete_points_removes_exactly_the_gamma_scaled_box() -> None:
    points = np.array(
        [
            [12.0, -3.0, -0.9, 0.1],  # the centre
            [
                12.0 + 2.3 * np.cos(0.4),
                -3.0 + 2.3 * np.sin(0.4),
                -0.9,
                0.2,
            ],  # 2.3 m ahead: l/2 = 2.0 < 2.3 < 2.5
            [12.0 + 2.6 * np.cos(0.4), -3.0 + 2.6 * np.sin(0.4), -0.9, 0.3],  # beyond gamma * l / 2 = 2.5
        ],
        dtype=np.float32,
    )
    np.testing.assert_array_equal(delete_points(points, DEST_BOX, gamma=1.0), points[1:])
    np.testing.assert_array_equal(delete_points(points, DEST_BOX, gamma=1.25), points[2:])


def test_cut_and_center_gives_canonical_coordinates_and_channels() -> None:
    local = np.array([[1.0, 0.5, 0.2], [-1.9, -0.8, -0.7], [3.0, 0.0, 0.0]])  # the last is outside
    points = np.column_stack([box_to_world(local, SRC_BOX), [0.1, 0.2, 0.3]]).astype(np.float32)
    cut = cut_and_center(points, SRC_BOX)
    assert cut.shape == (2, 4)
    np.testing.assert_allclose(cut[:, :3], local[:2], atol=1e-5)
    np.testing.assert_allclose(cut[:, 3], [0.1, 0.2], atol=1e-7)


def test_resize_box_keeps_dest_pose_and_takes_source_size() -> None:
    resized = resize_box(DEST_BOX, SRC_BOX)
    np.testing.assert_array_equal(resized[[0, 1, 2, 6]], DEST_BOX[[0, 1, 2, 6]])
    np.testing.assert_array_equal(resized[3:6], SRC_BOX[3:6])
    bottom = resize_box(DEST_BOX, SRC_BOX, anchor="bottom")
    assert bottom[2] - bottom[5] / 2 == pytest.approx(DEST_BOX[2] - DEST_BOX[5] / 2)
    np.testing.assert_array_equal(bottom[[0, 1, 6]], DEST_BOX[[0, 1, 6]])


def test_paste_appends_the_object_in_the_dest_pose_and_pads_channels() -> None:
    background = np.zeros((5, 3), np.float32)
    obj = np.array([[1.0, 0.0, 0.0, 0.7]])
    out = paste(obj, background, DEST_BOX)
    assert out.shape == (6, 4) and out.dtype == np.float32
    np.testing.assert_array_equal(out[:5], 0.0)
    np.testing.assert_allclose(out[5, :3], DEST_BOX[:3] + [np.cos(0.4), np.sin(0.4), 0.0], atol=1e-5)
    assert out[5, 3] == pytest.approx(0.7)


def check_delete_cut_paste(dest_points, dest_box, src_points, src_box, gamma, anchor) -> None:
    """The three properties of the issue, checked exactly where exactness is possible."""
    out, resized = delete_cut_paste(dest_points, dest_box, src_points, src_box, gamma, anchor)
    kept = ~points_in_box(dest_points[:, :3], dest_box, scale=gamma)
    n_background = int(kept.sum())
    # 1. the background outside the gamma-scaled box, bit for bit and in order
    np.testing.assert_array_equal(out[:n_background], dest_points[kept])
    # 2. exactly the source object's points, moved from the source box into the resized box
    source_inside = points_in_box(src_points[:, :3], src_box)
    pasted = out[n_background:]
    assert len(pasted) == int(source_inside.sum())
    canonical = world_to_box(src_points[source_inside, :3].astype(np.float64), src_box)
    expected = box_to_world(canonical, resized).astype(np.float32)
    np.testing.assert_array_equal(pasted[:, :3], expected)
    np.testing.assert_array_equal(pasted[:, 3:], src_points[source_inside, 3:])
    # 3. the resized box fits them: all inside (float32 rounding aside), same canonical shape
    assert np.all(points_in_box(pasted[:, :3].astype(np.float64), resized, margin=1e-4))
    np.testing.assert_allclose(world_to_box(pasted[:, :3].astype(np.float64), resized), canonical, atol=1e-4)
    np.testing.assert_array_equal(resized[3:6], src_box[3:6])


def test_delete_cut_paste_on_a_scene() -> None:
    rng = np.random.default_rng(0)
    check_delete_cut_paste(scene(DEST_BOX, rng), DEST_BOX, scene(SRC_BOX, rng), SRC_BOX, 1.25, "center")


box_strategy = st.tuples(
    st.floats(-40, 40),
    st.floats(-40, 40),
    st.floats(-2, 1),
    st.floats(0.5, 2.5),
    st.floats(0.5, 6.0),
    st.floats(1.0, 2.5),
    st.floats(-np.pi, np.pi),
).map(np.array)


@settings(max_examples=60, deadline=None)
@given(
    dest_box=box_strategy,
    src_box=box_strategy,
    gamma=st.floats(1.0, 2.0),
    anchor=st.sampled_from(["center", "bottom"]),
    seed=st.integers(0, 2**16),
)
def test_delete_cut_paste_property(dest_box, src_box, gamma, anchor, seed) -> None:
    rng = np.random.default_rng(seed)
    check_delete_cut_paste(
        scene(dest_box, rng, 200, 300), dest_box, scene(src_box, rng, 200, 300), src_box, gamma, anchor
    )


@settings(max_examples=30, deadline=None)
@given(
    box_1=box_strategy,
    offset=st.tuples(st.floats(-3, 3), st.floats(-1, 1), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
)
def test_pair_keeps_the_destination_motion(box_1, offset) -> None:
    box_2 = apply_rtm(box_1, np.array(offset))
    rng = np.random.default_rng(1)
    dest = BoxedPair(scene(box_1, rng, 100, 100), scene(box_2, rng, 100, 100), box_1, box_2)
    src_1 = SRC_BOX
    src_2 = apply_rtm(SRC_BOX, np.array([0.9, 0.1, 0.0, 0.05]))
    source = BoxedPair(scene(src_1, rng, 100, 100), scene(src_2, rng, 100, 100), src_1, src_2)
    out = delete_cut_paste_pair(dest, source, gamma=1.25)
    np.testing.assert_allclose(rtm_between(out.box_1, out.box_2), rtm_between(box_1, box_2), atol=1e-9)
    np.testing.assert_array_equal(out.box_1[3:6], SRC_BOX[3:6])
    n_object_1 = int(points_in_box(source.points_1[:, :3], src_1).sum())
    assert np.all(points_in_box(out.points_1[-n_object_1:, :3].astype(np.float64), out.box_1, margin=1e-4))


def test_config_rejects_bad_values() -> None:
    assert MotionAugmentConfig() == MotionAugmentConfig(gamma=1.25, probability=0.5, anchor="center",
                                                        source_candidates=1)  # fmt: skip
    with pytest.raises(ConfigError):
        MotionAugmentConfig(gamma=0.9)
    with pytest.raises(ConfigError):
        MotionAugmentConfig(probability=1.5)
    with pytest.raises(ConfigError):
        MotionAugmentConfig(anchor="top")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="source_candidates"):
        MotionAugmentConfig(source_candidates=0)
