"""Per-box confidence as the weight of a pseudo-labelled pair in L_forward (pseudo_weighting "confidence")."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from autolabel.config import config_from_dict
from autolabel.data.types import LabelledSequence
from autolabel.model.build import build_criterion, build_model
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.config import SemimConfig, semim_preset
from autolabel.semi.delete_cut_paste import MotionAugmentConfig
from autolabel.semi.mixed_dataset import MixedCollator, MixedPairDataset, pseudo_pair_specs
from autolabel.semi.mixed_training import mixed_train
from autolabel.semi.semim_objective import semim_loss
from autolabel.train.pairs import PairConfig, build_pair_specs, data_fingerprint
from tests.autolabel.semi.pseudo_scenes import labelled_and_pseudo

TINY = semim_preset("tiny")
SEARCH = SearchRegionConfig(n_prev=64, n_cur=64)
LAMBDA = 0.1
PAIRS = PairConfig(max_gap=1)
SCORES = np.array([1.0, 0.8, 0.0, 0.6, 0.9, 0.4])  # every pseudo track's per-frame confidence, 6 frames


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def scenes() -> tuple[LabelledSequence, LabelledSequence]:
    labelled, pseudo = labelled_and_pseudo(n_frames=6)
    tracks = tuple(replace(t, scores=SCORES[t.frames]) for t in pseudo.tracks)
    return labelled, LabelledSequence(pseudo.sequence, tracks)


def test_each_pair_weighs_lambda_times_its_lower_box_score(scenes) -> None:
    _, pseudo = scenes
    uniform = pseudo_pair_specs([pseudo], PAIRS, LAMBDA)
    weighted = pseudo_pair_specs([pseudo], PAIRS, LAMBDA, by_confidence=True)
    assert [s.pair_id for s in weighted] == [s.pair_id for s in uniform] and len(weighted) > 3
    assert all(s.weight == LAMBDA for s in uniform)
    for spec in weighted:
        expected = LAMBDA * min(SCORES[spec.prev_frame], SCORES[spec.cur_frame])
        assert spec.weight == pytest.approx(expected), spec.pair_id
    assert any(s.weight == 0 for s in weighted) and len({round(s.weight, 6) for s in weighted}) >= 3


def _batch(scenes, by_confidence: bool):
    """Every labelled and pseudo pair of the scenes in one batch: no augmentation, no delete-cut-paste."""
    labelled, pseudo = scenes
    labelled_specs = build_pair_specs([labelled], PAIRS)[:6]
    pseudo_specs = pseudo_pair_specs([pseudo], PAIRS, LAMBDA, by_confidence)
    dataset = MixedPairDataset([labelled], [pseudo], labelled_specs, pseudo_specs, None, SEARCH,
                               MotionAugmentConfig(probability=0.0))  # fmt: skip
    return MixedCollator(SEARCH)([dataset[i] for i in range(len(dataset))]), pseudo_specs


def _forward_and_grads(model, criterion, batch) -> tuple[torch.Tensor, list[torch.Tensor]]:
    model.zero_grad()
    terms = semim_loss(model, criterion, batch, cycle_weight=0.0, search=SEARCH)
    terms["forward"].backward()
    return terms["forward"].detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]


def test_the_confidence_scales_each_pseudo_pairs_forward_term(scenes) -> None:
    torch.manual_seed(0)
    model, criterion = build_model(TINY.model).train(), build_criterion(TINY.model)
    batch, specs = _batch(scenes, by_confidence=True)
    weights = torch.tensor([s.weight for s in specs], dtype=torch.float32)
    torch.testing.assert_close(batch.targets.weight[batch.unlabelled], weights)
    forward, _ = _forward_and_grads(model, criterion, batch)

    # Each pair's own criterion value, from the same (train-mode) forward of the whole batch.
    output, size = model(batch.inputs), batch.unlabelled.numel()

    def single(i: int) -> torch.Tensor:
        one_hot = torch.zeros(size)
        one_hot[i] = 1.0
        return criterion(output, replace(batch.targets, weight=one_hot), batch.inputs.valid)["loss"] * size

    losses = torch.stack([single(i) for i in range(size)]).detach()
    labelled = ~batch.unlabelled
    expected = losses[labelled].mean() + (weights * losses[batch.unlabelled]).sum() / len(weights)
    torch.testing.assert_close(forward, expected, rtol=1e-5, atol=1e-6)
    uniform, _ = _batch(scenes, by_confidence=False)
    forward_uniform, _ = _forward_and_grads(model, criterion, uniform)
    assert float(forward) < float(forward_uniform)  # the scores (mean 0.56) weigh every pseudo pair down


def test_a_box_scored_zero_gives_no_gradient(scenes) -> None:
    """Moving the target of a pair whose box was scored 0 changes neither L_forward nor any gradient;
    moving one scored above 0 changes both."""
    torch.manual_seed(0)
    model, criterion = build_model(TINY.model).train(), build_criterion(TINY.model)
    batch, specs = _batch(scenes, by_confidence=True)
    offset = int((~batch.unlabelled).sum())
    zero = offset + next(i for i, s in enumerate(specs) if s.weight == 0)
    positive = offset + next(i for i, s in enumerate(specs) if s.weight > 0)
    forward, grads = _forward_and_grads(model, criterion, batch)

    def moved(row: int):
        cur_pose = batch.targets.cur_pose.clone()
        cur_pose[row, :2] += 1.0
        return replace(batch, targets=replace(batch.targets, cur_pose=cur_pose))

    forward_zero, grads_zero = _forward_and_grads(model, criterion, moved(zero))
    torch.testing.assert_close(forward_zero, forward, rtol=0, atol=0)
    for a, b in zip(grads, grads_zero, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    forward_positive, grads_positive = _forward_and_grads(model, criterion, moved(positive))
    assert float(forward_positive) > float(forward)
    assert any(not torch.equal(a, b) for a, b in zip(grads, grads_positive, strict=True))


@pytest.mark.parametrize("weighting", ["uniform", "confidence"])
def test_mixed_train_weighs_pseudo_pairs_as_configured(scenes, tmp_path, weighting) -> None:
    """The checkpoint's pseudo-data fingerprint (pair ids and weights) is that of the configured weights."""
    labelled, pseudo = scenes
    train = replace(TINY.train, batch_size=8, max_steps_per_epoch=1)
    config = replace(TINY, categories=("all",), train=train, pseudo_weighting=weighting)
    result = mixed_train([labelled], [pseudo], config.model, config.mixed_config(), config, tmp_path / "m.pt",
                         progress=False)  # fmt: skip
    by_confidence = weighting == "confidence"
    expected = pseudo_pair_specs([pseudo], train.pairs, config.unlabelled_weight, by_confidence)
    assert result.provenance["pseudo"]["fingerprint"] == data_fingerprint(expected)
    assert result.provenance["pseudo"]["pairs"] == len(expected)
    assert config_from_dict(SemimConfig, result.provenance["semim_config"]).pseudo_weighting == weighting
