"""Supervision for a batch of frame pairs, from ground-truth (or pseudo) boxes.

Everything is expressed in the reference box's canonical frame, like ``ModelInputs``: a box
(x, y, z, w, l, h, yaw) given in the sweeps' frame becomes its pose relative to the
reference box, which is exactly ``rtm_between(ref_box, box)``.
"""

from __future__ import annotations

import torch

from autolabel.geometry_torch import box_aware_features, points_in_box, rtm_between
from autolabel.model.inputs import ModelInputs, TrainingTargets

DYNAMIC_THRESHOLD_M = 0.15
"""A target is dynamic when its centre moves more than this between the two frames (Sec. 3.8)."""


def boxes_in_reference_frame(boxes: torch.Tensor, ref_boxes: torch.Tensor) -> torch.Tensor:
    """(B, 7) boxes, (B, 7) reference boxes (same frame) -> (B, 7) boxes in each reference's frame."""
    pose = rtm_between(ref_boxes, boxes)  # (dx, dy, dz, dyaw): centre and heading relative to ref
    return torch.cat([pose[:, :3], boxes[:, 3:6], pose[:, 3:]], dim=1)


def build_training_targets(
    inputs: ModelInputs,
    gt_prev_boxes: torch.Tensor,
    gt_cur_boxes: torch.Tensor,
    ref_boxes: torch.Tensor,
    weight: torch.Tensor | float,
    dynamic_threshold: float = DYNAMIC_THRESHOLD_M,
    seg_box_scale: float = 1.0,
) -> TrainingTargets:
    """TrainingTargets for the batch that ``build_model_inputs(..., ref_boxes)`` produced.

    gt_prev_boxes / gt_cur_boxes / ref_boxes: (B, 7) in the frame the sweeps were given in
    (both sweeps share it). weight: (B,) or a scalar per-sample loss weight.
    seg_box_scale: scale of the ground-truth box that defines a target point (1.0 = the box;
        the official M²-Track code uses 1.25 to absorb label noise on the surface).
    """
    device = inputs.points.device
    gt_prev = gt_prev_boxes.detach().to(device=device, dtype=torch.float64)
    gt_cur = gt_cur_boxes.detach().to(device=device, dtype=torch.float64)
    ref = ref_boxes.detach().to(device=device, dtype=torch.float64)
    prev_canonical64 = boxes_in_reference_frame(gt_prev, ref)
    cur_canonical64 = boxes_in_reference_frame(gt_cur, ref)
    prev_canonical, cur_canonical = prev_canonical64.to(torch.float32), cur_canonical64.to(torch.float32)

    n_prev = inputs.n_prev
    prev_xyz, cur_xyz = inputs.points[:, :n_prev], inputs.points[:, n_prev:]
    seg_prev = points_in_box(prev_xyz, prev_canonical, scale=seg_box_scale)
    seg_cur = points_in_box(cur_xyz, cur_canonical, scale=seg_box_scale)
    seg = torch.cat([seg_prev, seg_cur], dim=1) & inputs.valid
    box_aware = torch.cat(
        [box_aware_features(prev_xyz, prev_canonical), box_aware_features(cur_xyz, cur_canonical)], dim=1
    ) * inputs.valid.unsqueeze(-1)

    # The dynamic label uses the real displacement between the two frames' boxes.
    moved = torch.linalg.vector_norm(gt_cur[:, :3] - gt_prev[:, :3], dim=-1)
    weights = torch.as_tensor(weight, dtype=torch.float32, device=device).expand(inputs.points.shape[0])
    return TrainingTargets(
        seg_label=seg.to(torch.int64),
        box_aware=box_aware,
        prev_pose=_pose(prev_canonical),
        cur_pose=_pose(cur_canonical),
        motion_rtm=rtm_between(prev_canonical64, cur_canonical64).to(torch.float32),
        dynamic=(moved > dynamic_threshold).to(torch.int64),
        weight=weights.clone(),
    )


def _pose(canonical_boxes: torch.Tensor) -> torch.Tensor:
    """(B, 7) canonical boxes -> (B, 4) (x, y, z, yaw)."""
    return torch.cat([canonical_boxes[:, :3], canonical_boxes[:, 6:]], dim=1)
