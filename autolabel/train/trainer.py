"""Supervised training of M²-Track / M-Vanilla on labelled pairs.

A plain pipeline (nanoGPT's train.py, DETR's main.py): pair specs -> PairDataset -> DataLoader
(a DistributedSampler's share per rank) -> ``fit`` (autolabel.train.fit) with the supervised
objective. The same function runs alone or as one rank of a torchrun job
(autolabel.train.distributed): only rank 0 shows progress, writes the log and the checkpoint.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from autolabel.data.types import CATEGORIES, LabelledSequence
from autolabel.errors import InputError
from autolabel.model.build import build_criterion
from autolabel.model.config import ModelConfig
from autolabel.train.checkpoint import TrainingData
from autolabel.train.config import TrainConfig
from autolabel.train.dataset import PairCollator, PairDataset
from autolabel.train.distributed import DistributedContext, make_sampler, per_rank_batch_size
from autolabel.train.fit import Batches, TrainResult, fit, new_model, training_session
from autolabel.train.objective import SupervisedObjective
from autolabel.train.pairs import build_pair_specs

LOSS_TERMS: tuple[str, ...] = ("seg", "motion_cls", "box_aware", "motion", "prev", "coarse", "box")
LOG_COLUMNS: tuple[str, ...] = (
    "epoch", "loss", *LOSS_TERMS, "lr", "steps", "samples", "seconds", "samples_per_s",
    "val_success", "val_precision",
)  # fmt: skip
"""Columns of the CSV log, one row per epoch (a term the model does not predict stays empty)."""


def resolve_categories(category: str | Sequence[str]) -> tuple[str, ...]:
    """The categories to train on: every one for "all", else the given names; InputError if unknown."""
    names = (category,) if isinstance(category, str) else tuple(category)
    if names == ("all",):
        return CATEGORIES
    unknown = [name for name in names if name not in CATEGORIES]
    if unknown or not names:
        raise InputError(None, f"unknown category {unknown or names!r}; expected {', '.join(CATEGORIES)} or all")
    return names


def make_loader(
    dataset: Dataset, collator: Callable[[list[Any]], Any], config: TrainConfig, context: DistributedContext
) -> tuple[DataLoader, DistributedSampler]:
    """A loader of this rank's share of ``dataset`` in batches of its share of ``config.batch_size``."""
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


def stage_config(train_config: TrainConfig, categories: tuple[str, ...], model_config: ModelConfig) -> TrainConfig:
    """``train_config`` for ``categories``, its search region sampling the network's points per frame."""
    n = model_config.points_per_frame
    return replace(
        train_config,
        pairs=replace(train_config.pairs, categories=categories),
        search=replace(train_config.search, n_prev=n, n_cur=n),
    )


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
    config = stage_config(train_config, categories, model_config)
    log_path = Path(config.log_path) if config.log_path else out.with_suffix(".csv")
    with training_session(config) as context:
        specs = build_pair_specs(data_sequences, config.pairs)
        augment = config.augment if config.use_augmentation else None
        dataset = PairDataset(data_sequences, specs, augment, config.search, config.seed, config.pairs.min_prev_points)
        loader, sampler = make_loader(dataset, PairCollator(config.search), config, context)
        model = new_model(model_config, config.seed, context.device)
        objective = SupervisedObjective(build_criterion(model_config).to(context.device))
        return fit(
            model, objective, Batches(loader, (sampler, dataset)), model_config=model_config, config=config,
            data=TrainingData.from_specs(specs, categories), context=context, out=out, log_path=log_path,
            log_columns=LOG_COLUMNS, resume=None if resume is None else Path(resume), val_sequences=val_sequences,
            categories=categories, progress=progress,
        )  # fmt: skip
