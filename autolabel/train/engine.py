"""One training epoch and one tracking evaluation, as typed free functions (DETR's engine.py split).

``train_one_epoch`` runs the optimiser over a loader of ``(ModelInputs, TrainingTargets)``
batches (``autolabel.train.dataset.PairCollator``) on any device, under autocast when given a
dtype. ``evaluate`` tracks every ground-truth track of some sequences from its first box with
the shared loop ``autolabel.tracking.track`` (the loop the tracker and pseudo-labelling use) and
scores them with One Pass Evaluation.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields

import torch
from torch import nn
from tqdm import tqdm

from autolabel.data.types import LabelledSequence, Track
from autolabel.errors import InputError
from autolabel.metrics import OPEReport, aggregate, evaluate_predicted_track
from autolabel.model.inputs import ModelInputs, TrackerOutput, TrainingTargets
from autolabel.model.loss import TrackingCriterion
from autolabel.network_tracker import NetworkTracker
from autolabel.search_region import SearchRegionConfig
from autolabel.tracking import Tracker, TrackingConfig, TrackRequest, track
from autolabel.train.distributed import DistributedContext, all_reduce

Batch = tuple[ModelInputs, TrainingTargets]
_POSTFIX_EVERY = 10  # steps between progress-bar loss updates (each one syncs the device)


@dataclass(frozen=True)
class EpochStats:
    """One epoch of training, over every rank of a distributed run.

    losses: sample-weighted means of the criterion's unweighted terms and of "loss" (the
        weighted sum that was back-propagated). lr: the learning rate the epoch ran with.
    seconds: wall time of the epoch, data loading included.
    """

    epoch: int
    steps: int
    samples: int
    losses: dict[str, float]
    lr: float
    seconds: float

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0


def float32_output(output: TrackerOutput) -> TrackerOutput:
    """The loss is computed in float32 whatever the autocast dtype of the network was."""
    values = {f.name: getattr(output, f.name) for f in fields(output)}
    return TrackerOutput(**{k: v.float() if isinstance(v, torch.Tensor) else v for k, v in values.items()})


def train_one_epoch(
    model: nn.Module,
    criterion: TrackingCriterion,
    loader: Iterable[Batch],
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
    """Train ``model`` for one pass over ``loader`` (at most ``max_steps`` batches).

    amp_dtype: autocast dtype on ``device`` (None: full precision). scaler: a GradScaler,
    enabled for float16 only (``GradScaler(enabled=False)`` passes straight through).
    Raises FloatingPointError on a non-finite loss, naming the epoch, step and terms.
    """
    model.train()
    lr = float(optimizer.param_groups[0]["lr"])
    batches: Iterable[Batch] = loader if max_steps is None else itertools.islice(loader, max_steps)
    total = len(loader) if hasattr(loader, "__len__") else None  # type: ignore[arg-type]
    if total is not None and max_steps is not None:
        total = min(total, max_steps)
    sums: dict[str, torch.Tensor] = {}
    samples = steps = 0
    start = time.perf_counter()
    bar = tqdm(batches, total=total, disable=not progress, desc=f"epoch {epoch}", unit="batch", leave=False)
    for inputs, targets in bar:
        inputs, targets = inputs.to(device), targets.to(device)
        with torch.autocast(device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
            output = model(inputs)
        terms = criterion(float32_output(output), targets, inputs.valid)
        loss = terms["loss"]
        if not torch.isfinite(loss):
            values = {name: float(value.detach()) for name, value in terms.items()}
            raise FloatingPointError(f"epoch {epoch} step {steps}: non-finite loss {values}")
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        if grad_clip_norm is not None:
            scaler.unscale_(optimizer)
            nn.utils.clip_grad_norm_(model.parameters(), grad_clip_norm)
        scaler.step(optimizer)
        scaler.update()

        batch = inputs.points.shape[0]
        for name, value in terms.items():
            sums[name] = sums.get(name, torch.zeros((), device=device)) + value.detach() * batch
        samples += batch
        steps += 1
        if progress and (steps % _POSTFIX_EVERY == 0 or steps == 1):
            rate = samples / max(time.perf_counter() - start, 1e-9)
            bar.set_postfix(loss=f"{float(sums['loss']) / samples:.4f}", samples_s=f"{rate:.1f}")
    bar.close()
    return _reduce_stats(epoch, steps, samples, sums, lr, time.perf_counter() - start, context, device)


def _reduce_stats(
    epoch: int,
    steps: int,
    samples: int,
    sums: dict[str, torch.Tensor],
    lr: float,
    seconds: float,
    context: DistributedContext | None,
    device: torch.device,
) -> EpochStats:
    """Pool the per-rank loss sums and sample counts; the epoch lasts as long as its slowest rank.

    Every rank takes the same number of steps (DistributedSampler pads the shares to one size).
    """
    names = sorted(sums)
    f64 = {"dtype": torch.float64, "device": device}
    totals = torch.stack([sums[name].to(torch.float64) for name in names] + [torch.tensor(samples, **f64)])
    if context is not None and context.enabled:
        totals = all_reduce(totals, context, "sum")
        seconds = float(all_reduce(torch.tensor(seconds, **f64), context, "max"))
    totals = totals.cpu()
    count = float(totals[-1])
    losses = {name: float(totals[i]) / count if count else float("nan") for i, name in enumerate(names)}
    return EpochStats(epoch, steps, int(count), losses, lr, seconds)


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
