"""SEMIM's compute tasks: pre-train, pseudo-label one sequence, mixed-train (autolabel.semi.pipeline).

Compute does not retry (a failed epoch fails the same way again); the store tasks around it do.
``pseudo_label_sequence`` reads its own sequence from the store, so a Dask or Ray worker
receives only names and paths, never sweeps.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
from prefect import task
from prefect.cache_policies import NO_CACHE

from autolabel.data.types import LabelledSequence, Track
from autolabel.semi import pipeline
from autolabel.semi.config import SemimConfig
from autolabel.train.checkpoint import load_checkpoint
from flows.tasks_store import read_first_boxes
from storage.layout import Store


def checkpoint_metrics(checkpoint: Path) -> dict[str, float]:
    """The last epoch's numbers saved in a checkpoint (loss terms, lr, samples/s, ...)."""
    return {str(k): float(v) for k, v in load_checkpoint(checkpoint).meta.metrics.items()}


@task(cache_policy=NO_CACHE)
def pretrain_model(
    labelled: list[LabelledSequence], config: SemimConfig, out: Path, progress: bool
) -> tuple[Path, dict[str, float]]:
    """SEMIM step 1: supervised training on ``labelled`` -> (the checkpoint at ``out``, its last epoch's numbers)."""
    checkpoint = pipeline.pretrain(labelled, config, out, progress=progress)
    return checkpoint, checkpoint_metrics(checkpoint)


@task(cache_policy=NO_CACHE)
def pseudo_label_sequence(
    store: Store,
    dataset: str,
    sequence: str,
    checkpoint: Path,
    config: SemimConfig,
    model_id: str,
    init_run_id: str | None = None,
    to_end: bool = False,
    device: str = "cpu",
    threads: int = 1,
) -> list[Track]:
    """SEMIM step 2 for one sequence: follow each first box with the model -> pseudo-label tracks."""
    # A fixed, small torch pool: tasks run side by side, and oversubscribed cores slow torch 10x.
    torch.set_num_threads(threads)
    unlabelled = read_first_boxes.fn(store, dataset, sequence, init_run_id, to_end)
    if not unlabelled.tracks:
        return []
    labelled = pipeline.pseudo_label(checkpoint, [unlabelled], config, device, progress=False)
    # The pipeline names the model by its checkpoint path; the store names it by its id.
    return [replace(t, model_id=model_id) for t in labelled[0].tracks]


@task(cache_policy=NO_CACHE)
def mixed_train_model(
    labelled: list[LabelledSequence],
    pseudo: list[LabelledSequence],
    config: SemimConfig,
    out: Path,
    parent: Path,
    progress: bool,
) -> tuple[Path, dict[str, float]]:
    """SEMIM step 3: a new model from scratch on labelled + pseudo-labelled pairs -> (checkpoint, numbers)."""
    checkpoint = pipeline.mixed_train(labelled, pseudo, config, out, parent, progress=progress)
    return checkpoint, checkpoint_metrics(checkpoint)
