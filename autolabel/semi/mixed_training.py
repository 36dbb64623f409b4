"""SEMIM's mixed-training stage: a new tracker trained from scratch on labelled + pseudo labels.

The supervised stage's pipeline with SEMIM's pieces swapped in: the MixedPairDataset (pseudo
pairs weighted lambda, delete-cut-paste with probability p), batches with a fixed labelled
share (BalancedBatchSampler, one share of them per rank) and the MixedCollator, then the shared
``fit`` (autolabel.train.fit) with ``SemimObjective`` (L_forward + alpha * mean L_cycle,
gradient norm clipped): resume, DDP under torchrun, rank-0 logging and checkpointing as in
supervised training. The checkpoint records both data sets' pair ids, the SEMIM round, the
parent (pre-trained) model and the SEMIM config.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader

from autolabel.config import config_to_dict
from autolabel.data.types import LabelledSequence
from autolabel.errors import InputError
from autolabel.model.build import build_criterion
from autolabel.model.config import ModelConfig
from autolabel.semi.balanced_batches import BalancedBatchSampler
from autolabel.semi.config import SemimConfig
from autolabel.semi.mixed_dataset import MixedCollator, MixedPairDataset, pseudo_pair_specs
from autolabel.semi.pseudo_label import confident_prefixes, leading_frames
from autolabel.semi.semim_objective import COUNT_NAMES, SemimObjective
from autolabel.train.checkpoint import TrainingData, load_checkpoint
from autolabel.train.config import TrainConfig
from autolabel.train.distributed import DistributedContext, per_rank_batch_size
from autolabel.train.fit import Batches, TrainResult, fit, new_model, training_session
from autolabel.train.pairs import PairSpec, build_pair_specs, data_fingerprint
from autolabel.train.trainer import LOG_COLUMNS, make_loader, resolve_categories, stage_config

MIXED_LOG_COLUMNS: tuple[str, ...] = (
    *LOG_COLUMNS, "forward", "cycle", "grad_norm", *COUNT_NAMES,
)  # fmt: skip
"""The supervised log's columns, then SEMIM's: L_forward, mean L_cycle, pre-clip gradient norm, counts."""
PROVENANCE_STAGE = "semim_mixed"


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


def parent_weights(parent: str | Path | None, model_config: ModelConfig) -> dict[str, torch.Tensor]:
    """The state dict of checkpoint ``parent``, which must hold a ``model_config`` network."""
    if parent is None or not Path(parent).is_file():
        raise InputError(None if parent is None else Path(parent), "mixed_init 'parent' needs the parent checkpoint")
    loaded = load_checkpoint(parent)
    if loaded.model_config != model_config:
        raise InputError(Path(parent), "mixed_init 'parent': the parent's network differs from the configured one")
    return loaded.model.state_dict()


def _batches(
    dataset: MixedPairDataset, n_labelled: int, n_pseudo: int, config: TrainConfig, semim_config: SemimConfig,
    context: DistributedContext,
) -> Batches:  # fmt: skip
    """This rank's mixed batches: a fixed labelled share each, or drawn uniformly from both sets."""
    collator = MixedCollator(config.search)
    if semim_config.labelled_fraction is None:
        loader, sampler = make_loader(dataset, collator, config, context)
        return Batches(loader, (sampler, dataset))
    share = per_rank_batch_size(config.batch_size, context)
    sampler = BalancedBatchSampler(n_labelled, n_pseudo, share, semim_config.labelled_fraction, config.seed,
                                   rank=context.rank, world_size=context.world_size)  # fmt: skip
    loader = DataLoader(dataset, batch_sampler=sampler, collate_fn=collator, num_workers=config.num_workers,
                        pin_memory=context.device.type == "cuda")  # fmt: skip
    return Batches(loader, (sampler, dataset))


