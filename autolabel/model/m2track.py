"""M²-Track (section 3.3): target segmentation, then two stages of motion-centric box regression.

Every pose is (x, y, z, yaw) in the reference box's canonical frame (see ``inputs.py``), where
the reference box is (0, 0, 0, w, l, h, 0). The box size never changes, so a 7-number box is a
pose plus ``ModelInputs.box_size``; the RTM arithmetic is ``autolabel.geometry_torch``'s.

Nothing in the forward is detached: gradients reach the input points, box-aware features and
poses (SEMIM's cycle loss). Only the segmentation mask and the static/dynamic switch are hard
(argmax) decisions, which have no gradient.
"""

from __future__ import annotations

import torch
from torch import nn

from autolabel import geometry_torch
from autolabel.model.config import ModelConfig
from autolabel.model.inputs import ModelInputs, TrackerOutput
from autolabel.model.pointnet import PointNetEncoder, SegmentationPointNet, SharedMLP, pooling_mask

INPUT_CHANNELS = 14  # x, y, z, t, prior, 9 box-aware distances (ModelInputs.features)
BOX_AWARE_CHANNELS = 9


def pose_to_box(pose: torch.Tensor, box_size: torch.Tensor) -> torch.Tensor:
    """(B, 4) pose (x, y, z, yaw) and (B, 3) size (w, l, h) -> (B, 7) box (x, y, z, w, l, h, yaw)."""
    return torch.cat([pose[..., :3], box_size, pose[..., 3:4]], dim=-1)


def box_to_pose(box: torch.Tensor) -> torch.Tensor:
    """(B, 7) box -> (B, 4) pose (x, y, z, yaw)."""
    return torch.cat([box[..., :3], box[..., 6:7]], dim=-1)


def reference_box(box_size: torch.Tensor) -> torch.Tensor:
    """(B, 3) size -> (B, 7) reference box in its own canonical frame: (0, 0, 0, w, l, h, 0)."""
    zeros = box_size.new_zeros(box_size.shape[0], 3)
    return torch.cat([zeros, box_size, zeros[:, :1]], dim=-1)


def regression_head(in_channels: int, hidden: tuple[int, ...], out_channels: int) -> SharedMLP:
    """MLP with BatchNorm + ReLU hidden layers and a plain linear output layer."""
    return SharedMLP(in_channels, (*hidden, out_channels), plain_last=True)


class M2Track(nn.Module):
    """The two-stage motion-centric tracker. ``forward(ModelInputs) -> TrackerOutput``.

    Training mode needs a batch of at least 2 pairs (the heads' BatchNorm runs over the batch).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        # Segmentation: 2 logits (background, target) + 9 predicted box-aware distances per point.
        self.segmentation = SegmentationPointNet(
            INPUT_CHANNELS,
            config.seg_point_widths,
            config.seg_skip_layer,
            config.seg_head_widths,
            2 + BOX_AWARE_CHANNELS,
        )
        # Stage I reads x, y, z, t and the predicted box-aware features (no prior: the target is
        # already segmented), as in the official implementation.
        self.encoder = PointNetEncoder(
            3 + 1 + BOX_AWARE_CHANNELS, config.encoder_point_widths, config.encoder_global_widths
        )
        embedding = self.encoder.out_channels
        # Motion state: 4-dim RTM between t-1 and t + 2 static/dynamic logits, one MLP (paper).
        self.motion_head = regression_head(embedding, config.head_hidden_widths, 4 + 2)
        # RTM of the refined previous box with respect to the reference box.
        self.prev_head = regression_head(embedding, config.head_hidden_widths, 4)
        # Stage II: merged target points in the coarse box's frame (no time channel) + box-aware.
        self.refine_encoder = PointNetEncoder(
            3 + BOX_AWARE_CHANNELS, config.refine_point_widths, config.refine_global_widths
        )
        self.refine_head = nn.Linear(self.refine_encoder.out_channels, 4)

    def forward(self, inputs: ModelInputs) -> TrackerOutput:
        points = inputs.points  # (B, P, 3), reference box frame
        n_prev = inputs.n_prev

        seg_out = self.segmentation(inputs.features(), inputs.valid)  # (B, P, 11)
        seg_logits = seg_out[..., :2]
        # The predicted box-aware distances enter stages I and II without a gradient: through
        # them the four box regressions (weight 1 each) trained the segmentation trunk against
        # its own losses, and its cross-entropy stayed at the constant predictor's (0.61 after
        # 16k samples of the cpu preset; 0.32 after 80 steps without the regression gradient).
        # They are still supervised directly (L_box_aware); the points keep their gradient.
        box_aware = seg_out[..., 2:]
        box_aware_in = box_aware.detach()
        # Fixed-size tensors instead of gathering a ragged target set: points whose target
        # probability exceeds 0.5 are pooled over, the others are masked out of the max-pool.
        target = pooling_mask(seg_logits[..., 1] > seg_logits[..., 0], inputs.valid)  # (B, P)

        # Stage I: motion state and previous-box refinement.
        stage1_in = torch.cat([points, inputs.time.unsqueeze(-1), box_aware_in], dim=-1)
        embedding = self.encoder(stage1_in, target)  # (B, D)
        motion_state = self.motion_head(embedding)
        motion_rtm, motion_logits = motion_state[:, :4], motion_state[:, 4:]
        ref_box = reference_box(inputs.box_size)
        prev_box = geometry_torch.apply_rtm(ref_box, self.prev_head(embedding))  # (B, 7)
        # The predicted class switches the motion on, in training as at inference (the paper's
        # choice): the coarse box and stage II then see what they will see when tracking. The RTM
        # head stays supervised for every sample because the loss regresses motion_rtm itself.
        dynamic = (motion_logits[:, 1] > motion_logits[:, 0]).to(motion_rtm.dtype).unsqueeze(-1)
        applied_rtm = motion_rtm * dynamic  # zero RTM (identity) for a static target
        coarse_box = geometry_torch.apply_rtm(prev_box, applied_rtm)

        # Stage II: motion-assisted shape completion. Frame t-1 points move with the target by the
        # applied RTM, join frame t's, and are expressed in the coarse box's canonical frame.
        moved_prev = geometry_torch.apply_rtm_to_points(points[:, :n_prev], prev_box, applied_rtm)
        merged = torch.cat([moved_prev, points[:, n_prev:]], dim=1)
        canonical = geometry_torch.world_to_box(merged, coarse_box)
        # The predicted distances stay valid after the move: a rigid motion of points together
        # with their box keeps every point-to-corner distance.
        refine_rtm = self.refine_head(self.refine_encoder(torch.cat([canonical, box_aware_in], dim=-1), target))
        final_box = geometry_torch.apply_rtm(coarse_box, refine_rtm)

        return TrackerOutput(
            box=box_to_pose(final_box),
            motion_rtm=motion_rtm,
            seg_logits=seg_logits,
            box_aware=box_aware,
            motion_logits=motion_logits,
            prev_pose=box_to_pose(prev_box),
            coarse_pose=box_to_pose(coarse_box),
        )
