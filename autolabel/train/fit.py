"""The one fit routine of every training stage: resume, run the epochs, log, checkpoint, under DDP.

Supervised training (autolabel.train.trainer) and SEMIM's mixed stage (autolabel.semi.mixed_training)
each build their data and an ``Objective``, then call ``fit`` inside a ``training_session``.
The same code runs alone or as one rank of a torchrun job (autolabel.train.distributed): the
model is wrapped in DDP when the world is larger than one, every rank steps through the same
number of batches, and only rank 0 shows progress, writes the CSV log and writes the checkpoint.
"""

from __future__ import annotations

import contextlib
import csv
import logging
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from autolabel.atomic_file import atomic_writer
from autolabel.data.types import LabelledSequence
from autolabel.errors import InputError
from autolabel.metrics import OPEReport
from autolabel.model.build import build_model
from autolabel.model.config import ModelConfig
from autolabel.train.checkpoint import TrainingData, load_checkpoint, restore_training_state, save_checkpoint
from autolabel.train.config import TrainConfig
from autolabel.train.distributed import (
    DistributedContext,
    barrier,
    init_distributed,
    shutdown_distributed,
    unwrap_model,
    wrap_model,
)
from autolabel.train.engine import EpochStats, evaluate, train_one_epoch
from autolabel.train.objective import Objective
from autolabel.train.precision import autocast_dtype, deterministic_mode

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    """checkpoint / log: where rank 0 wrote them. epochs: the epochs this call ran; history: the
    log rows of every epoch, resumed ones included. model: the trained network (no DDP wrapper).
    provenance: what the checkpoint records beyond its data (None for supervised training)."""

    checkpoint: Path
    log: Path
    epochs: tuple[EpochStats, ...]
    history: tuple[dict[str, float], ...]
    model: nn.Module
    data: TrainingData
    validation: OPEReport | None
    provenance: Mapping[str, Any] | None = None


class Reshuffled(Protocol):
    """A sampler or dataset whose order / draws follow the epoch (``set_epoch`` before each)."""

    def set_epoch(self, epoch: int) -> None: ...


@dataclass(frozen=True)
class Batches:
    """A stage's training data: the loader, and what reshuffles it each epoch (its sampler, dataset)."""

    loader: Iterable[Any]
    reshuffled: Sequence[Reshuffled]

    def set_epoch(self, epoch: int) -> None:
        for item in self.reshuffled:
            item.set_epoch(epoch)


@contextlib.contextmanager
def training_session(config: TrainConfig) -> Iterator[DistributedContext]:
    """Join torchrun's process group (if any), set the CPU threads and deterministic kernels; undo all."""
    already_joined = dist.is_initialized()
    context = init_distributed(config.device)
    threads = torch.get_num_threads()
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    try:
        with deterministic_mode(config.deterministic):
            yield context
    finally:
        torch.set_num_threads(threads)
        if not already_joined:
            shutdown_distributed(context)


def new_model(model_config: ModelConfig, seed: int, device: torch.device) -> nn.Module:
    """A freshly initialised network; ``seed`` fixes its initial weights."""
    torch.manual_seed(seed)
    return build_model(model_config).to(device)


