"""One training epoch and one tracking evaluation, as typed free functions (DETR's engine.py split).

``train_one_epoch`` runs the optimiser over a loader of batches with any ``Objective``
(autolabel.train.objective: the supervised criterion, or SEMIM's L_forward + alpha * L_cycle)
on any device, under autocast when given a dtype, and pools its statistics over the ranks of a
distributed run. ``evaluate`` tracks every ground-truth track of some sequences from its first
box with the shared loop ``autolabel.tracking.track`` (the loop the tracker and pseudo-labelling
use) and scores them with One Pass Evaluation.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn
from tqdm import tqdm

from autolabel.data.types import LabelledSequence, Track
from autolabel.errors import InputError
from autolabel.metrics import OPEReport, aggregate, evaluate_predicted_track
from autolabel.network_tracker import NetworkTracker
from autolabel.search_region import SearchRegionConfig
from autolabel.tracking import Tracker, TrackingConfig, TrackRequest, track
from autolabel.train.distributed import DistributedContext, all_reduce
from autolabel.train.objective import Objective

_POSTFIX_EVERY = 10  # steps between progress-bar loss updates (each one syncs the device)


@dataclass(frozen=True)
class EpochStats:
    """One epoch of training, over every rank of a distributed run.

    losses: means of the objective's terms and of "loss" (the value that was back-propagated),
        each weighted by the samples it was a mean over; a term no batch had is absent.
    lr: the learning rate the epoch ran with. seconds: wall time of the slowest rank, data
    loading included. grad_norm: mean global gradient norm before clipping.
    counts: the objective's per-batch counts (``Objective.count_names``), summed.
    """

    epoch: int
    steps: int
    samples: int
    losses: dict[str, float]
    lr: float
    seconds: float
    grad_norm: float = float("nan")
    counts: Mapping[str, int] = field(default_factory=dict)

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0


class _Sums:
    """Running, sample-weighted sums of an epoch, kept on the device (no sync per step)."""

    def __init__(self, device: torch.device, count_names: Sequence[str]) -> None:
        self.device = device
        self.terms: dict[str, torch.Tensor] = {}
        self.term_samples: dict[str, int] = {}
        self.counts = dict.fromkeys(count_names, 0)
        self.grad_norm = torch.zeros((), device=device, dtype=torch.float64)
        self.samples = 0

    def add(self, terms: Mapping[str, torch.Tensor], samples: int, term_samples: Mapping[str, int],
            counts: Mapping[str, int], grad_norm: torch.Tensor) -> None:  # fmt: skip
        for name, value in terms.items():
            weight = term_samples.get(name, samples)
            zero = torch.zeros((), device=self.device, dtype=torch.float64)
            self.terms[name] = self.terms.get(name, zero) + value.detach().to(torch.float64) * weight
            self.term_samples[name] = self.term_samples.get(name, 0) + weight
        for name, value in counts.items():
            self.counts[name] += int(value)
        self.grad_norm += grad_norm.detach().to(torch.float64)
        self.samples += samples


def train_one_epoch(
    model: nn.Module,
    objective: Objective,
    loader: Iterable[Any],
    optimizer: torch.optim.Optimizer,
    device: torch.device,
    scaler: torch.amp.GradScaler,
    epoch: int,
    progress: bool,
    *,
    amp_dtype: torch.dtype | None = None,
    grad_clip_norm: float | None = None,
    max_steps: int | None = None,
    context: DistributedContext | None = None,
) -> EpochStats:
    """Train ``model`` (or its DDP wrapper) on ``objective`` for one pass over ``loader`` (at most ``max_steps``).

    amp_dtype: autocast dtype on ``device`` (None: full precision). scaler: a GradScaler,
    enabled for float16 only (``GradScaler(enabled=False)`` passes straight through).
    grad_clip_norm: the global gradient norm is clipped to it (None: measured, not clipped).
    Raises FloatingPointError on a non-finite loss, or a non-finite gradient norm without
    gradient scaling (with it, the scaler skips such steps), naming the epoch, step and terms.
    """
    model.train()
    lr = float(optimizer.param_groups[0]["lr"])
    batches: Iterable[Any] = loader if max_steps is None else itertools.islice(loader, max_steps)
    total = len(loader) if hasattr(loader, "__len__") else None  # type: ignore[arg-type]
    if total is not None and max_steps is not None:
        total = min(total, max_steps)
    sums = _Sums(device, objective.count_names)
    steps = 0
    start = time.perf_counter()
    where = f"{objective.name} {epoch}"
    bar = tqdm(batches, total=total, disable=not progress, desc=where, unit="batch", leave=False)
    for cpu_batch in bar:
        step = objective(model, objective.to_device(cpu_batch, device), amp_dtype)
        loss = step.terms["loss"]
        if not torch.isfinite(loss):
            values = {name: float(value.detach()) for name, value in step.terms.items()}
            raise FloatingPointError(f"{where} step {steps}: non-finite loss {values}")
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
        # With an infinite bound the gradients are multiplied by exactly 1: measured, unchanged.
        norm = nn.utils.clip_grad_norm_(model.parameters(), grad_clip_norm or float("inf"))
        if not scaler.is_enabled() and not torch.isfinite(norm):
            raise FloatingPointError(f"{where} step {steps}: non-finite gradient norm {float(norm)}")
        scaler.step(optimizer)
        scaler.update()

        sums.add(step.terms, step.samples, step.term_samples, step.counts, norm)
        steps += 1
        if progress and (steps % _POSTFIX_EVERY == 0 or steps == 1):
            rate = sums.samples / max(time.perf_counter() - start, 1e-9)
            bar.set_postfix(loss=f"{float(sums.terms['loss']) / sums.samples:.4f}", samples_s=f"{rate:.1f}")
    bar.close()
    return _reduce_stats(epoch, steps, sums, lr, time.perf_counter() - start, context)


def _reduce_stats(
    epoch: int, steps: int, sums: _Sums, lr: float, seconds: float, context: DistributedContext | None
) -> EpochStats:
    """Pool the per-rank sums and counts; the epoch lasts as long as its slowest rank.

    Every rank takes the same number of steps (the samplers pad the shares to one size) and
    sees the same terms (a term a rank lacks in a batch is a 0-sample entry, see StepTerms).
    """
    names, count_names = sorted(sums.terms), sorted(sums.counts)
    f64 = {"dtype": torch.float64, "device": sums.device}
    values = [sums.terms[name] for name in names]
    values += [torch.tensor(float(sums.term_samples[name]), **f64) for name in names]
    values += [torch.tensor(float(sums.counts[name]), **f64) for name in count_names]
    values += [sums.grad_norm, torch.tensor(float(sums.samples), **f64), torch.tensor(float(steps), **f64)]
    totals = torch.stack(values)
    if context is not None and context.enabled:
        totals = all_reduce(totals, context, "sum")
        seconds = float(all_reduce(torch.tensor(seconds, **f64), context, "max"))
    totals = totals.cpu().tolist()
    k = len(names)
    losses = {name: totals[i] / totals[k + i] for i, name in enumerate(names) if totals[k + i] > 0}
    counts = {name: int(totals[2 * k + i]) for i, name in enumerate(count_names)}
    grad_norm, samples, all_steps = totals[-3:]
    return EpochStats(
        epoch, steps, int(samples), losses, lr, seconds,
        grad_norm=grad_norm / all_steps if all_steps else float("nan"), counts=counts,
    )  # fmt: skip


def tracking_requests(
    sequences: Sequence[LabelledSequence], categories: Sequence[str] | None = None
) -> list[TrackRequest]:
    """One request per ground-truth track of ``categories`` (None: every category).

    Each starts from the track's first labelled box and runs over its labelled span.
    """
    requests = [
        TrackRequest(
            sequence=labelled.sequence,
            track_id=t.track_id,
            category=t.category,
            first_frame=int(t.frames[0]),
            first_box=t.boxes[0],
            last_frame=int(t.frames[-1]),
        )
        for labelled in sequences
        for t in labelled.tracks
        if len(t) and (categories is None or t.category in categories)
    ]
    if not requests:
        names = ", ".join(labelled.sequence.name for labelled in sequences) or "no sequences"
        wanted = " / ".join(categories) if categories is not None else "any category"
        raise InputError(None, f"no ground-truth tracks of {wanted} to evaluate in {names}")
    return requests


def evaluate_tracker(
    tracker: Tracker,
    sequences: Sequence[LabelledSequence],
    categories: Sequence[str] | None = None,
    tracking_config: TrackingConfig | None = None,
    progress: bool = False,
) -> OPEReport:
    """Track every ground-truth track of ``sequences`` with ``tracker``; OPE against the ground truth."""
    requests = tracking_requests(sequences, categories)
    predicted = track(requests, tracker, tracking_config or TrackingConfig(), progress=progress)
    return score_predictions(sequences, requests, predicted)


def score_predictions(
    sequences: Sequence[LabelledSequence], requests: Sequence[TrackRequest], predicted: Sequence[Track]
) -> OPEReport:
    """OPE of ``predicted`` (one Track per request, as ``track`` returns them) against the ground truth."""
    truth = {
        (id(labelled.sequence), t.track_id): (labelled.sequence.name, t)
        for labelled in sequences
        for t in labelled.tracks
    }
    evaluations = []
    for request, prediction in zip(requests, predicted, strict=True):
        name, gt = truth[(id(request.sequence), request.track_id)]
        evaluations.append(evaluate_predicted_track(gt, prediction, sequence=name))
    return aggregate(evaluations)


def evaluate(
    model: nn.Module,
    sequences: Sequence[LabelledSequence],
    search_config: SearchRegionConfig,
    device: str | torch.device = "cpu",
    categories: Sequence[str] | None = None,
    tracking_config: TrackingConfig | None = None,
    progress: bool = False,
) -> OPEReport:
    """OPE Success / Precision of ``model`` (not a DDP wrapper) tracking ``sequences``.

    search_config: the region the model was trained on (``points_per_frame`` points per frame).
    The model runs in eval mode and gets its previous mode back afterwards.
    """
    was_training = model.training
    try:
        tracker = NetworkTracker(model, search_config, device)
        return evaluate_tracker(tracker, sequences, categories, tracking_config, progress)
    finally:
        model.train(was_training)
