"""build_training_targets: poses, RTM, segmentation, box-aware targets and dynamic labels."""

from __future__ import annotations

import numpy as np
import torch

from autolabel import geometry
from autolabel.search_region import SearchRegionConfig, build_model_inputs
from autolabel.train.targets import build_training_targets
from tests.autolabel.train.synthetic import moving_box, surface_points

CONFIG = SearchRegionConfig(n_prev=128, n_cur=128)
GT_PREV = moving_box(0, 10.0, 0.0, 3.0, yaw=-0.4)


def _pair(
    gt_cur: np.ndarray, ref: np.ndarray, seed: int = 0
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    rng = np.random.default_rng(seed)

    def sweep(box: np.ndarray) -> torch.Tensor:
        clutter = box[:3] + rng.uniform(-4, 4, size=(400, 3))
        return torch.from_numpy(np.vstack([surface_points(box, 200, rng), clutter]).astype(np.float32))

    return [sweep(GT_PREV)], [sweep(gt_cur)]


def _targets(gt_cur: np.ndarray, ref: np.ndarray, weight: float = 1.0):
    prev, cur = _pair(gt_cur, ref)
    ref_t = torch.from_numpy(ref)[None]
    inputs = build_model_inputs(prev, cur, ref_t, CONFIG, torch.Generator().manual_seed(0))
    gt_prev_t, gt_cur_t = torch.from_numpy(GT_PREV)[None], torch.from_numpy(gt_cur)[None]
    return inputs, build_training_targets(inputs, gt_prev_t, gt_cur_t, ref_t, weight)


def test_unaugmented_pair_motion_target_is_the_ground_truth_rtm() -> None:
    gt_cur = moving_box(1, 10.0, 0.0, 3.0, yaw=-0.3) + np.array([0.8, 0.3, 0.05, 0, 0, 0, 0])
    _, targets = _targets(gt_cur, GT_PREV)
    expected = geometry.rtm_between(GT_PREV, gt_cur)
    np.testing.assert_allclose(targets.motion_rtm[0].numpy(), expected, atol=1e-6)
    np.testing.assert_allclose(targets.prev_pose[0].numpy(), 0.0, atol=1e-6)
    np.testing.assert_allclose(targets.cur_pose[0].numpy(), expected, atol=1e-6)
    assert targets.dynamic.tolist() == [1]


def test_perturbed_reference_changes_poses_not_motion() -> None:
    gt_cur = GT_PREV + np.array([0.5, -0.2, 0, 0, 0, 0, 0.1])
    ref = GT_PREV + np.array([0.2, 0.25, 0, 0, 0, 0, 0.08])
    _, targets = _targets(gt_cur, ref)
    np.testing.assert_allclose(
        targets.motion_rtm[0].numpy(), geometry.rtm_between(GT_PREV, gt_cur), atol=1e-6
    )
    np.testing.assert_allclose(targets.prev_pose[0].numpy(), geometry.rtm_between(ref, GT_PREV), atol=1e-6)
    np.testing.assert_allclose(targets.cur_pose[0].numpy(), geometry.rtm_between(ref, gt_cur), atol=1e-6)


def test_segmentation_and_box_aware_targets_use_each_frames_box() -> None:
    gt_cur = GT_PREV + np.array([1.5, 0.5, 0, 0, 0, 0, 0.2])
    ref = GT_PREV + np.array([0.1, -0.2, 0, 0, 0, 0, -0.05])
    inputs, targets = _targets(gt_cur, ref)
    world = geometry.box_to_world(inputs.points[0].double().numpy(), ref)
    for frame_slice, box in ((slice(0, 128), GT_PREV), (slice(128, 256), gt_cur)):
        inside = geometry.points_in_box(world[frame_slice], box)
        assert 10 < inside.sum() < 128
        np.testing.assert_array_equal(targets.seg_label[0, frame_slice].numpy(), inside.astype(np.int64))
        np.testing.assert_allclose(
            targets.box_aware[0, frame_slice].numpy(),
            geometry.box_aware_features(world[frame_slice], box),
            atol=1e-4,
        )
    assert targets.seg_label.dtype == torch.int64 and targets.box_aware.dtype == torch.float32


def test_dynamic_threshold_and_weights() -> None:
    boxes_prev = torch.from_numpy(np.stack([GT_PREV] * 3))
    boxes_cur = boxes_prev + torch.tensor([[0.0] * 7, [0.1] + [0.0] * 6, [0.12, 0.12, 0, 0, 0, 0, 0]])
    prev, cur = _pair(GT_PREV, GT_PREV)
    inputs = build_model_inputs(prev * 3, cur * 3, boxes_prev, CONFIG)
    targets = build_training_targets(inputs, boxes_prev, boxes_cur, boxes_prev, 0.3)
    assert targets.dynamic.tolist() == [0, 0, 1]  # 0, 0.1 and 0.17 m against 0.15 m
    torch.testing.assert_close(targets.weight, torch.full((3,), 0.3))
    weights = torch.tensor([1.0, 0.5, 0.25])
    torch.testing.assert_close(
        build_training_targets(inputs, boxes_prev, boxes_cur, boxes_prev, weights).weight, weights
    )


def test_padding_slots_get_no_targets() -> None:
    empty = torch.zeros(0, 3)
    ref = torch.from_numpy(GT_PREV)[None]
    inputs = build_model_inputs([empty], [empty], ref, CONFIG)
    targets = build_training_targets(inputs, ref, ref, ref, 1.0)
    assert not targets.seg_label.any() and not targets.box_aware.any()