def write_log(path: Path, history: Sequence[dict[str, float]], columns: Sequence[str]) -> None:
    """Rewrite the whole CSV log from ``history`` (temporary file + rename: never half a log)."""
    with atomic_writer(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(history)


def log_row(stats: EpochStats, report: OPEReport | None, columns: Sequence[str]) -> dict[str, float]:
    """An epoch's log row: its loss terms, rate and counts, the gradient norm if ``columns`` has one."""
    row: dict[str, float] = {"epoch": stats.epoch, **stats.losses}
    row.update(lr=stats.lr, steps=stats.steps, samples=stats.samples, seconds=stats.seconds)
    row["samples_per_s"] = stats.samples_per_s
    extras = {"grad_norm": stats.grad_norm, **stats.counts}
    row.update({name: value for name, value in extras.items() if name in columns})
    if report is not None:
        row.update(val_success=report.mean.success, val_precision=report.mean.precision)
    return row


@dataclass
class _Run:
    """What a run trains and records: the network, its optimiser state and the log so far."""

    model: nn.Module
    model_config: ModelConfig
    config: TrainConfig
    data: TrainingData
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler
    provenance: Mapping[str, Any] | None
    history: list[dict[str, float]]

    def save(self, out: Path, epoch: int) -> None:
        metrics = {k: v for k, v in (self.history[-1] if self.history else {}).items() if k != "epoch"}
        save_checkpoint(
            out, self.model, self.model_config, self.config, epoch=epoch, data=self.data, metrics=metrics,
            history=self.history, optimizer=self.optimizer, scheduler=self.scheduler, scaler=self.scaler,
            provenance=self.provenance,
        )  # fmt: skip

    def resume(self, path: Path) -> int:
        """Load weights, optimiser, scheduler and log from ``path``; -> the first epoch to run."""
        loaded = load_checkpoint(path, device=next(self.model.parameters()).device)
        if loaded.model_config != self.model_config:
            raise InputError(path, "the checkpoint's model config differs from the requested one")
        if loaded.meta.data.fingerprint != self.data.fingerprint:
            logger.warning("%s: resuming on other training pairs than the checkpoint's", path)
        self.model.load_state_dict(loaded.model.state_dict())
        restore_training_state(loaded.meta, self.optimizer, self.scheduler, self.scaler)
        self.history = [dict(row) for row in loaded.meta.history]
        return loaded.meta.epoch + 1


def fit(
    model: nn.Module,
    objective: Objective,
    batches: Batches,
    *,
    model_config: ModelConfig,
    config: TrainConfig,
    data: TrainingData,
    context: DistributedContext,
    out: Path,
    log_path: Path,
    log_columns: Sequence[str],
    resume: Path | None = None,
    val_sequences: Sequence[LabelledSequence] | None = None,
    categories: Sequence[str] | None = None,
    provenance: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train ``model`` (its initial weights, on ``context.device``) on ``objective`` up to ``config.epochs``.

    resume: a checkpoint of the same model config whose weights, optimiser, scheduler and log
    continue at its epoch + 1. out: rewritten every ``checkpoint_every`` epochs and after the
    last; log_path: the CSV log (``log_columns``), rewritten every epoch. val_sequences: tracked
    after each epoch (rank 0), their OPE Success / Precision logged. provenance: saved in the checkpoint.
    """
    device, show = context.device, progress and context.is_main
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, config.lr_decay_epochs, config.lr_decay_rate)
    amp_dtype = autocast_dtype(config, device)
    scaler = torch.amp.GradScaler(device.type, enabled=amp_dtype == torch.float16)
    run = _Run(model, model_config, config, data, optimizer, scheduler, scaler, provenance, [])
    start_epoch = run.resume(resume) if resume is not None else 1
    # A zero loss weight leaves parameters without gradients, which DDP must be told about.
    unused = any(w == 0 for w in objective.criterion.weight_dict.values())
    network = wrap_model(model, context, find_unused_parameters=unused)

    ran: list[EpochStats] = []
    report: OPEReport | None = None
    for epoch in range(start_epoch, config.epochs + 1):
        batches.set_epoch(epoch)
        stats = train_one_epoch(
            network, objective, batches.loader, optimizer, device, scaler, epoch, show, amp_dtype=amp_dtype,
            grad_clip_norm=config.grad_clip_norm, max_steps=config.max_steps_per_epoch, context=context,
        )  # fmt: skip
        scheduler.step()
        if val_sequences and context.is_main:
            report = evaluate(unwrap_model(network), val_sequences, config.search, device, categories)
        ran.append(stats)
        run.history.append(log_row(stats, report if val_sequences else None, log_columns))
        if show:
            tqdm.write(_summary(objective.name, run.history[-1]), file=sys.stderr)
        if context.is_main:
            write_log(log_path, run.history, log_columns)
            if epoch % config.checkpoint_every == 0 or epoch == config.epochs:
                run.save(out, epoch)
        barrier(context)
    if not ran and context.is_main:  # resumed at or past the last epoch: still leave a checkpoint
        run.save(out, start_epoch - 1)
        write_log(log_path, run.history, log_columns)
    barrier(context)
    trained = unwrap_model(network).eval()
    return TrainResult(out, log_path, tuple(ran), tuple(run.history), trained, data, report, provenance)


def _summary(name: str, row: Mapping[str, float]) -> str:
    text = f"{name} {int(row['epoch'])}: loss {row['loss']:.4f}"
    if "forward" in row:
        text += f" (forward {row['forward']:.4f}" + (f", cycle {row['cycle']:.4f})" if "cycle" in row else ")")
    if "grad_norm" in row:
        text += f", grad norm {row['grad_norm']:.2f}"
    text += f", lr {row['lr']:.2e}, {row['samples_per_s']:.1f} samples/s"
    if "val_success" in row:
        text += f", val success {row['val_success']:.2f} precision {row['val_precision']:.2f}"
    return text