def mixed_pair_dataset(
    labelled: Sequence[LabelledSequence],
    pseudo_labelled: Sequence[LabelledSequence],
    config: TrainConfig,
    semim_config: SemimConfig,
) -> MixedPairDataset:
    """The mixed stage's training pairs: the labelled sequences' and the pseudo-labelled ones' (cut
    to their confident prefixes or leading frames when ``semim_config`` says so), each pseudo pair
    weighing lambda (x its confidence). config: the stage's TrainConfig (``stage_config``).
    InputError when either set has no training pair of the configured categories.
    """
    categories = config.pairs.categories
    if semim_config.pseudo_min_confidence is not None:
        pseudo_labelled = confident_prefixes(pseudo_labelled, semim_config.pseudo_min_confidence)
    if semim_config.pseudo_max_frames is not None:
        pseudo_labelled = leading_frames(pseudo_labelled, semim_config.pseudo_max_frames)
    labelled_specs = build_pair_specs(labelled, config.pairs)
    by_confidence = semim_config.pseudo_weighting == "confidence"
    pseudo_specs = pseudo_pair_specs(pseudo_labelled, config.pairs, semim_config.unlabelled_weight, by_confidence)
    floor, window = semim_config.pseudo_min_confidence, semim_config.pseudo_max_frames
    cut = "" if floor is None else f" (pseudo tracks cut before their first score below {floor})"
    cut += "" if window is None else f" (pseudo tracks cut to their first {window} frames)"
    for name, specs, hint in (("labelled", labelled_specs, ""), ("pseudo-labelled", pseudo_specs, cut)):
        if not specs:
            raise InputError(None, f"no {name} training pair of {' / '.join(categories)} for SEMIM{hint}")
    return MixedPairDataset(
        labelled, pseudo_labelled, labelled_specs, pseudo_specs,
        config.augment if config.use_augmentation else None, config.search, semim_config.motion_augment,
        gt_motion_augment=semim_config.gt_motion_augment, labelled_cycle=semim_config.labelled_cycle,
        cycle_reach=semim_config.cycle_reach_m, seed=config.seed, min_ref_points=config.pairs.min_prev_points,
    )  # fmt: skip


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
    resume: str | Path | None = None,
    val_sequences: Sequence[LabelledSequence] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train a new ``model_config`` network from scratch on L_semi over both sets.

    train_config: the stage's optimisation as given (``SemimConfig.mixed_config()`` sets its
    epochs and gradient clipping); its seed sets the initial weights, the order and every draw.
    semim_config: lambda, alpha, delete-cut-paste, categories, mode (its model / train fields
    are not read here). out: the checkpoint, rewritten every ``checkpoint_every`` epochs; the
    log goes to ``train_config.log_path`` or OUT.csv. parent: the pre-trained model that made
    the pseudo labels (recorded with its sha256); semim_round: 1 for the first mixed stage.
    resume: a checkpoint of this stage to continue at its epoch + 1. Runs as one rank of a
    torchrun job too (autolabel.train.distributed). The result's provenance is the checkpoint's.
    InputError when either set has no training pair of the categories.
    """
    out = Path(out)
    categories = resolve_categories(semim_config.categories)
    config = stage_config(train_config, categories, model_config)
    log_path = Path(config.log_path) if config.log_path else out.with_suffix(".csv")
    with training_session(config) as context:
        dataset = mixed_pair_dataset(labelled, pseudo_labelled, config, semim_config)
        labelled_specs, pseudo_specs = dataset.labelled_pairs.specs, dataset.pseudo_pairs.specs
        batches = _batches(dataset, len(labelled_specs), len(pseudo_specs), config, semim_config, context)
        provenance: dict[str, Any] = {
            "stage": PROVENANCE_STAGE,
            "semim_round": int(semim_round),
            "mode": semim_config.mode,
            "parent": None if parent is None else str(parent),
            "parent_sha256": None if parent is None or not Path(parent).is_file() else file_sha256(Path(parent)),
            "labelled": _data_summary(labelled, labelled_specs),
            "pseudo": _data_summary(dataset.pseudo_pairs.sequences, pseudo_specs),
            "semim_config": config_to_dict(semim_config),
        }
        # The initial weights: a new model, unless fine-tuning the parent.
        model = new_model(model_config, config.seed, context.device)
        if semim_config.mixed_init == "parent":
            model.load_state_dict(parent_weights(parent, model_config))
        criterion = build_criterion(model_config).to(context.device)
        objective = SemimObjective(criterion, semim_config.cycle_weight, config.search)
        return fit(
            model, objective, batches, model_config=model_config, config=config,
            data=TrainingData.from_specs(labelled_specs + pseudo_specs, categories), context=context, out=out,
            log_path=log_path, log_columns=MIXED_LOG_COLUMNS, resume=None if resume is None else Path(resume),
            val_sequences=val_sequences, categories=categories, provenance=provenance, progress=progress,
        )  # fmt: skip
