"""Supervised training of M²-Track / M-Vanilla: build, resume, run the epochs, log, checkpoint.

A plain loop (nanoGPT's train.py, DETR's main.py): pair specs -> PairDataset -> DataLoader ->
``train_one_epoch`` per epoch -> optional tracking evaluation -> one CSV row -> checkpoint.
The same function runs alone or as one rank of a torchrun job (``autolabel.train.distributed``):
only rank 0 shows progress, writes the log and writes the checkpoint.
"""

from __future__ import annotations

import contextlib
import csv
import logging
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from autolabel.data.types import CATEGORIES, LabelledSequence
from autolabel.errors import InputError
from autolabel.metrics import OPEReport
from autolabel.model.build import build_criterion, build_model
from autolabel.model.config import ModelConfig
from autolabel.model.loss import TrackingCriterion
from autolabel.train.checkpoint import TrainingData, load_checkpoint, restore_training_state, save_checkpoint
from autolabel.train.config import TrainConfig
from autolabel.train.dataset import PairCollator, PairDataset
from autolabel.train.distributed import (
    DistributedContext,
    barrier,
    init_distributed,
    make_sampler,
    per_rank_batch_size,
    shutdown_distributed,
    wrap_model,
)
from autolabel.train.engine import EpochStats, evaluate, train_one_epoch
from autolabel.train.pairs import build_pair_specs

logger = logging.getLogger(__name__)

LOSS_TERMS: tuple[str, ...] = ("seg", "motion_cls", "box_aware", "motion", "prev", "coarse", "box")
LOG_COLUMNS: tuple[str, ...] = (
    "epoch", "loss", *LOSS_TERMS, "lr", "steps", "samples", "seconds", "samples_per_s",
    "val_success", "val_precision",
)  # fmt: skip
"""Columns of the CSV log, one row per epoch (a term the model does not predict stays empty)."""


@dataclass(frozen=True)
class TrainResult:
    """checkpoint / log: where rank 0 wrote them. epochs: the epochs this call ran; history: the
    log rows of every epoch, resumed ones included. model: the trained network (no DDP wrapper)."""

    checkpoint: Path
    log: Path
    epochs: tuple[EpochStats, ...]
    history: tuple[dict[str, float], ...]
    model: nn.Module
    data: TrainingData
    validation: OPEReport | None


def resolve_categories(category: str | Sequence[str]) -> tuple[str, ...]:
    """The categories to train on: every one for "all", else the given names; InputError if unknown."""
    names = (category,) if isinstance(category, str) else tuple(category)
    if names == ("all",):
        return CATEGORIES
    unknown = [name for name in names if name not in CATEGORIES]
    if unknown or not names:
        raise InputError(None, f"unknown category {unknown or names!r}; expected {', '.join(CATEGORIES)} or all")
    return names


@contextlib.contextmanager
def deterministic_mode(enabled: bool) -> Iterator[None]:
    """Deterministic kernels while training (warn-only where torch has none); restores the old mode."""
    previous = (
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
    )
    cudnn = (torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic)
    if enabled:
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = False, True
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous[0], warn_only=previous[1])
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = cudnn


def cpu_has_native_bf16() -> bool:
    """The start-up probe: does oneDNN run bfloat16 natively here (AVX512-BF16 / AMX)?"""
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def autocast_dtype(config: TrainConfig, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of a run, None for full precision.

    CUDA: with ``amp``, bfloat16 (float16 on GPUs without it) or float16 as ``amp_dtype`` says.
    CPU: bfloat16 when ``cpu_bf16`` and the probe finds native bf16 kernels; never float16.
    """
    if device.type == "cpu":
        return torch.bfloat16 if config.cpu_bf16 and cpu_has_native_bf16() else None
    if device.type != "cuda" or not config.amp:
        return None
    if config.amp_dtype == "bfloat16" and torch.cuda.is_bf16_supported():
        return torch.bfloat16
    return torch.float16


def _log_row(stats: EpochStats, report: OPEReport | None) -> dict[str, float]:
    row: dict[str, float] = {"epoch": stats.epoch, **stats.losses}
    row.update(lr=stats.lr, steps=stats.steps, samples=stats.samples, seconds=stats.seconds)
    row["samples_per_s"] = stats.samples_per_s
    if report is not None:
        row.update(val_success=report.mean.success, val_precision=report.mean.precision)
    return row


def write_log(
    path: Path, history: Sequence[dict[str, float]], columns: Sequence[str] = LOG_COLUMNS
) -> None:
    """Rewrite the whole CSV log from ``history`` (temporary file + rename: never half a log)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temporary, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(columns), extrasaction="ignore")
            writer.writeheader()
            writer.writerows(history)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def make_loader(dataset: PairDataset, collator: PairCollator, config: TrainConfig, context: DistributedContext):
    sampler = make_sampler(dataset, context, config.seed)
    batch = per_rank_batch_size(config.batch_size, context)
    if len(sampler) < 2:
        raise InputError(None, f"{len(dataset)} training pairs: need at least 2 per process (BatchNorm)")
    # Drop the incomplete last batch (it could hold one sample, which BatchNorm cannot train on),
    # unless it is the only batch there is.
    loader = DataLoader(
        dataset,
        batch_size=min(batch, len(sampler)),
        sampler=sampler,
        num_workers=config.num_workers,
        collate_fn=collator,
        drop_last=True,
        pin_memory=context.device.type == "cuda",
        generator=torch.Generator().manual_seed(config.seed),
    )
    return loader, sampler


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
    history: list[dict[str, float]]

    def save(self, out: Path, epoch: int) -> None:
        metrics = {k: v for k, v in (self.history[-1] if self.history else {}).items() if k != "epoch"}
        save_checkpoint(
            out, self.model, self.model_config, self.config, epoch=epoch, data=self.data, metrics=metrics,
            history=self.history, optimizer=self.optimizer, scheduler=self.scheduler, scaler=self.scaler,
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


def _build_run(
    model_config: ModelConfig, config: TrainConfig, data: TrainingData, device: torch.device
) -> tuple[_Run, TrackingCriterion]:
    torch.manual_seed(config.seed)  # the initial weights
    model = build_model(model_config).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, config.lr_decay_epochs, config.lr_decay_rate)
    scaler = torch.amp.GradScaler(device.type, enabled=autocast_dtype(config, device) == torch.float16)
    run = _Run(model, model_config, config, data, optimizer, scheduler, scaler, [])
    return run, build_criterion(model_config).to(device)


