"""Label-free model selection: scoring two models' offline labels of the same target, keeping the better."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch

from autolabel.data.types import LabelledSequence, Track
from autolabel.errors import ConfigError, InputError
from autolabel.metrics import aggregate, evaluate_predicted_track
from autolabel.network_tracker import NetworkTracker
from autolabel.pretrained import shipped_checkpoint
from autolabel.refine.model_selection import (
    LabelQuality,
    SelectionConfig,
    label_quality,
    occupancy,
    select_model,
    selection_from_metrics,
    selection_metrics,
)
from autolabel.refine.offline_labeller import label_offline
from autolabel.sim.config import SensorConfig, SimConfig
from autolabel.sim.simulate import simulate_sequence
from autolabel.tracking import request_from_first_box
from autolabel.train.checkpoint import load_checkpoint
from tests.autolabel.refine.scenes import car_sequence, turning_boxes

# The target: a 32-beam sensor (the shipped model learnt 64) with 10% dropout and 4 cm range noise.
TARGET = SimConfig(n_frames=20, sensor=SensorConfig(beams_per_block=16, dropout=0.1, range_noise_m=0.04))


def perturbed(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """A copy of ``model`` with every weight tensor moved by one standard deviation of its own: made worse."""
    worse = copy.deepcopy(model)
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for weights in worse.parameters():
            if weights.numel() > 1:
                weights.add_(torch.randn(weights.shape, generator=generator) * weights.std().clamp(min=1e-3))
    return worse


@pytest.fixture(scope="module")
def labelled() -> dict[str, object]:
    """The nearest 6 cars of a simulated target sequence (seed 1), each labelled from its first box by
    the offline labeller with the shipped model and with that model's weights perturbed."""
    target = simulate_sequence(TARGET, 1, "target")
    truth = [t for t in target.tracks if t.category == "Car" and len(t) == 20 and np.hypot(*t.boxes[0, :2]) < 35][:6]
    requests = [request_from_first_box(target.sequence, t, True) for t in truth]
    loaded = load_checkpoint(shipped_checkpoint())
    trained = NetworkTracker(loaded.model, loaded.search_config)
    worse = NetworkTracker(perturbed(loaded.model), loaded.search_config)
    torch.set_num_threads(1)
    return {"target": LabelledSequence(target.sequence, tuple(truth)), "trained": label_offline(requests, trained),
            "worse": label_offline(requests, worse)}  # fmt: skip


def success(target: LabelledSequence, tracks: list[Track]) -> float:
    pairs = zip(target.tracks, tracks, strict=True)
    return aggregate([evaluate_predicted_track(gt, p, "t") for gt, p in pairs]).mean.success


def test_the_starting_model_is_kept_when_the_adapted_one_was_made_worse(labelled: dict) -> None:
    target, config = labelled["target"], SelectionConfig()
    # The hidden truth: the perturbed model's labels are worse (measured with the shipped model of
    # stop 11: 72.3 against 69.7 Success; the offline labeller's model-free priors carry the rest).
    assert success(target, labelled["trained"]) > success(target, labelled["worse"]) + 1.5
    starting = label_quality(target.sequence, labelled["trained"], config)
    adapted = label_quality(target.sequence, labelled["worse"], config)
    selection = select_model(starting, adapted, config)
    assert selection.choice == "starting" and selection.gain < 0
    assert starting.boxes == adapted.boxes == 6 * 19  # every box but the given ones
    assert "is not above the margin" in selection.reason


def test_the_adapted_model_is_taken_when_it_is_better(labelled: dict) -> None:
    target, config = labelled["target"], SelectionConfig()
    # The starting model is the worse one now: measured scores 0.420 against 0.457.
    starting = label_quality(target.sequence, labelled["worse"], config)
    adapted = label_quality(target.sequence, labelled["trained"], config)
    selection = select_model(starting, adapted, config)
    assert selection.choice == "adapted" and selection.gain > config.margin
    assert 0 < starting.score < adapted.score < 1
    # The same labels twice are a tie: the starting model stays, even with no margin at all.
    assert select_model(adapted, adapted, config).choice == "starting"
    assert select_model(adapted, adapted, SelectionConfig(margin=0.0)).choice == "starting"


def test_occupancy_is_the_share_of_nearby_points_inside_the_box() -> None:
    boxes = turning_boxes(3)
    sequence = car_sequence(boxes)  # a 7 x 3 x 3 grid filling each box
    shifted = boxes.copy()
    shifted[:, :2] += 1.0 * np.column_stack([np.cos(boxes[:, 6]), np.sin(boxes[:, 6])])  # 1 m ahead
    away = boxes.copy()
    away[:, 0] += 30.0  # on empty ground
    tracks = [Track(k, "Car", np.arange(3), b) for k, b in enumerate((boxes, shifted, away))]
    on, ahead, empty = occupancy(sequence, tracks, SelectionConfig())
    np.testing.assert_allclose(on, 1.0)
    # Of the grid's 7 x-rows, 6 lie in the box grown by 0.5 m and 5 in the box itself.
    np.testing.assert_allclose(ahead, 5 / 6, atol=1e-6)
    np.testing.assert_array_equal(empty, 0.0)


def test_the_record_of_a_selection_reads_back_and_bad_input_is_refused(labelled: dict) -> None:
    config = SelectionConfig(margin=0.2)
    starting = LabelQuality(0.4, 0.6, 0.7, 0.8, 0.42, 100)
    adapted = LabelQuality(0.5, 0.7, 0.7, 0.9, 0.49, 100)
    selection = select_model(starting, adapted, config)
    assert selection.choice == "starting"  # a gain of 0.1 is below this margin
    metrics = selection_metrics(selection)
    assert metrics["starting_score"] == 0.4 and metrics["adapted_score"] == 0.5 and metrics["selected_adapted"] == 0
    assert selection_from_metrics(metrics) == selection and selection_from_metrics({"tracks": 3.0}) is None
    with pytest.raises(InputError, match="hold 100 and 99 boxes"):
        select_model(starting, replace(adapted, boxes=99), config)
    bare = [replace(t, extras={}) for t in labelled["trained"]]
    with pytest.raises(InputError, match="has no fit, agreement"):
        label_quality(labelled["target"].sequence, bare, config)
    with pytest.raises(ConfigError, match="margin >= 0"):
        SelectionConfig(margin=-0.1)
