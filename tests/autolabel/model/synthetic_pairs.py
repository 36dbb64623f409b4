"""Synthetic frame pairs for the network and loss tests: a box-shaped target among clutter.

Everything is built in the reference box's canonical frame, the way the input builder hands
pairs to the network: the reference box is a perturbed copy of the t-1 ground truth, the target
moves by a known RTM to frame t, and the targets come from the ground-truth boxes.
"""

from __future__ import annotations

import torch

from autolabel import geometry_torch
from autolabel.model.inputs import TIME_CURRENT, TIME_PREVIOUS, ModelInputs, TrainingTargets


def _box(pose: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    return torch.cat([pose[:, :3], size, pose[:, 3:4]], dim=1)


def _frame_points(box: torch.Tensor, n: int, n_target: int, generator: torch.Generator) -> torch.Tensor:
    """(B, n, 3): n_target points inside ``box`` (B, 7), the rest scattered over a 4 m margin."""
    batch = box.shape[0]
    unit = torch.rand(batch, n_target, 3, generator=generator) - 0.5  # box coordinates in [-0.5, 0.5]
    inside = geometry_torch.box_to_world(unit * box[:, None, [4, 3, 5]], box)
    clutter = (torch.rand(batch, n - n_target, 3, generator=generator) - 0.5) * torch.tensor([10.0, 8.0, 3.0])
    return torch.cat([inside, clutter], dim=1)


def synthetic_pair(
    batch: int, points_per_frame: int, seed: int = 0, dynamic_share: float = 0.5, padding: int = 0
) -> tuple[ModelInputs, TrainingTargets]:
    """A batch of pairs; the last ``padding`` slots of each frame are marked invalid."""
    generator = torch.Generator().manual_seed(seed)
    n = points_per_frame
    size = torch.tensor([1.8, 4.2, 1.5]).repeat(batch, 1) * (
        0.8 + 0.4 * torch.rand(batch, 1, generator=generator)
    )
    prev_pose = torch.cat(
        [0.3 * torch.randn(batch, 3, generator=generator), 0.1 * torch.randn(batch, 1, generator=generator)],
        dim=1,
    )
    dynamic = torch.rand(batch, generator=generator) < dynamic_share
    motion = torch.cat(
        [torch.randn(batch, 2, generator=generator), 0.05 * torch.randn(batch, 1, generator=generator),
         0.1 * torch.randn(batch, 1, generator=generator)], dim=1,
    )  # fmt: skip
    motion = motion * dynamic[:, None]
    prev_box = _box(prev_pose, size)
    cur_box = geometry_torch.apply_rtm(prev_box, motion)
    ref_box = _box(torch.zeros(batch, 4), size)

    prev_points = _frame_points(prev_box, n, n // 4, generator)
    cur_points = _frame_points(cur_box, n, n // 4, generator)
    points = torch.cat([prev_points, cur_points], dim=1)
    time = torch.cat([torch.full((batch, n), TIME_PREVIOUS), torch.full((batch, n), TIME_CURRENT)], dim=1)
    prior = torch.cat(
        [geometry_torch.points_in_box(prev_points, ref_box).float(), torch.full((batch, n), 0.5)], dim=1
    )
    box_aware = torch.cat(
        [geometry_torch.box_aware_features(prev_points, ref_box), torch.zeros(batch, n, 9)], dim=1
    )
    valid = torch.ones(batch, 2 * n, dtype=torch.bool)
    if padding:
        valid[:, n - padding : n] = False
        valid[:, 2 * n - padding :] = False
    inputs = ModelInputs(points, time, prior, box_aware, size, valid, n_prev=n)

    seg_label = torch.cat(
        [
            geometry_torch.points_in_box(prev_points, prev_box),
            geometry_torch.points_in_box(cur_points, cur_box),
        ],
        dim=1,
    ).long()
    target_box_aware = torch.cat(
        [
            geometry_torch.box_aware_features(prev_points, prev_box),
            geometry_torch.box_aware_features(cur_points, cur_box),
        ],
        dim=1,
    )
    cur_pose = torch.cat([cur_box[:, :3], cur_box[:, 6:7]], dim=1)
    moved = torch.linalg.vector_norm(cur_box[:, :3] - prev_box[:, :3], dim=1) > 0.15
    targets = TrainingTargets(
        seg_label=seg_label,
        box_aware=target_box_aware,
        prev_pose=prev_pose,
        cur_pose=cur_pose,
        motion_rtm=geometry_torch.rtm_between(prev_box, cur_box),
        dynamic=moved.long(),
        weight=torch.ones(batch),
    )
    return inputs, targets
