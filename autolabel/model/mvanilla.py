"""M-Vanilla (section 3.6): the proof-of-concept motion-centric tracker.

Like M²-Track's stage I but on every point of the search region (no segmentation) and without
the motion classification: a mini-PointNet over the 14-channel spatial-temporal, box-aware
point cloud regresses one RTM, which moves the reference box to frame t. The box size stays
that of the reference box (the tracker carries the first frame's size along).
"""

from __future__ import annotations

from torch import nn

from autolabel import geometry_torch
from autolabel.model.config import ModelConfig
from autolabel.model.inputs import ModelInputs, TrackerOutput
from autolabel.model.m2track import INPUT_CHANNELS, box_to_pose, reference_box, regression_head
from autolabel.model.pointnet import PointNetEncoder, pooling_mask


class MVanilla(nn.Module):
    """``forward(ModelInputs) -> TrackerOutput`` with ``box`` and ``motion_rtm`` only.

    ``motion_rtm`` is relative to the reference box (there is no refined previous box), so the
    final pose equals it; the loss therefore supervises ``box`` against the frame t pose.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = PointNetEncoder(
            INPUT_CHANNELS, config.encoder_point_widths, config.encoder_global_widths
        )
        self.motion_head = regression_head(self.encoder.out_channels, config.head_hidden_widths, 4)

    def forward(self, inputs: ModelInputs) -> TrackerOutput:
        embedding = self.encoder(inputs.features(), pooling_mask(None, inputs.valid))  # (B, D)
        motion_rtm = self.motion_head(embedding)  # (B, 4)
        box = geometry_torch.apply_rtm(reference_box(inputs.box_size), motion_rtm)
        return TrackerOutput(box=box_to_pose(box), motion_rtm=motion_rtm)
