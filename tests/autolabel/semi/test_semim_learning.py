"""SEMIM's mixed stage learns from pseudo labels: given unlabelled sequences with pseudo boxes
of known quality, it tracks a held-out seed better than supervised training on the labelled
sequence alone with the same number of optimiser steps (the compute-matched control)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from autolabel.data.types import LabelledSequence
from autolabel.iou import iou_3d
from autolabel.semi.config import SemimConfig
from autolabel.semi.mixed_training import mixed_train
from autolabel.train.engine import evaluate
from autolabel.train.pairs import build_pair_specs
from autolabel.train.trainer import train
from tests.autolabel.train.road_scenes import (
    HELD_OUT_SEEDS,
    held_out_sequences,
    recipe_model_config,
    recipe_train_config,
    road_sequence,
)

LABELLED_SEED = 0
UNLABELLED_SEEDS = (10, 11, 12)
MIXED_EPOCHS = 4
CENTRE_NOISE_M = 0.1  # per axis in x and y; a third of it in z
YAW_NOISE_RAD = 0.02


def _pseudo_labelled(labelled: LabelledSequence, rng: np.random.Generator) -> LabelledSequence:
    """Ground truth with Gaussian centre and yaw noise, every box scored 1, marked pseudo."""
    tracks = []
    for track in labelled.tracks:
        boxes = track.boxes.copy()
        boxes[:, :3] += rng.normal(0.0, CENTRE_NOISE_M, (len(boxes), 3)) * np.array([1.0, 1.0, 0.3])
        boxes[:, 6] += rng.normal(0.0, YAW_NOISE_RAD, len(boxes))
        tracks.append(replace(track, boxes=boxes, scores=np.ones(len(boxes)), source="pseudo"))
    return LabelledSequence(labelled.sequence, tuple(tracks))


def _mean_iou(pseudo: list[LabelledSequence], truth: list[LabelledSequence]) -> float:
    ious = [iou_3d(p.boxes, t.boxes) for ps, ts in zip(pseudo, truth, strict=True)
            for p, t in zip(ps.tracks, ts.tracks, strict=True)]  # fmt: skip
    return float(np.mean(np.concatenate(ious)))


@pytest.mark.slow
def test_the_mixed_stage_beats_the_compute_matched_control_on_a_held_out_seed(tmp_path: Path) -> None:
    """One labelled sequence (seed 0) and three pseudo-labelled ones (seeds 10-12, mean 3D IoU
    0.85 against their hidden truth), 16 frames each; scored on seeds 100 and 101.

    The mixed stage runs 4 epochs with lambda = 1 (pseudo boxes this good deserve a labelled
    pair's weight) and no cycle loss (it doubles the cost of a step); the control trains on the
    labelled sequence alone for at least as many steps (about 400). Measured in development, with
    this recipe (Success / Precision): mixed 65.6 / 72.9, control 49.0 / 52.7, ICP on the same
    frames 47.0 / 43.9. With the paper's weights (lambda = alpha = 0.1) the mixed stage reached
    53.2 / 56.6: ahead, by less. Margin: 8 points.
    """
    tests = held_out_sequences()
    assert not ({LABELLED_SEED, *UNLABELLED_SEEDS} & set(HELD_OUT_SEEDS))
    labelled = [road_sequence(LABELLED_SEED, 16)]
    truth = [road_sequence(seed, 16) for seed in UNLABELLED_SEEDS]
    pseudo = [_pseudo_labelled(sequence, np.random.default_rng(seed)) for seed, sequence in
              zip(UNLABELLED_SEEDS, truth, strict=True)]  # fmt: skip
    assert 0.7 < _mean_iou(pseudo, truth) < 0.9  # the known quality the docstring states

    model_config = recipe_model_config()
    train_config = recipe_train_config(MIXED_EPOCHS)
    semim = SemimConfig(unlabelled_weight=1.0, cycle_weight=0.0, mixed_epochs=MIXED_EPOCHS, model=model_config,
                        train=train_config)  # fmt: skip
    mixed = mixed_train(labelled, pseudo, model_config, replace(semim.mixed_config(), lr_decay_epochs=3), semim,
                        tmp_path / "mixed.pt", progress=False)  # fmt: skip
    mixed_steps = sum(stats.steps for stats in mixed.epochs)

    pairs = build_pair_specs(labelled, replace(train_config.pairs, categories=("Car",)))
    control_epochs = math.ceil(mixed_steps / (len(pairs) // train_config.batch_size))
    control = train(labelled, "Car", model_config, recipe_train_config(control_epochs), tmp_path / "control.pt",
                    progress=False)  # fmt: skip
    assert sum(stats.steps for stats in control.epochs) >= mixed_steps

    search = replace(train_config.search, n_prev=model_config.points_per_frame, n_cur=model_config.points_per_frame)
    with_pseudo = evaluate(mixed.model, tests, search)
    without = evaluate(control.model, tests, search)
    assert with_pseudo.mean.success > without.mean.success + 8, (with_pseudo.mean.success, without.mean.success)
    assert with_pseudo.mean.precision > without.mean.precision + 8, (with_pseudo.mean.precision,
                                                                      without.mean.precision)  # fmt: skip
