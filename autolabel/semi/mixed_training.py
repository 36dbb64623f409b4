"""SEMIM's mixed-training stage: a new tracker trained from scratch on labelled + pseudo labels.

The supervised trainer's loop (autolabel.train.trainer) with SEMIM's pieces swapped in: the
MixedPairDataset (pseudo pairs weighted lambda, delete-cut-paste with probability p), batches
with a fixed labelled share (BalancedBatchSampler), the MixedCollator and ``train_mixed_epoch``
(L_forward + alpha * mean L_cycle, gradient norm clipped). One process (no torchrun: the cycle
runs the network twice per step). Rank-free logging: one CSV row per epoch, and a checkpoint
(autolabel.train.checkpoint) that records both data sets' pair ids, the SEMIM round, the parent
(pre-trained) model and the SEMIM config.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from autolabel.config import config_to_dict
from autolabel.data.types import LabelledSequence
from autolabel.errors import InputError
from autolabel.metrics import OPEReport
from autolabel.model.build import build_criterion, build_model
from autolabel.model.config import ModelConfig
from autolabel.semi.balanced_batches import BalancedBatchSampler
from autolabel.semi.config import SemimConfig
from autolabel.semi.mixed_dataset import MixedCollator, MixedPairDataset, pseudo_pair_specs
from autolabel.semi.mixed_epoch import MixedEpochStats, train_mixed_epoch
from autolabel.semi.pseudo_label import confident_prefixes
from autolabel.train.checkpoint import TrainingData, load_checkpoint, save_checkpoint
from autolabel.train.config import TrainConfig
from autolabel.train.distributed import DistributedContext, resolve_device
from autolabel.train.engine import evaluate
from autolabel.train.pairs import PairSpec, build_pair_specs, data_fingerprint
from autolabel.train.trainer import (
    LOG_COLUMNS,
    autocast_dtype,
    deterministic_mode,
    make_loader,
    resolve_categories,
    write_log,
)

MIXED_LOG_COLUMNS: tuple[str, ...] = (
    *LOG_COLUMNS, "forward", "cycle", "grad_norm", "cycle_samples", "augmented_samples", "unlabelled_samples",
)  # fmt: skip
"""The supervised log's columns, then SEMIM's: L_forward, mean L_cycle, pre-clip gradient norm, counts."""
PROVENANCE_STAGE = "semim_mixed"


@dataclass(frozen=True)
class MixedTrainResult:
    """Like autolabel.train.trainer.TrainResult, plus what the checkpoint records as provenance."""

    checkpoint: Path
    log: Path
    epochs: tuple[MixedEpochStats, ...]
    history: tuple[dict[str, float], ...]
    model: nn.Module
    data: TrainingData
    validation: OPEReport | None
    provenance: dict[str, Any]


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _data_summary(sequences: Sequence[LabelledSequence], specs: Sequence[PairSpec]) -> dict[str, Any]:
    model_ids = sorted({t.model_id for s in sequences for t in s.tracks if t.model_id is not None})
    return {
        "sequences": [s.sequence.name for s in sequences],
        "pairs": len(specs),
        "fingerprint": data_fingerprint(specs),
        "model_ids": model_ids,
    }


def _log_row(stats: MixedEpochStats, report: OPEReport | None) -> dict[str, float]:
    row: dict[str, float] = {"epoch": stats.epoch, **stats.losses}
    row.update(lr=stats.lr, steps=stats.steps, samples=stats.samples, seconds=stats.seconds)
    row.update(samples_per_s=stats.samples_per_s, grad_norm=stats.grad_norm, cycle_samples=stats.cycle_samples)
    row.update(augmented_samples=stats.augmented_samples, unlabelled_samples=stats.unlabelled_samples)
    if report is not None:
        row.update(val_success=report.mean.success, val_precision=report.mean.precision)
    return row


def parent_weights(parent: str | Path | None, model_config: ModelConfig) -> dict[str, torch.Tensor]:
    """The state dict of checkpoint ``parent``, which must hold a ``model_config`` network."""
    if parent is None or not Path(parent).is_file():
        raise InputError(None if parent is None else Path(parent), "mixed_init 'parent' needs the parent checkpoint")
    loaded = load_checkpoint(parent)
    if loaded.model_config != model_config:
        raise InputError(Path(parent), "mixed_init 'parent': the parent's network differs from the configured one")
    return loaded.model.state_dict()


def mixed_train(
    labelled: Sequence[LabelledSequence],
    pseudo_labelled: Sequence[LabelledSequence],
    model_config: ModelConfig,
    train_config: TrainConfig,
    semim_config: SemimConfig,
    out: str | Path,
    *,
    parent: str | Path | None = None,
    semim_round: int = 1,
    val_sequences: Sequence[LabelledSequence] | None = None,
    progress: bool = True,
) -> MixedTrainResult:
    """Train a new ``model_config`` network from scratch on L_semi over both sets.

    train_config: the stage's optimisation as given (``SemimConfig.mixed_config()`` sets its
    epochs and gradient clipping); its seed sets the initial weights, the order and every draw.
    semim_config: lambda, alpha, delete-cut-paste, categories, mode (its model / train fields
    are not read here). out: the checkpoint, rewritten every ``checkpoint_every`` epochs; the
    log goes to ``train_config.log_path`` or OUT.csv. parent: the pre-trained model that made
    the pseudo labels (recorded with its sha256); semim_round: 1 for the first mixed stage.
    InputError when either set has no training pair of the categories.
    """
    out = Path(out)
    categories = resolve_categories(semim_config.categories)
    n = model_config.points_per_frame
    config = replace(
        train_config,
        pairs=replace(train_config.pairs, categories=categories),
        search=replace(train_config.search, n_prev=n, n_cur=n),
    )
    log_path = Path(config.log_path) if config.log_path else out.with_suffix(".csv")
    device = resolve_device(config.device)
    context = DistributedContext(rank=0, world_size=1, local_rank=0, device=device)
    threads = torch.get_num_threads()
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    try:
        with deterministic_mode(config.deterministic):
            if semim_config.pseudo_min_confidence is not None:
                pseudo_labelled = confident_prefixes(pseudo_labelled, semim_config.pseudo_min_confidence)
            labelled_specs = build_pair_specs(labelled, config.pairs)
            pseudo_specs = pseudo_pair_specs(pseudo_labelled, config.pairs, semim_config.unlabelled_weight)
            floor = semim_config.pseudo_min_confidence
            cut = "" if floor is None else f" (pseudo tracks cut before their first score below {floor})"
            for name, specs, hint in (("labelled", labelled_specs, ""), ("pseudo-labelled", pseudo_specs, cut)):
                if not specs:
                    raise InputError(None, f"no {name} training pair of {' / '.join(categories)} for SEMIM{hint}")
            dataset = MixedPairDataset(
                labelled, pseudo_labelled, labelled_specs, pseudo_specs,
                config.augment if config.use_augmentation else None, config.search, semim_config.motion_augment,
                gt_motion_augment=semim_config.gt_motion_augment, labelled_cycle=semim_config.labelled_cycle,
                cycle_reach=semim_config.cycle_reach_m, seed=config.seed, min_ref_points=config.pairs.min_prev_points,
            )  # fmt: skip
            if semim_config.labelled_fraction is None:
                loader, sampler = make_loader(dataset, MixedCollator(config.search), config, context)  # type: ignore[arg-type]
            else:
                sampler = BalancedBatchSampler(len(labelled_specs), len(pseudo_specs), config.batch_size,
                                               semim_config.labelled_fraction, config.seed)  # fmt: skip
                loader = DataLoader(dataset, batch_sampler=sampler, collate_fn=MixedCollator(config.search),
                                    num_workers=config.num_workers, pin_memory=device.type == "cuda")  # fmt: skip
            data = TrainingData.from_specs(labelled_specs + pseudo_specs, categories)
            provenance: dict[str, Any] = {
                "stage": PROVENANCE_STAGE,
                "semim_round": int(semim_round),
                "mode": semim_config.mode,
                "parent": None if parent is None else str(parent),
                "parent_sha256": None if parent is None or not Path(parent).is_file() else file_sha256(Path(parent)),
                "labelled": _data_summary(labelled, labelled_specs),
                "pseudo": _data_summary(pseudo_labelled, pseudo_specs),
                "semim_config": config_to_dict(semim_config),
            }

            torch.manual_seed(config.seed)  # the initial weights: a new model, unless fine-tuning the parent
            model = build_model(model_config).to(device)
            if semim_config.mixed_init == "parent":
                model.load_state_dict(parent_weights(parent, model_config))
            criterion = build_criterion(model_config).to(device)
            optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
            scheduler = torch.optim.lr_scheduler.StepLR(optimizer, config.lr_decay_epochs, config.lr_decay_rate)
            amp_dtype = autocast_dtype(config, device)
            scaler = torch.amp.GradScaler(device.type, enabled=amp_dtype == torch.float16)

            ran: list[MixedEpochStats] = []
            history: list[dict[str, float]] = []
            report: OPEReport | None = None
            for epoch in range(1, config.epochs + 1):
                sampler.set_epoch(epoch)
                dataset.set_epoch(epoch)
                stats = train_mixed_epoch(
                    model, criterion, loader, optimizer, device, scaler, epoch, progress,
                    cycle_weight=semim_config.cycle_weight, search=config.search, amp_dtype=amp_dtype,
                    grad_clip_norm=config.grad_clip_norm, max_steps=config.max_steps_per_epoch,
                )  # fmt: skip
                scheduler.step()
                if val_sequences:
                    report = evaluate(model, val_sequences, config.search, device, categories)
                ran.append(stats)
                history.append(_log_row(stats, report))
                if progress:
                    tqdm.write(_summary(history[-1]), file=sys.stderr)
                write_log(log_path, history, MIXED_LOG_COLUMNS)
                if epoch % config.checkpoint_every == 0 or epoch == config.epochs:
                    metrics = {k: v for k, v in history[-1].items() if k != "epoch"}
                    save_checkpoint(
                        out, model, model_config, config, epoch=epoch, data=data, metrics=metrics,
                        history=history, optimizer=optimizer, scheduler=scheduler, scaler=scaler,
                        provenance=provenance,
                    )  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    return MixedTrainResult(out, log_path, tuple(ran), tuple(history), model.eval(), data, report, provenance)


def _summary(row: dict[str, float]) -> str:
    text = f"mixed epoch {int(row['epoch'])}: loss {row['loss']:.4f} (forward {row['forward']:.4f}"
    text += f", cycle {row['cycle']:.4f})" if "cycle" in row else ", no cycle term)"
    text += f", grad norm {row['grad_norm']:.2f}, lr {row['lr']:.2e}"
    if "val_success" in row:
        text += f", val success {row['val_success']:.2f} precision {row['val_precision']:.2f}"
    return text
