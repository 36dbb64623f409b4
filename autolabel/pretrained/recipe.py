"""The recipe of the shipped tracker: fixed simulated data, the cpu-wide presets, a fixed step budget.

``pretrain_shipped(recipe, out)`` simulates the training set (seed ``train_seed``), trains
``model_preset("cpu-wide")`` with ``train_preset("cpu-wide")`` through the one trainer
(autolabel.train.trainer.train), scores the result on a held-out simulated set (another seed)
and writes one self-describing checkpoint: weights, both configs, the training pairs'
fingerprint, the metrics (training's last epoch and ``heldout_*`` / ``quick_*``) and, as
provenance, the recipe and the sha256 of both simulated sets. Everything is seeded and the
trainer runs deterministic kernels, so the same code on the same machine gives the same weights
and metrics (the file differs in its timestamps, so a rebuilt file is a new model id).
The ``quick_*`` metrics score a shorter simulation of the held-out seed's first sequence
(``quick_frames`` sweeps): small enough for a test to re-run (tests/autolabel/test_pretrained.py).
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch

from autolabel.data.types import LabelledSequence
from autolabel.errors import ConfigError
from autolabel.model.config import model_preset
from autolabel.pretrained import SHIPPED_PRESET
from autolabel.pretrained.evaluation import heldout_metrics, sequences_fingerprint
from autolabel.sim.config import SimConfig
from autolabel.sim.simulate import sequence_seed, simulate_sequence
from autolabel.train.checkpoint import LoadedCheckpoint, load_checkpoint, save_checkpoint
from autolabel.train.config import TrainConfig, train_preset
from autolabel.train.trainer import train


@dataclass(frozen=True)
class PretrainRecipe:
    """What the shipped model is trained and scored on.

    train_*: the simulated training set (every category the simulator labels: Car, Van,
        Pedestrian, Cyclist). eval_*: the held-out set, another seed (sequence seeds come from
        autolabel.sim.simulate.sequence_seed, so the sets share no scene). quick_frames: the
        quick set, the held-out seed's first sequence simulated with this many sweeps.
    steps: optimiser steps in all, spread over ``epochs`` epochs (the preset's learning-rate
        schedule: decayed after each third of them). 4500 steps of batch 32 are the 144k samples
        at which the cpu-wide learning curve reached its 0.147 m one-step error
        (benchmarks/results/learning_curves.md). threads: torch CPU threads.
    """

    train_seed: int = 20240
    train_sequences: int = 16
    train_frames: int = 80
    eval_seed: int = 90417
    eval_sequences: int = 2
    eval_frames: int = 40
    quick_frames: int = 8
    steps: int = 4500
    epochs: int = 30
    threads: int = 1

    def __post_init__(self) -> None:
        counts = {name: value for name, value in asdict(self).items() if not name.endswith("seed")}
        for name, value in counts.items():
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"PretrainRecipe.{name} must be an integer >= 1, got {value!r}")
        if min(self.train_frames, self.eval_frames, self.quick_frames) < 2:
            raise ConfigError("PretrainRecipe: sequences need at least 2 frames (a pair) to train or track")

    def train_config(self) -> TrainConfig:
        """The shipped preset, its epochs and decay scaled to ``steps`` (fewer epochs than steps never)."""
        epochs = min(self.epochs, self.steps)
        preset = train_preset(SHIPPED_PRESET)
        # Keep the preset's shape (two decays over the run) whatever the budget.
        decay = max(1, round(epochs * preset.lr_decay_epochs / preset.epochs))
        return replace(preset, epochs=epochs, max_steps_per_epoch=math.ceil(self.steps / epochs),
                       lr_decay_epochs=decay, threads=self.threads)  # fmt: skip


def simulate_set(seed: int, sequences: int, frames: int, first: int = 0) -> list[LabelledSequence]:
    """Sequences ``first`` .. ``first + sequences - 1`` of the simulated set of ``seed``, in memory."""
    config = replace(SimConfig(), n_frames=frames)
    return [simulate_sequence(config, sequence_seed(seed, i), name=f"{i:04d}") for i in range(first, first + sequences)]


def eval_set(recipe: PretrainRecipe, quick: bool = False) -> list[LabelledSequence]:
    """The held-out set, or (``quick``) the quick set that the ``quick_*`` metrics score."""
    if quick:
        return simulate_set(recipe.eval_seed, 1, recipe.quick_frames)
    return simulate_set(recipe.eval_seed, recipe.eval_sequences, recipe.eval_frames)


def score(loaded: LoadedCheckpoint, sets: Mapping[str, list[LabelledSequence]]) -> dict[str, float]:
    """The metrics of a loaded checkpoint on each named set (``{name}_success``, ...)."""
    metrics: dict[str, float] = {}
    for name, sequences in sets.items():
        metrics.update(heldout_metrics(loaded.model, loaded.search_config, sequences, prefix=name))
    return metrics


def recipe_from(provenance: Mapping[str, Any]) -> PretrainRecipe:
    """The recipe a checkpoint written by ``pretrain_shipped`` records."""
    return PretrainRecipe(**dict(provenance["recipe"]))


def pretrain_shipped(
    recipe: PretrainRecipe, out: str | Path, progress: bool = True, provenance: Mapping[str, Any] | None = None
) -> Path:
    """Simulate, train, score and write the checkpoint to ``out`` (atomically); -> ``out``.

    provenance: extra lineage to record (e.g. the code's git commit), beside the recipe.
    """
    start, threads = time.perf_counter(), torch.get_num_threads()
    torch.set_num_threads(recipe.threads)  # scoring too, not only training (the trainer sets its own)
    try:
        return _pretrain(recipe, Path(out), progress, provenance or {}, start)
    finally:
        torch.set_num_threads(threads)


def _pretrain(recipe: PretrainRecipe, out: Path, progress: bool, provenance: Mapping[str, Any], start: float) -> Path:
    training = simulate_set(recipe.train_seed, recipe.train_sequences, recipe.train_frames)
    simulated_s = time.perf_counter() - start
    with tempfile.TemporaryDirectory(prefix="autolabel-pretrain-") as work:
        trained = train(training, "all", model_preset(SHIPPED_PRESET), recipe.train_config(),
                        Path(work) / "training.pt", progress=progress)  # fmt: skip
        # Score the weights as written to disk, as every later reader (and the test) loads them.
        loaded = load_checkpoint(trained.checkpoint)
    trained_s = time.perf_counter() - start - simulated_s
    metrics = {k: v for k, v in loaded.meta.metrics.items() if not k.startswith("val_")}
    held_out, quick = eval_set(recipe), eval_set(recipe, quick=True)
    metrics.update(score(loaded, {"quick": quick, "heldout": held_out}))
    record = {
        **dict(provenance),
        "recipe": asdict(recipe),
        "train_set_sha256": sequences_fingerprint(training),
        "eval_set_sha256": sequences_fingerprint(held_out),
        "quick_set_sha256": sequences_fingerprint(quick),
        "seconds": {"simulate": round(simulated_s, 1), "train": round(trained_s, 1),
                    "total": round(time.perf_counter() - start, 1)},
    }  # fmt: skip
    # No optimiser state: nobody resumes the shipped model, and it would triple the file.
    return save_checkpoint(out, loaded.model, loaded.model_config, loaded.train_config, epoch=loaded.meta.epoch,
                           data=loaded.meta.data, metrics=metrics, history=loaded.meta.history,
                           provenance=record)  # fmt: skip
