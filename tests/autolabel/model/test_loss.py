"""TrackingCriterion: eq. (loss_full) terms, weights, yaw wrapping, padding and per-sample weights."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from autolabel.model.config import LossConfig
from autolabel.model.inputs import TrackerOutput, TrainingTargets
from autolabel.model.loss import TrackingCriterion
from tests.autolabel.model.synthetic_pairs import synthetic_pair

M2TRACK_TERMS = {"seg", "motion_cls", "box_aware", "motion", "prev", "coarse", "box", "loss"}


def _perfect_output(targets: TrainingTargets) -> TrackerOutput:
    """What a perfect M²-Track would predict: confident correct logits, exact regressions."""
    margin = 40.0  # cross-entropy of a 40-logit margin is ~4e-18
    seg_logits = torch.nn.functional.one_hot(targets.seg_label, 2).float() * margin
    motion_logits = torch.nn.functional.one_hot(targets.dynamic, 2).float() * margin
    return TrackerOutput(
        box=targets.cur_pose.clone(),
        motion_rtm=targets.motion_rtm.clone(),
        seg_logits=seg_logits,
        box_aware=targets.box_aware.clone(),
        motion_logits=motion_logits,
        prev_pose=targets.prev_pose.clone(),
        coarse_pose=targets.cur_pose.clone(),
    )


@pytest.fixture()
def pair() -> tuple[torch.Tensor, TrainingTargets]:
    inputs, targets = synthetic_pair(batch=4, points_per_frame=32, seed=11, padding=4)
    return inputs.valid, targets


def test_perfect_predictions_cost_nothing(pair: tuple[torch.Tensor, TrainingTargets]) -> None:
    valid, targets = pair
    losses = TrackingCriterion(LossConfig())(_perfect_output(targets), targets, valid)
    assert set(losses) == M2TRACK_TERMS
    for name, value in losses.items():
        assert value.item() == pytest.approx(0.0, abs=1e-6), name


@pytest.mark.parametrize(
    ("field", "term"),
    [
        ("box", "box"),
        ("coarse_pose", "coarse"),
        ("prev_pose", "prev"),
        ("motion_rtm", "motion"),
        ("box_aware", "box_aware"),
        ("seg_logits", "seg"),
        ("motion_logits", "motion_cls"),
    ],
)
def test_each_error_shows_in_its_own_term(
    field: str, term: str, pair: tuple[torch.Tensor, TrainingTargets]
) -> None:
    valid, targets = pair
    criterion = TrackingCriterion(LossConfig())
    perfect = _perfect_output(targets)
    wrong = getattr(perfect, field).clone()
    if field.endswith("logits"):
        wrong = wrong.flip(-1)  # confidently wrong class
    else:
        wrong[..., 0] += 0.5  # half a metre off in x
    losses = criterion(replace(perfect, **{field: wrong}), targets, valid)
    if field.endswith("logits"):
        assert losses[term].item() > 10.0
    else:  # Huber of 0.5 in one of the 4 (pose) or 9 (box-aware) channels
        channels = 9 if field == "box_aware" else 4
        assert losses[term].item() == pytest.approx(0.5 * 0.5**2 / channels, rel=1e-5)
    others = {name: value.item() for name, value in losses.items() if name not in (term, "loss")}
    assert max(others.values()) < 1e-6
    weights = criterion.weight_dict
    assert losses["loss"].item() == pytest.approx(weights[term] * losses[term].item(), rel=1e-6)


def test_regression_is_huber_of_the_error() -> None:
    targets = synthetic_pair(batch=2, points_per_frame=8, seed=12)[1]
    output = TrackerOutput(
        box=targets.cur_pose + torch.tensor([0.4, 0.0, 0.0, 0.0]), motion_rtm=targets.motion_rtm
    )
    small = TrackingCriterion(LossConfig())(output, targets)["box"].item()
    assert small == pytest.approx(0.5 * 0.4**2 / 4, rel=1e-5)  # quadratic below delta, mean of 4
    output = TrackerOutput(
        box=targets.cur_pose + torch.tensor([3.0, 0.0, 0.0, 0.0]), motion_rtm=targets.motion_rtm
    )
    large = TrackingCriterion(LossConfig())(output, targets)["box"].item()
    assert large == pytest.approx((3.0 - 0.5) / 4, rel=1e-5)  # linear above delta


def test_yaw_error_is_wrapped() -> None:
    targets = synthetic_pair(batch=2, points_per_frame=8, seed=13)[1]
    targets.cur_pose[:, 3] = -math.pi + 0.01
    across = targets.cur_pose.clone()
    across[:, 3] = math.pi - 0.01  # 0.02 rad away across the +-pi seam
    near = targets.cur_pose.clone()
    near[:, 3] += 0.02
    criterion = TrackingCriterion(LossConfig())
    loss_across = criterion(TrackerOutput(box=across, motion_rtm=targets.motion_rtm), targets)["box"]
    loss_near = criterion(TrackerOutput(box=near, motion_rtm=targets.motion_rtm), targets)["box"]
    assert loss_across.item() == pytest.approx(loss_near.item(), rel=1e-3)
    assert loss_across.item() == pytest.approx(0.5 * 0.02**2 / 4, rel=1e-3)


def test_padding_points_are_ignored(pair: tuple[torch.Tensor, TrainingTargets]) -> None:
    valid, targets = pair
    criterion = TrackingCriterion(LossConfig())
    output = _perfect_output(targets)
    seg_logits, box_aware = output.seg_logits.clone(), output.box_aware.clone()
    seg_logits[~valid] = seg_logits[~valid].flip(-1)
    box_aware[~valid] += 5.0
    losses = criterion(replace(output, seg_logits=seg_logits, box_aware=box_aware), targets, valid)
    assert losses["seg"].item() < 1e-6 and losses["box_aware"].item() < 1e-6
    # Without the mask the same errors count.
    assert criterion(replace(output, seg_logits=seg_logits, box_aware=box_aware), targets)["seg"].item() > 0.1


def test_per_sample_weights_scale_the_terms(pair: tuple[torch.Tensor, TrainingTargets]) -> None:
    valid, targets = pair
    criterion = TrackingCriterion(LossConfig())
    output = TrackerOutput(box=targets.cur_pose + 0.3, motion_rtm=targets.motion_rtm)
    full = criterion(output, targets, valid)["box"].item()
    weighted = replace(targets, weight=torch.tensor([1.0, 1.0, 0.5, 0.5]))
    assert criterion(output, weighted, valid)["box"].item() == pytest.approx(0.75 * full, rel=1e-6)
    ignored = replace(targets, weight=torch.zeros(4))
    assert criterion(output, ignored, valid)["loss"].item() == 0.0


def test_lambdas_weight_the_total(pair: tuple[torch.Tensor, TrainingTargets]) -> None:
    valid, targets = pair
    output = _perfect_output(targets)
    output = replace(output, seg_logits=output.seg_logits.flip(-1) * 0.01, box=output.box + 0.2)
    config = LossConfig(seg_weight=0.3, regression_weight=2.0)
    losses = TrackingCriterion(config)(output, targets, valid)
    expected = 0.3 * losses["seg"] + 2.0 * losses["box"]
    assert losses["loss"].item() == pytest.approx(expected.item(), rel=1e-5, abs=1e-6)


def test_mvanilla_output_is_supervised_by_its_box_only() -> None:
    targets = synthetic_pair(batch=2, points_per_frame=8, seed=14)[1]
    output = TrackerOutput(box=targets.cur_pose + 0.1, motion_rtm=torch.zeros(2, 4))
    losses = TrackingCriterion(LossConfig())(output, targets)
    assert set(losses) == {"box", "loss"}
    assert losses["loss"].item() == pytest.approx(losses["box"].item())


def test_box_aware_distances_are_regressed_on_target_points_unless_all_are_asked_for(
    pair: tuple[torch.Tensor, TrainingTargets],
) -> None:
    valid, targets = pair
    assert 0 < int(targets.seg_label.sum()) < int(valid.sum())
    output = _perfect_output(targets)
    background = output.box_aware.clone()
    background[targets.seg_label == 0] += 2.0
    wrong = replace(output, box_aware=background)
    target_only = TrackingCriterion(LossConfig())(wrong, targets, valid)
    every_point = TrackingCriterion(LossConfig(box_aware_points="all"))(wrong, targets, valid)
    assert target_only["box_aware"].item() < 1e-6 and every_point["box_aware"].item() > 0.1
    on_target = output.box_aware.clone()
    on_target[targets.seg_label == 1] += 0.5
    losses = TrackingCriterion(LossConfig())(replace(output, box_aware=on_target), targets, valid)
    # Samples without a target point contribute 0 to the batch mean.
    with_targets = (targets.seg_label.sum(dim=1) > 0).float().mean().item()
    assert losses["box_aware"].item() == pytest.approx(with_targets * 0.5 * 0.5**2, rel=1e-5)