def train(
    data_sequences: Sequence[LabelledSequence],
    category: str | Sequence[str],
    model_config: ModelConfig,
    train_config: TrainConfig,
    out: str | Path,
    resume: str | Path | None = None,
    val_sequences: Sequence[LabelledSequence] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train a tracker on every pair of ``category`` ("all", a name or names) in ``data_sequences``.

    out: the checkpoint path, rewritten every ``checkpoint_every`` epochs; the CSV log goes to
    ``train_config.log_path`` or beside it as OUT.csv. resume: a checkpoint of the same model
    config whose weights, optimiser and scheduler continue at its epoch + 1, up to
    ``train_config.epochs``. val_sequences: tracked with ``autolabel.tracking.track`` after each
    epoch (rank 0), their OPE Success / Precision logged.
    """
    out = Path(out)
    categories = resolve_categories(category)
    n = model_config.points_per_frame
    config = replace(
        train_config,
        pairs=replace(train_config.pairs, categories=categories),
        search=replace(train_config.search, n_prev=n, n_cur=n),
    )
    log_path = Path(config.log_path) if config.log_path else out.with_suffix(".csv")
    already_joined = dist.is_initialized()
    context = init_distributed(config.device)
    device, show = context.device, progress and context.is_main
    threads = torch.get_num_threads()
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    try:
        with deterministic_mode(config.deterministic):
            specs = build_pair_specs(data_sequences, config.pairs)
            augment = config.augment if config.use_augmentation else None
            dataset = PairDataset(
                data_sequences, specs, augment, config.search, config.seed, config.pairs.min_prev_points
            )
            loader, sampler = make_loader(dataset, PairCollator(config.search), config, context)
            run, criterion = _build_run(model_config, config, TrainingData.from_specs(specs, categories), device)
            start_epoch = run.resume(Path(resume)) if resume is not None else 1
            # A zero loss weight leaves parameters without gradients, which DDP must be told about.
            unused = any(w == 0 for w in criterion.weight_dict.values())
            network = wrap_model(run.model, context, find_unused_parameters=unused)

            ran: list[EpochStats] = []
            report: OPEReport | None = None
            for epoch in range(start_epoch, config.epochs + 1):
                sampler.set_epoch(epoch)
                dataset.set_epoch(epoch)
                stats = train_one_epoch(
                    network, criterion, loader, run.optimizer, device, run.scaler, epoch, show,
                    amp_dtype=autocast_dtype(config, device), grad_clip_norm=config.grad_clip_norm,
                    max_steps=config.max_steps_per_epoch, context=context,
                )  # fmt: skip
                run.scheduler.step()
                if val_sequences and context.is_main:
                    report = evaluate(run.model, val_sequences, config.search, device, categories)
                ran.append(stats)
                run.history.append(_log_row(stats, report if val_sequences else None))
                if show:
                    tqdm.write(_summary(run.history[-1]), file=sys.stderr)
                if context.is_main:
                    write_log(log_path, run.history)
                    if epoch % config.checkpoint_every == 0 or epoch == config.epochs:
                        run.save(out, epoch)
                barrier(context)
            if not ran and context.is_main:  # resumed at or past the last epoch: still leave a checkpoint
                run.save(out, start_epoch - 1)
                write_log(log_path, run.history)
            barrier(context)
    finally:
        torch.set_num_threads(threads)
        if not already_joined:
            shutdown_distributed(context)
    return TrainResult(out, log_path, tuple(ran), tuple(run.history), run.model.eval(), run.data, report)


def _summary(row: dict[str, float]) -> str:
    text = f"epoch {int(row['epoch'])}: loss {row['loss']:.4f}, lr {row['lr']:.2e}"
    text += f", {row['samples_per_s']:.1f} samples/s"
    if "val_success" in row:
        text += f", val success {row['val_success']:.2f} precision {row['val_precision']:.2f}"
    return text
