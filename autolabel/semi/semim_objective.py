"""SEMIM's loss, the objective of the mixed stage (eq. loss_total).

    L_semi = L_forward + alpha * mean L_cycle

L_forward is eq. (loss_forward): the supervised criterion (eq. loss_full) averaged over the
batch's labelled pairs, plus lambda times its average over the batch's pseudo-labelled pairs
(``per_set_weights``). Each set is averaged on its own, as in the paper: at a low label ratio
the few labelled pairs of a batch keep their full weight instead of being outnumbered by
pseudo-labelled ones (averaged over the whole batch, 1 labelled pair in 20 would weigh 1/20).
With ``SemimConfig.pseudo_weighting = "confidence"`` a pseudo pair's weight is lambda times
its boxes' confidence (``mixed_dataset.pair_confidence``), and the pseudo pairs' average stays
a plain mean over their count, not over their weights: a batch of doubtful pseudo boxes adds
less to L_forward instead of being scaled back up to lambda, and a box scored 0 adds no
gradient at all.
L_cycle (autolabel.semi.cycle_loss) is averaged over the batch's cycle samples, the
unlabelled pairs that delete-cut-paste left alone: the training pass's prediction for them is
the forward half, and the backward half runs with BatchNorm's running statistics (see
autolabel.semi.cycle_loss). ``SemimObjective`` plugs it into the shared epoch loop
(autolabel.train.engine.train_one_epoch), which clips the gradient norm before every step.
Under DDP the training pass goes through the wrapper; the cycle's backward half runs on the
wrapped network itself, so that DDP sees one forward per backward and reduces the sum of both
halves' gradients once.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn

from autolabel.model.loss import TrackingCriterion
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.cycle_loss import batch_norm_frozen, cycle_consistency
from autolabel.semi.mixed_dataset import MixedBatch
from autolabel.train.distributed import unwrap_model
from autolabel.train.objective import StepTerms, float32_output, forward

MIN_CYCLE_SAMPLES = 1
"""A batch with fewer cycle samples adds no cycle term."""


def per_set_weights(weight: torch.Tensor, unlabelled: torch.Tensor) -> torch.Tensor:
    """(B,) sample weights w (1 labelled; lambda, or lambda x confidence, pseudo-labelled), (B,) bool ->
    (B,) weights w' with sum_i w'_i L_i / B equal to mean over labelled w_i L_i + mean over
    pseudo-labelled w_i L_i (a set absent from the batch adds 0)."""
    batch = weight.numel()
    n_unlabelled = unlabelled.sum()
    n_labelled = batch - n_unlabelled
    scale = torch.where(unlabelled, batch / n_unlabelled.clamp_min(1), batch / n_labelled.clamp_min(1))
    return weight * scale.to(weight.dtype)


def semim_loss(
    network: nn.Module,
    criterion: TrackingCriterion,
    batch: MixedBatch,
    cycle_weight: float,
    search: SearchRegionConfig,
    amp_dtype: torch.dtype | None = None,
) -> dict[str, torch.Tensor]:
    """The criterion's terms for ``batch`` (already on the network's device), plus SEMIM's.

    -> "forward" (L_forward, the criterion's "loss"), "cycle" (mean L_cycle of the cycle
    samples; only when ``cycle_weight`` > 0 and the batch holds MIN_CYCLE_SAMPLES of them) and
    "loss" = forward + cycle_weight * cycle, the value to back-propagate.
    search: the search region the network is trained on (the cycle cuts its regions with it).
    """
    device_type = batch.inputs.points.device.type
    autocast = {"dtype": amp_dtype or torch.float32, "enabled": amp_dtype is not None}
    output = forward(network, batch.inputs, amp_dtype)
    targets = replace(batch.targets, weight=per_set_weights(batch.targets.weight, batch.unlabelled))
    terms = criterion(float32_output(output), targets, batch.inputs.valid)
    terms["forward"] = terms["loss"]
    if cycle_weight > 0 and len(batch.cycle_start_points) >= MIN_CYCLE_SAMPLES:
        generator = torch.Generator().manual_seed(batch.cycle_seed)
        forward_pose = output.box[batch.cycle].float()  # the samples' forward tracking, made on the whole batch
        inner = unwrap_model(network)  # not a second DDP forward before the one backward
        with torch.autocast(device_type, **autocast), batch_norm_frozen(inner):
            cycle = cycle_consistency(
                inner, batch.cycle_start_points, batch.cycle_other_points, batch.cycle_start_boxes,
                search, generator, delta=criterion.config.huber_delta, forward_pose=forward_pose,
            )  # fmt: skip
        terms["cycle"] = cycle.loss.float()
        terms["loss"] = terms["forward"] + cycle_weight * terms["cycle"]
    return terms


COUNT_NAMES: tuple[str, ...] = ("cycle_samples", "augmented_samples", "unlabelled_samples")


@dataclass(frozen=True)
class SemimObjective:
    """L_semi on MixedBatches for the shared epoch loop.

    Besides the terms of ``semim_loss`` a step counts its cycle samples (those that entered
    L_cycle, whose mean "cycle" is over them), delete-cut-paste samples and pseudo-labelled ones.
    """

    criterion: TrackingCriterion
    cycle_weight: float
    search: SearchRegionConfig
    name: str = "mixed epoch"
    count_names: tuple[str, ...] = COUNT_NAMES

    def to_device(self, batch: MixedBatch, device: torch.device) -> MixedBatch:
        return batch.to(device)

    def __call__(self, network: nn.Module, batch: MixedBatch, amp_dtype: torch.dtype | None) -> StepTerms:
        terms = semim_loss(network, self.criterion, batch, self.cycle_weight, self.search, amp_dtype)
        n_cycle = len(batch.cycle_start_points) if "cycle" in terms else 0
        if "cycle" not in terms:  # a 0-sample entry: every rank of a DDP run pools the same terms
            terms = {**terms, "cycle": torch.zeros((), device=terms["loss"].device)}
        counts = {
            "cycle_samples": n_cycle,
            "augmented_samples": int(batch.augmented.sum()),
            "unlabelled_samples": int(batch.unlabelled.sum()),
        }
        return StepTerms(terms, int(batch.inputs.points.shape[0]), {"cycle": n_cycle}, counts)
