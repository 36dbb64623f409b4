"""SEMIM's compute tasks: pre-train, pseudo-label one sequence, mixed-train (autolabel.semi.pipeline).

Compute does not retry (a failed epoch fails the same way again); the store tasks around it do.
``pseudo_label_sequence`` reads its own sequence from the store, so a Dask or Ray worker
receives only names and paths, never sweeps.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import torch
from prefect import task
from prefect.cache_policies import NO_CACHE

from autolabel.config import config_from_dict, config_to_dict
from autolabel.data.types import LabelledSequence, Track
from autolabel.semi import pipeline
from autolabel.semi.config import SemimConfig, semim_preset
from autolabel.train.checkpoint import load_checkpoint
from flows.tasks_store import read_first_boxes
from storage.layout import Store

Preset = Literal["cpu", "paper", "tiny"]


def _merged(base: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = _merged(merged[key], value)
        else:
            merged[key] = value
    return merged


def semim_config(preset: Preset, overrides: Mapping[str, Any] | None = None) -> SemimConfig:
    """The preset, with ``overrides`` (nested keys of SemimConfig) on top; ConfigError for unknown keys."""
    config = semim_preset(preset)
    if not overrides:
        return config
    return config_from_dict(SemimConfig, _merged(config_to_dict(config), overrides))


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
