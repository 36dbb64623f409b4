"""The SEMIM pipeline (M²-Track Sec. 4.2, Fig. semi (a)) as three public steps and their chain.

1. ``pretrain``: supervised training on the labelled sequences (autolabel.train.trainer.train).
2. ``pseudo_label``: the *last* pre-trained model tracks every object of the unlabelled
   sequences from its first box (the shared tracking loop), giving pseudo labels.
3. ``mixed_train``: a new model trained from scratch on labelled + pseudo-labelled pairs with
   SEMIM's loss and delete-cut-paste.

Each step takes and returns plain values (sequences, checkpoint paths), so an orchestrator can
wrap each one as a task; ``run_semim`` chains them. Mode "offline" adds a fourth step: the
final model labels the unlabelled sequences again, and those labels are the result.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from autolabel.data.types import LabelledSequence
from autolabel.errors import InputError
from autolabel.semi import mixed_training
from autolabel.semi import pseudo_label as labelling
from autolabel.semi.config import SemimConfig
from autolabel.semi.pseudo_label import FirstBoxes, keep_categories, label_statistics
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.distributed import resolve_device
from autolabel.train.trainer import resolve_categories, train

logger = logging.getLogger(__name__)

PRETRAINED_NAME = "pretrained.pt"
FINAL_NAME = "semim.pt"


@dataclass(frozen=True)
class SemimResult:
    """What ``run_semim`` produced.

    pretrained_checkpoint: the supervised model that made the pseudo labels.
    pseudo_labels: one LabelledSequence per unlabelled sequence, ``source="pseudo"``.
    final_checkpoint: the mixed-trained model.
    labels: mode "offline": the final model's labels of the unlabelled sequences (the
        auto-labelling result); None in the other modes.
    reports: per step, numbers for a summary: "pretrain" / "mixed" (the last log row),
        "pseudo_labels" / "labels" (label_statistics).
    """

    pretrained_checkpoint: Path
    pseudo_labels: list[LabelledSequence]
    final_checkpoint: Path
    labels: list[LabelledSequence] | None
    reports: dict[str, dict[str, float]]


def semim_round_of(checkpoint: str | Path) -> int:
    """How many SEMIM mixed stages made this model: 0 for a supervised checkpoint."""
    provenance = load_checkpoint(checkpoint).meta.provenance
    if provenance.get("stage") == mixed_training.PROVENANCE_STAGE:
        return int(provenance.get("semim_round", 1))
    return 0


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
    """Step 2: the checkpoint's model tracks the objects of ``config.categories`` from their first box.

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
            loaded.model, loaded.search_config, wanted, device, progress, config.tracking, model_id=str(checkpoint_path)
        )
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
    """Step 3: a new model trained from scratch on both sets; -> the checkpoint.

    parent: the model that made ``pseudo``; the new checkpoint records it and its round
    (the parent's round + 1).
    """
    result = mixed_training.mixed_train(
        labelled, pseudo, config.model, config.mixed_config(), config, out,
        parent=parent, semim_round=semim_round_of(parent) + 1, progress=progress,
    )  # fmt: skip
    return result.checkpoint


def run_semim(
    labelled: Sequence[LabelledSequence],
    unlabelled: Sequence[FirstBoxes],
    config: SemimConfig,
    out_dir: str | Path,
    pretrained: str | Path | None = None,
    progress: bool = True,
) -> SemimResult:
    """Pre-train (unless ``pretrained`` is given), pseudo-label, mixed-train; files under ``out_dir``.

    out_dir receives pretrained.pt (+ .csv log) and semim.pt (+ .csv log). Pseudo-labelling
    runs on ``config.train.device``. InputError when there are no unlabelled objects.
    """
    if not any(u.tracks for u in unlabelled):
        raise InputError(None, "SEMIM needs unlabelled sequences with at least one first box")
    out_dir = Path(out_dir)
    reports: dict[str, dict[str, float]] = {}
    if pretrained is None:
        pretrained = pretrain(labelled, config, out_dir / PRETRAINED_NAME, progress)
        reports["pretrain"] = dict(load_checkpoint(pretrained).meta.metrics)
    pretrained = Path(pretrained)
    device = str(resolve_device(config.train.device))
    pseudo = pseudo_label(pretrained, unlabelled, config, device, progress)
    reports["pseudo_labels"] = label_statistics(pseudo)
    logger.info("pseudo labels: %s", reports["pseudo_labels"])
    final = mixed_train(labelled, pseudo, config, out_dir / FINAL_NAME, pretrained, progress)
    reports["mixed"] = dict(load_checkpoint(final).meta.metrics)
    labels = None
    if config.mode == "offline":
        labels = pseudo_label(final, unlabelled, config, device, progress)
        reports["labels"] = label_statistics(labels)
    return SemimResult(pretrained, pseudo, final, labels, reports)
