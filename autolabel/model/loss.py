"""The training criterion of eq. (loss_full), for M²-Track and M-Vanilla, on any device.

    L = l1 L_seg + l2 L_motion_cls + l3 L_box_aware + l4 (L_motion + L_prev + L_coarse + L_box)

Regressions are Huber losses on pose differences (dx, dy, dz, dyaw) in the reference box's
frame, dyaw wrapped into [-pi, pi) so that a prediction of yaw pi - e for a target of -pi + e
costs 2e, not 2 pi - 2e. Each term is first reduced per sample, then averaged over the batch
with ``TrainingTargets.weight``: ``sum_i w_i L_i / B``, so pseudo-labelled pairs with weight
lambda contribute lambda times as much as labelled ones (SEMIM), whatever the batch mix.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from autolabel import geometry_torch
from autolabel.model.config import LossConfig
from autolabel.model.inputs import TrackerOutput, TrainingTargets

# Term name -> which lambda of the paper weights it.
_TERM_WEIGHT = {
    "seg": "seg_weight",
    "motion_cls": "motion_cls_weight",
    "box_aware": "box_aware_weight",
    "motion": "regression_weight",
    "prev": "regression_weight",
    "coarse": "regression_weight",
    "box": "regression_weight",
}


class TrackingCriterion(nn.Module):
    """``forward(output, targets, valid) -> dict`` of unweighted per-term losses plus "loss".

    Terms (scalars, present only when the model predicts the quantity): "seg", "motion_cls",
    "box_aware", "motion" (RTM t-1 -> t), "prev" (refined t-1 box), "coarse" (stage I box),
    "box" (final box). "loss" is ``sum(weight_dict[name] * term)``, the value to back-propagate;
    log the unweighted terms, as DETR's SetCriterion does.
    """

    def __init__(self, config: LossConfig) -> None:
        super().__init__()
        self.config = config
        self.weight_dict = {name: float(getattr(config, attr)) for name, attr in _TERM_WEIGHT.items()}

    def forward(
        self, output: TrackerOutput, targets: TrainingTargets, valid: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """valid: (B, P) bool ModelInputs.valid; padding points are left out of the per-point terms."""
        weight = targets.weight
        per_sample: dict[str, torch.Tensor] = {}
        if output.seg_logits is not None:
            point_mask = _point_mask(valid, output.seg_logits)
            per_sample["seg"] = self._segmentation(output.seg_logits, targets.seg_label, point_mask)
        if output.box_aware is not None:
            point_mask = _point_mask(valid, output.box_aware)
            if self.config.box_aware_points == "target":
                point_mask = point_mask * (targets.seg_label == 1).to(point_mask.dtype)
            huber = F.huber_loss(
                output.box_aware, targets.box_aware, reduction="none", delta=self.config.huber_delta
            ).mean(dim=-1)
            per_sample["box_aware"] = _masked_mean(huber, point_mask)
        if output.motion_logits is not None:
            per_sample["motion_cls"] = F.cross_entropy(
                output.motion_logits, targets.dynamic, reduction="none"
            )
        if output.prev_pose is not None:
            # motion_rtm starts from the refined previous box, whose target is the t-1 ground
            # truth, so its target is the ground-truth t-1 -> t motion. It is supervised for static
            # samples too (target ~0; the official code counts dynamic ones only), so the RTM head
            # learns whatever the static/dynamic switch decides. M-Vanilla has no refined box: its
            # RTM starts from the reference box and is its output box, supervised below.
            per_sample["motion"] = self._pose_huber(output.motion_rtm, targets.motion_rtm)
            per_sample["prev"] = self._pose_huber(output.prev_pose, targets.prev_pose)
        if output.coarse_pose is not None:
            per_sample["coarse"] = self._pose_huber(output.coarse_pose, targets.cur_pose)
        per_sample["box"] = self._pose_huber(output.box, targets.cur_pose)

        terms = {name: (value * weight).sum() / weight.numel() for name, value in per_sample.items()}
        terms["loss"] = sum(self.weight_dict[name] * value for name, value in terms.items())
        return terms

    def _segmentation(self, logits: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, P, 2) logits, (B, P) labels, (B, P) mask -> (B,) class-weighted cross-entropy."""
        class_weights = torch.tensor(self.config.seg_class_weights, dtype=logits.dtype, device=logits.device)
        batch, points, _ = logits.shape
        ce = F.cross_entropy(logits.reshape(batch * points, 2), labels.reshape(-1), reduction="none")
        point_weights = class_weights[labels] * mask
        # Normalised by the weights' sum per sample, like torch's weighted "mean" reduction.
        return (ce.reshape(batch, points) * point_weights).sum(dim=1) / point_weights.sum(dim=1).clamp_min(
            1e-6
        )

    def _pose_huber(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """(B, 4) poses or RTMs -> (B,) Huber of (dx, dy, dz, wrapped dyaw), mean over the 4."""
        error = torch.cat(
            [pred[:, :3] - target[:, :3], geometry_torch.wrap_angle(pred[:, 3:4] - target[:, 3:4])], dim=1
        )
        return F.huber_loss(
            error, torch.zeros_like(error), reduction="none", delta=self.config.huber_delta
        ).mean(dim=1)


def _point_mask(valid: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
    """(B, P) float mask of the points that count; every point when ``valid`` is None."""
    if valid is None:
        return like.new_ones(like.shape[:2])
    return valid.to(like.dtype)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, P) values, (B, P) float mask -> (B,) mean over the masked points (0 where there are none)."""
    return (values * mask).sum(dim=1) / mask.sum(dim=1).clamp_min(1.0)
