"""The training loop: determinism, its log, its errors, evaluation through the shared tracking
loop, and the overfit check on a simulated sequence."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from autolabel.baselines import ZeroMotionTracker
from autolabel.errors import InputError
from autolabel.iou import center_distance, iou_3d
from autolabel.metrics import aggregate, evaluate_track, precision, success
from autolabel.model.build import build_criterion, build_model
from autolabel.model.config import model_preset
from autolabel.network_tracker import NetworkTracker
from autolabel.sim.config import EgoConfig, SensorConfig, SimConfig, TrafficConfig
from autolabel.sim.simulate import simulate_sequence
from autolabel.tracking import TrackingConfig, TrackRequest, track
from autolabel.train.augment import AugmentConfig
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.config import train_preset
from autolabel.train.engine import evaluate, evaluate_tracker, train_one_epoch
from autolabel.train.objective import SupervisedObjective
from autolabel.train.trainer import LOG_COLUMNS, train
from tests.autolabel.model.synthetic_pairs import synthetic_pair
from tests.autolabel.train.scenes import synthetic_sequence, tiny_model_config, tiny_train_config


@pytest.fixture(scope="module")
def sequence():
    return synthetic_sequence(n_frames=5)


def _weights(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {name: tensor.clone() for name, tensor in model.state_dict().items()}


def test_same_seed_same_losses_whatever_the_workers(sequence, tmp_path: Path) -> None:
    config = tiny_train_config(epochs=2)
    model_config = tiny_model_config()
    first = train([sequence], "all", model_config, config, tmp_path / "a.pt", progress=False)
    with_worker = replace(config, num_workers=1)
    second = train([sequence], "all", model_config, with_worker, tmp_path / "b.pt", progress=False)
    other_seed = train([sequence], "all", model_config, replace(config, seed=1), tmp_path / "c.pt", progress=False)

    losses = [{k: v for k, v in row.items() if k in LOG_COLUMNS[1:9]} for row in first.history]
    assert losses == [{k: v for k, v in row.items() if k in LOG_COLUMNS[1:9]} for row in second.history]
    assert np.isfinite([row["loss"] for row in first.history]).all()
    for name, tensor in _weights(first.model).items():
        torch.testing.assert_close(second.model.state_dict()[name], tensor, rtol=0, atol=0, msg=name)
    assert [row["loss"] for row in other_seed.history] != [row["loss"] for row in first.history]
    assert not torch.are_deterministic_algorithms_enabled()  # the training run's setting was undone


def test_log_has_one_row_per_epoch(sequence, tmp_path: Path) -> None:
    config = tiny_train_config(epochs=2, lr_decay_epochs=1, lr_decay_rate=0.5, log_path=str(tmp_path / "log.csv"))
    result = train([sequence], "all", tiny_model_config("mvanilla"), config, tmp_path / "m.pt", progress=False)
    with open(tmp_path / "log.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert result.log == tmp_path / "log.csv"
    assert tuple(rows[0]) == LOG_COLUMNS
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert [float(r["lr"]) for r in rows] == [3e-3, 1.5e-3]  # decayed after each epoch
    # M-Vanilla predicts no segmentation: its columns stay empty; it regresses the box.
    assert rows[0]["seg"] == "" and float(rows[0]["box"]) > 0
    assert float(rows[1]["samples"]) == 2 * 8 and float(rows[1]["samples_per_s"]) > 0
    assert float(rows[1]["loss"]) == pytest.approx(result.history[1]["loss"])


def test_unknown_category_and_too_few_pairs_are_input_errors(sequence, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unknown category"):
        train([sequence], "Truck", tiny_model_config(), tiny_train_config(), tmp_path / "m.pt")
    with pytest.raises(InputError, match="0 training pairs"):
        train([sequence], "Cyclist", tiny_model_config(), tiny_train_config(), tmp_path / "m.pt")
    assert not (tmp_path / "m.pt").exists()


def test_non_finite_loss_stops_the_epoch() -> None:
    config = tiny_model_config()
    model, criterion = build_model(config), build_criterion(config)
    inputs, targets = synthetic_pair(batch=4, points_per_frame=32)
    inputs.points[0, 0, 0] = float("nan")
    optimizer = torch.optim.Adam(model.parameters())
    scaler = torch.amp.GradScaler("cpu", enabled=False)
    with pytest.raises(FloatingPointError, match="epoch 3 step 0"):
        train_one_epoch(model, SupervisedObjective(criterion), [(inputs, targets)], optimizer, torch.device("cpu"),
                        scaler, 3, False)  # fmt: skip


def test_evaluation_runs_the_shared_tracking_loop(sequence) -> None:
    """Zero motion through evaluate_tracker == every box left at the first one, scored directly."""
    report = evaluate_tracker(ZeroMotionTracker(), [sequence])
    expected = aggregate(
        [evaluate_track(t.boxes, np.tile(t.boxes[0], (len(t), 1)), track_id=t.track_id, category=t.category,
                        sequence="synthetic") for t in sequence.tracks]
    )  # fmt: skip
    assert report.mean.frames == 3 * 5
    assert report.mean.success == pytest.approx(expected.mean.success)
    assert report.mean.precision == pytest.approx(expected.mean.precision)
    assert set(report.per_category) == {"Car", "Pedestrian"}

    model = build_model(tiny_model_config()).train()
    search = replace(tiny_train_config().search, n_prev=128, n_cur=128)
    network_report = evaluate(model, [sequence], search, categories=("Car",))
    assert network_report.mean.tracks == 2
    assert model.training  # evaluation switched to eval mode and back
    # The reference, by hand: each Car tracked from its first box through `track`, every frame pooled.
    cars = [t for t in sequence.tracks if t.category == "Car"]
    requests = [TrackRequest(sequence.sequence, t.track_id, t.category, int(t.frames[0]), t.boxes[0],
                             last_frame=int(t.frames[-1])) for t in cars]  # fmt: skip
    predicted = track(requests, NetworkTracker(model, search), TrackingConfig())
    model.train()
    ious = np.concatenate([iou_3d(p.boxes, t.boxes) for p, t in zip(predicted, cars, strict=True)])
    errors = np.concatenate([center_distance(p.boxes, t.boxes) for p, t in zip(predicted, cars, strict=True)])
    assert network_report.mean.frames == len(ious)
    assert network_report.mean.success == pytest.approx(success(ious))
    assert network_report.mean.precision == pytest.approx(precision(errors))


def _short_simulated_sequence():
    """12 sweeps with the ego at ~10 m/s on a straight road and the cars within 25 m labelled.

    Every car moves about 1 m per frame relative to the sensor, so a box left in place loses
    all overlap within 3 to 4 frames. Half the azimuth resolution (about 60k points a sweep)
    halves the cost of cropping sweeps; near cars still hold hundreds of points.
    """
    ego = replace(EgoConfig(), cruise_speed=(10.0, 10.5), stationary_probability=0.0, stop_probability=0.0,
                  turn_probability=0.0)  # fmt: skip
    config = replace(
        SimConfig(), n_frames=12, ego=ego,
        traffic=replace(TrafficConfig(), categories=("Car",), label_range_m=25.0),
        sensor=replace(SensorConfig(), azimuth_step_deg=2 * SensorConfig().azimuth_step_deg),
    )  # fmt: skip
    return simulate_sequence(config, seed=0, name="overfit")


@pytest.mark.slow
def test_overfit_one_simulated_sequence_beats_zero_motion(tmp_path: Path, one_thread: None) -> None:
    """The issue's check: train the cpu preset for a bounded number of steps on one short
    simulated sequence; tracking that sequence must beat the zero-motion baseline clearly.

    Bounded: 10 epochs over the ~140 Car pairs at batch 16 (8 steps each, 80 steps), learning
    rate 2e-3 decayed tenfold after epoch 8 (at the paper's 1e-3, 80 steps are not enough to
    get far from the baseline: +12 in development). Off: the motion augmentation and the
    temporal flip, which widen the motion distribution beyond the training set, the opposite of
    what overfitting needs; kept: the perturbed reference box, without which the tracker could
    not recover from its own drift. 64 points per frame instead of 256 keep the test fast.

    Margin, 10 Success points: an untrained network scores at or below zero motion (23-26
    against 26 on this sequence, three initialisations), while this recipe reached +23, +28, +34
    and +31 over zero motion on simulator seeds 0-3; 10 lies clear of both.
    """
    sequence = _short_simulated_sequence()
    zero = evaluate_tracker(ZeroMotionTracker(), [sequence])
    model_config = replace(model_preset("cpu"), points_per_frame=64)
    augment = replace(AugmentConfig(), motion_probability=0.0, temporal_flip_probability=0.0)
    config = replace(
        train_preset("cpu"), epochs=10, lr=2e-3, lr_decay_epochs=8, batch_size=16, augment=augment,
        threads=1, num_workers=1,
    )  # fmt: skip
    result = train([sequence], "Car", model_config, config, tmp_path / "overfit.pt", progress=False)
    assert sum(stats.steps for stats in result.epochs) <= 10 * 10
    assert result.history[-1]["loss"] < result.history[0]["loss"]

    trained = evaluate(result.model, [sequence], load_checkpoint(result.checkpoint).search_config)
    assert zero.mean.success < 40  # the sequence really moves
    assert trained.mean.success > zero.mean.success + 10, (trained.mean.success, zero.mean.success)
    assert trained.mean.precision > zero.mean.precision + 10, (trained.mean.precision, zero.mean.precision)
