"""SEMIM's mixed training: the loss with its cycle term, gradient clipping, the run and its checkpoint."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from autolabel.config import config_from_dict
from autolabel.errors import ConfigError, InputError
from autolabel.model.build import build_criterion, build_model
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.config import SemimConfig, semim_preset
from autolabel.semi.delete_cut_paste import MotionAugmentConfig
from autolabel.semi.mixed_dataset import MixedCollator, MixedPairDataset, pseudo_pair_specs
from autolabel.semi.mixed_training import MIXED_LOG_COLUMNS, mixed_train
from autolabel.semi.pipeline import mixed_network
from autolabel.semi.pipeline import mixed_train as pipeline_mixed_train
from autolabel.semi.semim_objective import SemimObjective, per_set_weights, semim_loss
from autolabel.train.augment import AugmentConfig
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.engine import train_one_epoch
from autolabel.train.pairs import PairConfig, build_pair_specs
from tests.autolabel.semi.pseudo_scenes import labelled_and_pseudo

TINY = semim_preset("tiny")
SEARCH = SearchRegionConfig(n_prev=64, n_cur=64)


@pytest.fixture(scope="module")
def scenes():
    return labelled_and_pseudo()


def _batches(scenes, count: int, size: int = 8) -> list:
    """``count`` batches of ``size`` samples mixing labelled, pseudo and augmented pairs."""
    labelled, pseudo = scenes
    dataset = MixedPairDataset(
        [labelled], [pseudo], build_pair_specs([labelled]), pseudo_pair_specs([pseudo], PairConfig(), 0.1),
        AugmentConfig(), SEARCH, MotionAugmentConfig(probability=0.5),
    )  # fmt: skip
    order = np.random.default_rng(0).permutation(len(dataset))
    collate = MixedCollator(SEARCH)
    return [collate([dataset[int(i)] for i in order[k * size : (k + 1) * size]]) for k in range(count)]


def test_semim_loss_adds_a_differentiable_cycle_term(scenes, one_thread: None) -> None:
    torch.manual_seed(0)
    model, criterion = build_model(TINY.model).train(), build_criterion(TINY.model)
    batch = next(b for b in _batches(scenes, 4) if len(b.cycle_start_points) >= 2)
    terms = semim_loss(model, criterion, batch, cycle_weight=0.1, search=SEARCH)
    assert torch.isfinite(terms["loss"]) and terms["cycle"].item() > 0
    torch.testing.assert_close(terms["loss"], terms["forward"] + 0.1 * terms["cycle"])
    # Eq. (loss_forward): the labelled pairs' mean loss + lambda * the pseudo-labelled pairs' mean loss.
    output, size = model(batch.inputs), batch.unlabelled.numel()
    n_unlabelled = int(batch.unlabelled.sum())
    assert 0 < n_unlabelled < size

    def mean_over(mask: torch.Tensor) -> torch.Tensor:
        only = replace(batch.targets, weight=mask.float())
        return criterion(output, only, batch.inputs.valid)["loss"] * size / int(mask.sum())

    expected = mean_over(~batch.unlabelled) + TINY.unlabelled_weight * mean_over(batch.unlabelled)
    torch.testing.assert_close(terms["forward"], expected, rtol=1e-5, atol=1e-6)

    model.zero_grad()
    terms["cycle"].backward()  # the cycle term alone reaches every stage after the segmentation
    for stage in ("encoder", "refine_encoder", "refine_head"):
        grads = [p.grad for name, p in model.named_parameters() if name.startswith(stage + ".")]
        assert any(g is not None and g.abs().sum() > 0 for g in grads), stage
    # The segmentation learns from its own losses only: its box-aware outputs enter the stages
    # detached (autolabel.model.m2track) and its mask is a hard decision.
    seg_grads = [p.grad for name, p in model.named_parameters() if name.startswith("segmentation.")]
    assert all(g is None or g.abs().sum() == 0 for g in seg_grads)

    no_cycle = semim_loss(model, criterion, batch, cycle_weight=0.0, search=SEARCH)
    assert "cycle" not in no_cycle and no_cycle["loss"] is no_cycle["forward"]


def test_per_set_weights_average_each_set_on_its_own() -> None:
    weight = torch.tensor([1.0, 1.0, 0.1, 0.1, 0.1, 0.1])
    unlabelled = torch.tensor([False, False, True, True, True, True])
    torch.testing.assert_close(per_set_weights(weight, unlabelled), torch.tensor([3.0, 3.0, 0.15, 0.15, 0.15, 0.15]))
    torch.testing.assert_close(per_set_weights(torch.ones(4), torch.zeros(4, dtype=torch.bool)), torch.ones(4))
    only_pseudo = per_set_weights(torch.full((4,), 0.1), torch.ones(4, dtype=torch.bool))
    torch.testing.assert_close(only_pseudo, torch.full((4,), 0.1))


class _RecordingAdam(torch.optim.Adam):
    """Adam that records the global gradient norm it is asked to step with (after clipping)."""

    def __init__(self, params, **kwargs) -> None:
        super().__init__(params, **kwargs)
        self.norms: list[float] = []

    def step(self, closure=None):
        grads = [p.grad for group in self.param_groups for p in group["params"] if p.grad is not None]
        self.norms.append(float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))))
        return super().step(closure)


def test_the_gradient_norm_is_clipped(scenes, one_thread: None) -> None:
    torch.manual_seed(0)
    model, criterion = build_model(TINY.model), build_criterion(TINY.model)
    optimizer = _RecordingAdam(model.parameters(), lr=1e-3)
    scaler = torch.amp.GradScaler("cpu", enabled=False)
    batches = _batches(scenes, 3)
    objective = SemimObjective(criterion, cycle_weight=0.1, search=SEARCH)
    stats = train_one_epoch(model, objective, batches, optimizer, torch.device("cpu"), scaler, 1, False,
                            grad_clip_norm=0.5)  # fmt: skip
    assert stats.steps == 3 and stats.samples == 24
    assert stats.grad_norm > 0.5  # an untrained network's gradients are larger than that ...
    assert len(optimizer.norms) == 3 and max(optimizer.norms) <= 0.5 * (1 + 1e-4)  # ... and got clipped
    assert stats.counts["cycle_samples"] == sum(len(b.cycle_start_points) for b in batches)
    assert stats.counts["unlabelled_samples"] == sum(int(b.unlabelled.sum()) for b in batches)
    assert np.isfinite(stats.losses["cycle"]) and stats.losses["loss"] > stats.losses["forward"]


def _config(**overrides) -> SemimConfig:
    train = replace(TINY.train, batch_size=16, max_steps_per_epoch=2, lr_decay_epochs=1)
    return replace(TINY, **{"categories": ("all",), "train": train, **overrides})


def test_mixed_train_runs_logs_and_writes_a_self_describing_checkpoint(scenes, tmp_path: Path) -> None:
    labelled, pseudo = scenes
    config = _config()
    parent = tmp_path / "parent.pt"
    parent.write_bytes(b"the pre-trained model")

    def run(out: Path, workers: int):
        train = replace(config.mixed_config(), epochs=2, num_workers=workers)
        return mixed_train([labelled], [pseudo], config.model, train, config, out, parent=parent, progress=False)

    result = run(tmp_path / "a.pt", workers=0)
    assert len(result.history) == 2 and all(np.isfinite(row["loss"]) for row in result.history)
    assert all(row["cycle"] > 0 and row["grad_norm"] > 0 for row in result.history)
    with open(result.log, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0]) == MIXED_LOG_COLUMNS and len(rows) == 2

    loaded = load_checkpoint(result.checkpoint)
    assert loaded.meta.epoch == 2 and loaded.model_config == config.model
    assert loaded.train_config.grad_clip_norm == 1.0  # the mixed stage clips at 1
    ids = loaded.meta.data.pair_ids
    assert sum(i.startswith("lab/") for i in ids) == 27 and sum(i.startswith("pseudo:unl/") for i in ids) == 27
    provenance = loaded.meta.provenance
    assert provenance["stage"] == "semim_mixed" and provenance["semim_round"] == 1
    assert provenance["parent"] == str(parent) and len(provenance["parent_sha256"]) == 64
    assert provenance["labelled"]["sequences"] == ["lab"] and provenance["pseudo"]["sequences"] == ["unl"]
    assert config_from_dict(SemimConfig, provenance["semim_config"]) == config

    again = run(tmp_path / "b.pt", workers=1)  # deterministic on the CPU, whatever the loader workers
    assert [row["loss"] for row in again.history] == [row["loss"] for row in result.history]
    for name, tensor in result.model.state_dict().items():
        torch.testing.assert_close(again.model.state_dict()[name], tensor, rtol=0, atol=0, msg=name)


def test_mixed_train_needs_pairs_in_both_sets(scenes, tmp_path: Path) -> None:
    labelled, pseudo = scenes
    config = _config(categories=("Cyclist",))
    with pytest.raises(InputError, match="no labelled training pair of Cyclist"):
        mixed_train([labelled], [pseudo], config.model, config.mixed_config(), config, tmp_path / "m.pt")
    config = _config()
    one_frame = [replace(pseudo, tracks=tuple(replace(t, frames=t.frames[:1], boxes=t.boxes[:1], scores=None)
                                              for t in pseudo.tracks))]  # fmt: skip
    with pytest.raises(InputError, match="no pseudo-labelled training pair"):
        mixed_train([labelled], one_frame, config.model, config.mixed_config(), config, tmp_path / "m.pt")
    assert not (tmp_path / "m.pt").exists()


def test_mixed_train_keeps_only_the_confident_prefix_of_each_pseudo_track(scenes, tmp_path: Path) -> None:
    labelled, pseudo = scenes
    # Scores 0.5, 0.5, 0.5, 0.05, 0.5, ...: with a floor of 0.2 each track keeps frames 0-2, whose
    # pairs (gaps of 1 and 2 frames) are 0-1, 1-2 and 0-2.
    low = [replace(t, scores=np.where(np.arange(len(t)) == 3, 0.05, t.scores)) for t in pseudo.tracks]
    scored = replace(pseudo, tracks=tuple(low))
    config = _config(pseudo_min_confidence=0.2)
    result = mixed_train([labelled], [scored], config.model, config.mixed_config(), config, tmp_path / "c.pt",
                         progress=False)  # fmt: skip
    pseudo_ids = [i for i in load_checkpoint(result.checkpoint).meta.data.pair_ids if i.startswith("pseudo:")]
    assert sorted(i.rsplit("/", 1)[1] for i in pseudo_ids) == sorted(["0-1", "1-2", "0-2"] * len(pseudo.tracks))
    assert result.provenance["pseudo"]["pairs"] == len(pseudo_ids)
    with pytest.raises(InputError, match=r"no pseudo-labelled training pair .* first score below 0\.6"):
        strict = _config(pseudo_min_confidence=0.6)
        mixed_train([labelled], [scored], strict.model, strict.mixed_config(), strict, tmp_path / "s.pt")


def test_mixed_train_keeps_only_the_leading_frames_of_each_pseudo_track(scenes, tmp_path: Path) -> None:
    labelled, pseudo = scenes
    config = _config(pseudo_max_frames=3)  # frames 0-2 of each track: pairs 0-1, 1-2 and 0-2
    result = mixed_train([labelled], [pseudo], config.model, config.mixed_config(), config, tmp_path / "w.pt",
                         progress=False)  # fmt: skip
    pseudo_ids = [i for i in load_checkpoint(result.checkpoint).meta.data.pair_ids if i.startswith("pseudo:")]
    assert sorted(i.rsplit("/", 1)[1] for i in pseudo_ids) == sorted(["0-1", "1-2", "0-2"] * len(pseudo.tracks))
    assert result.provenance["semim_config"]["pseudo_max_frames"] == 3
    with pytest.raises(ConfigError, match="pseudo_max_frames"):
        _config(pseudo_max_frames=1)


def test_mixed_init_parent_fine_tunes_the_parent_and_refuses_another_network(scenes, tmp_path: Path) -> None:
    labelled, pseudo = scenes
    config = replace(_config(), mixed_init="parent")
    train = replace(config.mixed_config(), epochs=1, max_steps_per_epoch=1, lr=1e-12)
    scratch = mixed_train([labelled], [pseudo], config.model, train, replace(config, mixed_init="scratch"),
                          tmp_path / "parent.pt", progress=False)  # fmt: skip
    # A second, differently seeded run started from that checkpoint: with a vanishing learning
    # rate it ends where the parent was (BatchNorm statistics aside), not at its own seed's weights.
    tuned = mixed_train([labelled], [pseudo], config.model, replace(train, seed=7), config, tmp_path / "tuned.pt",
                        parent=tmp_path / "parent.pt", progress=False)  # fmt: skip
    parent = load_checkpoint(tmp_path / "parent.pt").model.state_dict()
    for name, tensor in tuned.model.state_dict().items():
        if "running" not in name and "num_batches" not in name:
            torch.testing.assert_close(tensor, parent[name], rtol=0, atol=1e-6, msg=name)
    assert scratch.model is not tuned.model
    other = replace(config, model=replace(config.model, points_per_frame=32))
    with pytest.raises(InputError, match="the parent's network differs"):
        mixed_train([labelled], [pseudo], other.model, train, other, tmp_path / "x.pt", parent=tmp_path / "parent.pt")
    with pytest.raises(InputError, match="needs the parent checkpoint"):
        mixed_train([labelled], [pseudo], config.model, train, config, tmp_path / "y.pt")
    # The pipeline's step fine-tunes the parent's network whatever the preset's is (the cpu SEMIM
    # preset on the shipped cpu-wide model); from scratch it trains the preset's.
    assert mixed_network(other, tmp_path / "parent.pt") == config.model
    assert mixed_network(replace(other, mixed_init="scratch"), tmp_path / "parent.pt") == other.model
    stepped = pipeline_mixed_train([labelled], [pseudo], replace(other, train=train), tmp_path / "z.pt",
                                   tmp_path / "parent.pt", progress=False)  # fmt: skip
    assert load_checkpoint(stepped).model_config == config.model


@pytest.mark.slow
def test_a_resumed_mixed_stage_ends_bit_identical_to_an_uninterrupted_one(scenes, tmp_path: Path) -> None:
    labelled, pseudo = scenes
    config = replace(_config(), mixed_init="scratch")
    parent = tmp_path / "parent.pt"
    parent.write_bytes(b"the pre-trained model")

    def run(out: str, epochs: int, resume: Path | None = None):
        train = replace(config.mixed_config(), epochs=epochs)
        return mixed_train([labelled], [pseudo], config.model, train, config, tmp_path / out, parent=parent,
                           resume=resume, progress=False)  # fmt: skip

    straight = run("straight.pt", epochs=2)
    half = run("half.pt", epochs=1)
    resumed = run("resumed.pt", epochs=2, resume=half.checkpoint)
    assert [s.epoch for s in resumed.epochs] == [2] and [row["epoch"] for row in resumed.history] == [1, 2]
    for name in ("loss", "forward", "cycle", "grad_norm", "cycle_samples", "lr"):
        assert [row[name] for row in resumed.history] == [row[name] for row in straight.history], name
    assert straight.history[1]["cycle_samples"] > 0  # the cycle term took part in both epochs
    for name, tensor in straight.model.state_dict().items():
        torch.testing.assert_close(resumed.model.state_dict()[name], tensor, rtol=0, atol=0, msg=name)
    meta = load_checkpoint(resumed.checkpoint).meta
    assert meta.epoch == 2 and meta.provenance["stage"] == "semim_mixed"
    steps = {int(state["step"]) for state in meta.optimizer_state["state"].values()}
    assert steps == {sum(int(row["steps"]) for row in straight.history)}  # Adam went on, did not restart
