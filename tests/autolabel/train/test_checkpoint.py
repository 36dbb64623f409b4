"""Checkpoints: self-describing round trip, atomic writes, bad files, and resuming a run."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from autolabel.errors import InputError
from autolabel.model.build import build_model
from autolabel.search_region import SearchRegionConfig, build_model_inputs
from autolabel.train.checkpoint import (
    CHECKPOINT_FORMAT,
    TrainingData,
    load_checkpoint,
    load_tracker,
    save_checkpoint,
)
from autolabel.train.pairs import build_pair_specs
from autolabel.train.trainer import train
from tests.autolabel.train.scenes import synthetic_sequence, tiny_model_config, tiny_train_config


@pytest.fixture(scope="module")
def sequence():
    return synthetic_sequence(n_frames=5)


def _probe_batch(sequence, n_points: int):
    """One (t-1 = frame 1, t = frame 2) search region per ground-truth track."""
    frames = sequence.sequence.frames
    prev, cur = torch.from_numpy(frames[1].points[:, :3]), torch.from_numpy(frames[2].points[:, :3])
    boxes = torch.stack([torch.from_numpy(t.boxes[1]) for t in sequence.tracks])
    search = replace(SearchRegionConfig(), n_prev=n_points, n_cur=n_points)
    return build_model_inputs([prev] * len(boxes), [cur] * len(boxes), boxes, search)


@pytest.mark.parametrize("kind", ["m2track", "mvanilla"])
def test_round_trip_gives_the_same_outputs_and_record(sequence, tmp_path: Path, kind: str) -> None:
    model_config = tiny_model_config(kind)
    result = train([sequence], "all", model_config, tiny_train_config(), tmp_path / "model.pt", progress=False)
    loaded = load_checkpoint(result.checkpoint)

    assert loaded.model_config == model_config
    assert loaded.train_config.batch_size == 8 and loaded.train_config.pairs.categories == (
        "Car", "Van", "Pedestrian", "Cyclist",
    )  # fmt: skip
    assert loaded.meta.epoch == 1
    specs = build_pair_specs([sequence], loaded.train_config.pairs)
    assert loaded.meta.data == TrainingData.from_specs(specs, loaded.train_config.pairs.categories)
    assert loaded.meta.data.sequences == ("synthetic",)
    assert len(loaded.meta.data.pair_ids) == len(specs) > 0
    assert loaded.meta.optimizer_state is not None and loaded.meta.optimizer_state["state"]
    assert loaded.meta.scheduler_state is not None and loaded.meta.scheduler_state["last_epoch"] == 1
    assert loaded.meta.metrics["loss"] == pytest.approx(result.history[-1]["loss"])
    assert loaded.search_config.n_prev == loaded.search_config.n_cur == 128
    assert not loaded.model.training

    inputs = _probe_batch(sequence, 128)
    with torch.no_grad():
        expected, actual = result.model.eval()(inputs), loaded.model(inputs)
    torch.testing.assert_close(actual.box, expected.box, rtol=0, atol=0)
    torch.testing.assert_close(actual.motion_rtm, expected.motion_rtm, rtol=0, atol=0)
    assert {p.name for p in tmp_path.iterdir()} == {"model.pt", "model.csv"}  # no temporary left


def test_resume_continues_epochs_and_optimizer_state(sequence, tmp_path: Path) -> None:
    model_config = tiny_model_config()
    straight = train(
        [sequence], "Car", model_config, tiny_train_config(epochs=2), tmp_path / "straight.pt", progress=False
    )
    first = train([sequence], "Car", model_config, tiny_train_config(epochs=1), tmp_path / "half.pt", progress=False)
    resumed = train(
        [sequence], "Car", model_config, tiny_train_config(epochs=2), tmp_path / "resumed.pt",
        resume=first.checkpoint, progress=False,
    )  # fmt: skip

    assert [s.epoch for s in resumed.epochs] == [2]
    assert [row["epoch"] for row in resumed.history] == [1, 2]
    assert [row["loss"] for row in resumed.history] == [row["loss"] for row in straight.history]
    for name, tensor in straight.model.state_dict().items():
        torch.testing.assert_close(resumed.model.state_dict()[name], tensor, rtol=0, atol=0, msg=name)
    a, b = load_checkpoint(straight.checkpoint).meta, load_checkpoint(resumed.checkpoint).meta
    assert b.epoch == 2
    steps = [int(state["step"]) for state in b.optimizer_state["state"].values()]
    # Adam's step counts go on from the first run's instead of restarting.
    assert steps == [sum(row["steps"] for row in straight.history)] * len(steps)
    assert steps[0] > resumed.history[-1]["steps"]
    for key, state in a.optimizer_state["state"].items():
        torch.testing.assert_close(b.optimizer_state["state"][key]["exp_avg"], state["exp_avg"], rtol=0, atol=0)


def test_resume_with_another_model_config_is_refused(sequence, tmp_path: Path) -> None:
    config = tiny_model_config()
    data = TrainingData(("synthetic",), ("Car",), (), "")
    first = save_checkpoint(tmp_path / "a.pt", build_model(config), config, tiny_train_config(), epoch=1, data=data)
    with pytest.raises(InputError, match="model config"):
        train(
            [sequence], "Car", tiny_model_config("mvanilla"), tiny_train_config(epochs=2), tmp_path / "b.pt",
            resume=first, progress=False,
        )  # fmt: skip
    assert not (tmp_path / "b.pt").exists()


def test_load_tracker_runs_the_saved_network_on_its_own_search_region(tmp_path: Path) -> None:
    config = tiny_model_config()
    data = TrainingData(("s",), ("Car",), ("s/1/0-1",), "abc")
    train_config = tiny_train_config()
    path = save_checkpoint(tmp_path / "m.pt", build_model(config), config, train_config, epoch=0, data=data)
    tracker = load_tracker(path)
    assert tracker.search_config == load_checkpoint(path).search_config
    assert tracker.search_config.n_prev == tracker.search_config.n_cur == 128  # the tiny config's, not the default
    assert not tracker.model.training and tracker.device == torch.device("cpu")
    with pytest.raises(InputError, match="no such checkpoint"):
        load_tracker(tmp_path / "absent.pt")

def test_bad_files_raise_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "absent.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(InputError, match="not a readable torch checkpoint"):
        load_checkpoint(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(InputError, match="not an autolabel tracker checkpoint"):
        load_checkpoint(foreign)


def test_save_is_atomic_and_versioned(tmp_path: Path) -> None:
    config = tiny_model_config()
    model = build_model(config)
    data = TrainingData(("s",), ("Car",), ("s/1/0-1",), "abc")
    path = save_checkpoint(tmp_path / "deep" / "m.pt", model, config, tiny_train_config(), epoch=0, data=data)
    assert [p.name for p in path.parent.iterdir()] == ["m.pt"]
    state = torch.load(path, weights_only=True)
    assert state["format"] == CHECKPOINT_FORMAT and state["epoch"] == 0
    assert not any(name.startswith("module.") for name in state["model_state"])
    state["version"] = 99
    torch.save(state, path)
    with pytest.raises(InputError, match="version 99"):
        load_checkpoint(path)
    state["version"], state["model_config"]["no_such_key"] = 1, 3
    torch.save(state, path)
    with pytest.raises(InputError, match="no_such_key"):
        load_checkpoint(path)
