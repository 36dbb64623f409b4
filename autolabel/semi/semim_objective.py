"""SEMIM's loss and one epoch of mixed training (eq. loss_total).

    L_semi = L_forward + alpha * mean L_cycle

L_forward is eq. (loss_forward): the supervised criterion (eq. loss_full) averaged over the
batch's labelled pairs, plus lambda times its average over the batch's pseudo-labelled pairs
(``per_set_weights``). Each set is averaged on its own, as in the paper: at a low label ratio
the few labelled pairs of a batch keep their full weight instead of being outnumbered by
pseudo-labelled ones (averaged over the whole batch, 1 labelled pair in 20 would weigh 1/20).
L_cycle (autolabel.semi.cycle_loss) is averaged over the batch's cycle samples, the
unlabelled pairs that delete-cut-paste left alone: the training pass's prediction for them is
the forward half, and the backward half runs with BatchNorm's running statistics (see
autolabel.semi.cycle_loss). The gradient norm is clipped before every step.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable
from dataclasses import dataclass, replace

import torch
from torch import nn
from tqdm import tqdm

from autolabel.model.loss import TrackingCriterion
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.cycle_loss import batch_norm_frozen, cycle_consistency
from autolabel.semi.mixed_dataset import MixedBatch
from autolabel.train.engine import EpochStats, float32_output

_POSTFIX_EVERY = 10  # steps between progress-bar updates (each one syncs the device)
MIN_CYCLE_SAMPLES = 1
"""A batch with fewer cycle samples adds no cycle term."""


@dataclass(frozen=True)
class MixedEpochStats(EpochStats):
    """EpochStats plus SEMIM's numbers.

    losses: as EpochStats ("loss" is L_semi, "forward" L_forward), and "cycle": the mean
        L_cycle over the epoch's cycle samples (absent when none had a cycle term).
    grad_norm: mean global gradient norm before clipping. cycle_samples / augmented_samples /
        unlabelled_samples: how many samples entered the cycle loss / were delete-cut-pasted /
        were pseudo-labelled.
    """

    grad_norm: float = float("nan")
    cycle_samples: int = 0
    augmented_samples: int = 0
    unlabelled_samples: int = 0


def per_set_weights(weight: torch.Tensor, unlabelled: torch.Tensor) -> torch.Tensor:
    """(B,) sample weights (1 or lambda), (B,) bool -> (B,) weights w' with sum_i w'_i L_i / B equal to
    mean over labelled L_i + lambda * mean over pseudo-labelled L_i (a set absent from the batch adds 0)."""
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
    with torch.autocast(device_type, **autocast):
        output = network(batch.inputs)
    targets = replace(batch.targets, weight=per_set_weights(batch.targets.weight, batch.unlabelled))
    terms = criterion(float32_output(output), targets, batch.inputs.valid)
    terms["forward"] = terms["loss"]
    if cycle_weight > 0 and len(batch.cycle_start_points) >= MIN_CYCLE_SAMPLES:
        generator = torch.Generator().manual_seed(batch.cycle_seed)
        forward_pose = output.box[batch.cycle].float()  # the samples' forward tracking, made on the whole batch
        with torch.autocast(device_type, **autocast), batch_norm_frozen(network):
            cycle = cycle_consistency(
                network, batch.cycle_start_points, batch.cycle_other_points, batch.cycle_start_boxes,
                search, generator, delta=criterion.config.huber_delta, forward_pose=forward_pose,
            )  # fmt: skip
        terms["cycle"] = cycle.loss.float()
        terms["loss"] = terms["forward"] + cycle_weight * terms["cycle"]
    return terms


def train_mixed_epoch(
    model: nn.Module,
    criterion: TrackingCriterion,
    loader: Iterable[MixedBatch],
    optimizer: torch.optim.Optimizer,
    device: torch.device,
    scaler: torch.amp.GradScaler,
    epoch: int,
    progress: bool,
    *,
    cycle_weight: float,
    search: SearchRegionConfig,
    amp_dtype: torch.dtype | None = None,
    grad_clip_norm: float | None = 1.0,
    max_steps: int | None = None,
) -> MixedEpochStats:
    """Train ``model`` on L_semi for one pass over ``loader`` (at most ``max_steps`` batches).

    Raises FloatingPointError on a non-finite loss, or a non-finite gradient norm without
    gradient scaling (with it, the scaler skips such steps), naming the epoch and step.
    """
    model.train()
    lr = float(optimizer.param_groups[0]["lr"])
    batches = loader if max_steps is None else itertools.islice(loader, max_steps)
    total = len(loader) if hasattr(loader, "__len__") else None  # type: ignore[arg-type]
    if total is not None and max_steps is not None:
        total = min(total, max_steps)
    sums: dict[str, torch.Tensor] = {}  # on the device: no sync per step beyond the finiteness checks
    counts = {"samples": 0, "cycle": 0, "augmented": 0, "unlabelled": 0}
    norm_sum = torch.zeros((), device=device)
    steps = 0
    start = time.perf_counter()
    bar = tqdm(batches, total=total, disable=not progress, desc=f"mixed epoch {epoch}", unit="batch", leave=False)
    for cpu_batch in bar:
        batch = cpu_batch.to(device)
        terms = semim_loss(model, criterion, batch, cycle_weight, search, amp_dtype)
        loss = terms["loss"]
        if not torch.isfinite(loss):
            values = {name: float(value.detach()) for name, value in terms.items()}
            raise FloatingPointError(f"mixed epoch {epoch} step {steps}: non-finite loss {values}")
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
        norm = nn.utils.clip_grad_norm_(model.parameters(), grad_clip_norm or float("inf"))
        if not scaler.is_enabled() and not torch.isfinite(norm):
            raise FloatingPointError(f"mixed epoch {epoch} step {steps}: non-finite gradient norm {float(norm)}")
        scaler.step(optimizer)
        scaler.update()

        size, n_cycle = cpu_batch.inputs.points.shape[0], len(cpu_batch.cycle_start_points)
        for name, value in terms.items():
            weight = n_cycle if name == "cycle" else size  # the cycle is a mean over its samples
            sums[name] = sums.get(name, torch.zeros((), device=device)) + value.detach().float() * weight
        counts["samples"] += size
        counts["cycle"] += n_cycle if "cycle" in terms else 0
        counts["augmented"] += int(cpu_batch.augmented.sum())
        counts["unlabelled"] += int(cpu_batch.unlabelled.sum())
        norm_sum += norm.detach().float()
        steps += 1
        if progress and (steps % _POSTFIX_EVERY == 0 or steps == 1):
            bar.set_postfix(loss=f"{float(sums['loss']) / counts['samples']:.4f}")
    bar.close()
    losses = {
        name: float(value) / (counts["cycle"] if name == "cycle" else counts["samples"])
        for name, value in sums.items()
        if (counts["cycle"] if name == "cycle" else counts["samples"]) > 0
    }
    return MixedEpochStats(
        epoch=epoch, steps=steps, samples=counts["samples"], losses=losses, lr=lr,
        seconds=time.perf_counter() - start,
        grad_norm=float(norm_sum) / steps if steps else float("nan"),
        cycle_samples=counts["cycle"], augmented_samples=counts["augmented"],
        unlabelled_samples=counts["unlabelled"],
    )  # fmt: skip
