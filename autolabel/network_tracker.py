"""A tracker network (M²-Track, M-Vanilla) behind the Tracker protocol of ``autolabel.tracking``.

The network sees each reference box's search region in that box's canonical frame and predicts
the current box there as (x, y, z, yaw); since the reference box is the origin of that frame,
the pose is also the RTM from the reference box, which moves it back into the LiDAR frame.
"""

from __future__ import annotations

import torch

from autolabel.geometry_torch import apply_rtm, points_in_box
from autolabel.model.inputs import ModelInputs, TrackerOutput
from autolabel.search_region import SearchRegionConfig, build_model_inputs
from autolabel.tracking import ProposalBatch, Proposals


def segmentation_agreement(inputs: ModelInputs, output: TrackerOutput) -> torch.Tensor:
    """(B,) Dice overlap in [0, 1] between the predicted box and the segmentation of frame t.

    2 * (target probability inside the box) / (target probability mass + points inside the box),
    over the sampled frame-t points: 1 when the network calls exactly the box's points target,
    low when it sees the target elsewhere or the box holds points it calls background.
    Networks without segmentation (M-Vanilla) get 1 for every sample.
    """
    batch = inputs.points.shape[0]
    if output.seg_logits is None:
        return torch.ones(batch, dtype=torch.float64, device=inputs.points.device)
    n_prev = inputs.n_prev
    valid = inputs.valid[:, n_prev:].to(torch.float32)
    target = torch.softmax(output.seg_logits[:, n_prev:].float(), dim=-1)[..., 1] * valid
    pose = output.box.float()
    box = torch.cat([pose[:, :3], inputs.box_size.float(), pose[:, 3:4]], dim=1)  # (B, 7) canonical
    inside = points_in_box(inputs.points[:, n_prev:], box).to(torch.float32) * valid
    overlap = 2 * (target * inside).sum(dim=1)
    total = target.sum(dim=1) + inside.sum(dim=1)
    return torch.where(total > 0, overlap / total.clamp_min(1e-12), 0.0).to(torch.float64)


class NetworkTracker:
    """Runs ``model`` (ModelInputs -> TrackerOutput) on each proposal's search region, on ``device``.

    Sampling uses ``search_config.seed``, so a proposal gets the same points alone or in a batch.
    """

    def __init__(
        self, model: torch.nn.Module, search_config: SearchRegionConfig, device: str | torch.device = "cpu"
    ) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.search_config = search_config

    def propose(self, batch: ProposalBatch) -> Proposals:
        ref_boxes = batch.ref_boxes.to(self.device, torch.float64)
        inputs = build_model_inputs(batch.ref_points, batch.cur_points, ref_boxes, self.search_config)
        output = self.model(inputs.to(self.device))
        boxes = apply_rtm(ref_boxes, output.box.to(torch.float64))
        return Proposals(boxes=boxes, scores=segmentation_agreement(inputs, output))
