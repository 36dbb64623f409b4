"""The SEMIM pipeline (M²-Track Sec. 4.2, Fig. semi (a)) as three public steps.

1. ``pretrain``: supervised training on the labelled sequences (autolabel.train.trainer.train).
2. ``pseudo_label``: every object of the unlabelled sequences is followed from its first box,
   by the offline labeller with the *last* pre-trained model as its motion prior (or, with
   ``pseudo_labeller="forward"``, by that model's own tracking, the paper's), giving pseudo labels.
3. ``mixed_train``: a new model trained from scratch (or, ``mixed_init="parent"``, the parent
   fine-tuned) on labelled + pseudo-labelled pairs with SEMIM's loss and delete-cut-paste.

Each step takes and returns plain values (sequences, checkpoint paths), so an orchestrator can
wrap each one as a task: the ``semim`` flow (flows.semim) chains them, one store run per step.
Mode "offline" adds a fourth step there: the final model labels the unlabelled sequences again,
and those labels are the result.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from autolabel.data.types import LabelledSequence
from autolabel.model.config import ModelConfig
from autolabel.semi import mixed_training
from autolabel.semi import pseudo_label as labelling
from autolabel.semi.config import SemimConfig
from autolabel.semi.pseudo_label import FirstBoxes, keep_categories
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.trainer import resolve_categories, train


def semim_round_of(checkpoint: str | Path) -> int:
    """How many SEMIM mixed stages made this model: 0 for a supervised checkpoint."""
    provenance = load_checkpoint(checkpoint).meta.provenance
    if provenance.get("stage") == mixed_training.PROVENANCE_STAGE:
        return int(provenance.get("semim_round", 1))
    return 0


def mixed_network(config: SemimConfig, parent: str | Path) -> ModelConfig:
    """The network of the mixed stage: the parent's when fine-tuning it, else ``config.model``.

    A fine-tuned model keeps its parent's layers whatever the preset's network is, so the cpu
    SEMIM preset fine-tunes the shipped cpu-wide tracker (or a registered paper-size one).
    """
    if config.mixed_init == "parent" and Path(parent).is_file():
        return load_checkpoint(parent).model_config
    return config.model  # (mixed_training reports a missing parent with its file name)


def pretrain(labelled: Sequence[LabelledSequence], config: SemimConfig, out: str | Path, progress: bool = True) -> Path:
    """Step 1: supervised training on ``labelled`` for ``config.pretrain_epochs``; -> the checkpoint."""
    result = train(labelled, config.categories, config.model, config.pretrain_config(), out, progress=progress)
    return result.checkpoint


def pseudo_label(
    checkpoint_path: str | Path,
    unlabelled: Sequence[FirstBoxes],
    config: SemimConfig,
    device: str = "cpu",
    progress: bool = True,
) -> list[LabelledSequence]:
    """Step 2: the objects of ``config.categories`` labelled from their first box by
    ``config.pseudo_labeller`` with the checkpoint's model.

    One LabelledSequence per unlabelled sequence, in order; every track has a box and a
    confidence on every frame it was followed over, ``source="pseudo"``, ``model_id`` = the
    checkpoint path. Objects of other categories are left out. Runs on ``config.train.threads``
    CPU threads when set.
    """
    loaded = load_checkpoint(checkpoint_path, device)
    wanted = keep_categories(unlabelled, resolve_categories(config.categories))
    threads = torch.get_num_threads()
    if config.train.threads is not None:  # the run's CPU threads, as in its training stages
        torch.set_num_threads(config.train.threads)
    try:
        return labelling.pseudo_label(
            loaded.model, loaded.search_config, wanted, device, progress, config.tracking,
            model_id=str(checkpoint_path), labeller=config.pseudo_labeller, offline_config=config.offline_labeller,
        )  # fmt: skip
    finally:
        torch.set_num_threads(threads)


def mixed_train(
    labelled: Sequence[LabelledSequence],
    pseudo: Sequence[LabelledSequence],
    config: SemimConfig,
    out: str | Path,
    parent: str | Path,
    progress: bool = True,
) -> Path:
    """Step 3: a new model trained from scratch on both sets, or the parent fine-tuned on them
    (``config.mixed_init``); -> the checkpoint.

    parent: the model that made ``pseudo``; the new checkpoint records it and its round
    (the parent's round + 1).
    """
    result = mixed_training.mixed_train(
        labelled, pseudo, mixed_network(config, parent), config.mixed_config(), config, out,
        parent=parent, semim_round=semim_round_of(parent) + 1, progress=progress,
    )  # fmt: skip
    return result.checkpoint

