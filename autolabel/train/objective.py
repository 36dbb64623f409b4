"""What one training step minimises: the pluggable loss of the shared epoch loop.

``autolabel.train.engine.train_one_epoch`` runs any ``Objective``: it moves a batch to the
device, calls the objective for the terms of that batch and back-propagates ``terms["loss"]``.
The supervised objective is the tracking criterion (eq. loss_full) on ``(ModelInputs,
TrainingTargets)`` batches; SEMIM's L_forward + alpha * L_cycle on MixedBatches is another
(``autolabel.semi.semim_objective``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import torch
from torch import nn

from autolabel.model.inputs import ModelInputs, TrackerOutput, TrainingTargets
from autolabel.model.loss import TrackingCriterion

SupervisedBatch = tuple[ModelInputs, TrainingTargets]


@dataclass(frozen=True)
class StepTerms:
    """The loss of one batch of ``samples`` samples.

    terms: scalar tensors; "loss" is the one back-propagated, the others are logged.
    term_samples: how many samples a term is a mean over when it is not ``samples`` (the epoch
        mean weights each batch's value by it; 0 leaves the batch out of that term's mean).
    counts: per-batch numbers the epoch sums (e.g. how many samples were pseudo-labelled).
    """

    terms: dict[str, torch.Tensor]
    samples: int
    term_samples: Mapping[str, int] = field(default_factory=dict)
    counts: Mapping[str, int] = field(default_factory=dict)


class Objective(Protocol):
    """A training loss over batches of one kind.

    name: how logs and errors call an epoch of it ("epoch", "mixed epoch").
    criterion: the tracking criterion inside it (a zero weight tells DDP of unused parameters).
    count_names: the keys of ``StepTerms.counts`` it reports every step (also with a 0).
    """

    name: str
    criterion: TrackingCriterion
    count_names: tuple[str, ...]

    def to_device(self, batch: Any, device: torch.device) -> Any:
        """The batch, as the objective takes it, on ``device``."""
        ...

    def __call__(self, network: nn.Module, batch: Any, amp_dtype: torch.dtype | None) -> StepTerms:
        """The terms of ``batch`` (already on the network's device) under autocast ``amp_dtype``."""
        ...


def float32_output(output: TrackerOutput) -> TrackerOutput:
    """The loss is computed in float32 whatever the autocast dtype of the network was."""
    values = {f.name: getattr(output, f.name) for f in fields(output)}
    return TrackerOutput(**{k: v.float() if isinstance(v, torch.Tensor) else v for k, v in values.items()})


def forward(network: nn.Module, inputs: ModelInputs, amp_dtype: torch.dtype | None) -> TrackerOutput:
    """The network's output for ``inputs`` under autocast ``amp_dtype`` (None: full precision)."""
    device_type = inputs.points.device.type
    with torch.autocast(device_type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
        return network(inputs)


@dataclass(frozen=True)
class SupervisedObjective:
    """Supervised tracking: the criterion's weighted sum (eq. loss_full) on labelled pairs."""

    criterion: TrackingCriterion
    name: str = "epoch"
    count_names: tuple[str, ...] = ()

    def to_device(self, batch: SupervisedBatch, device: torch.device) -> SupervisedBatch:
        inputs, targets = batch
        return inputs.to(device), targets.to(device)

    def __call__(self, network: nn.Module, batch: SupervisedBatch, amp_dtype: torch.dtype | None) -> StepTerms:
        inputs, targets = batch
        output = forward(network, inputs, amp_dtype)
        terms = self.criterion(float32_output(output), targets, inputs.valid)
        return StepTerms(terms, samples=int(inputs.points.shape[0]))
