"""The cycle-consistent loss: its box term, and forward-backward tracking through a network."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from autolabel.geometry import apply_rtm, box_to_world
from autolabel.model.build import build_model
from autolabel.model.config import model_preset
from autolabel.model.inputs import ModelInputs, TrackerOutput
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.cycle_loss import batch_norm_frozen, cycle_box_loss, cycle_consistency

N_POINTS = 64  # object points per frame = points sampled per frame, so every point is used once
SEARCH = SearchRegionConfig(n_prev=N_POINTS, n_cur=N_POINTS)
START_BOX = np.array([12.0, -4.0, -0.9, 1.8, 4.2, 1.5, 0.7])
MOTION = np.array([0.8, 0.3, 0.0])  # the object's motion, in the start box's frame (no turn)


def test_cycle_box_loss_is_zero_for_identical_boxes_and_positive_otherwise() -> None:
    boxes = torch.tensor([[1.0, 2.0, -0.5, 1.8, 4.2, 1.5, 0.3], [5.0, -1.0, -0.9, 0.7, 0.9, 1.8, -2.0]])
    assert cycle_box_loss(boxes, boxes.clone()).item() == 0.0
    moved = boxes.clone()
    moved[0, 0] += 0.5  # Huber(0.5) = 0.125, one of 4 terms of one of 2 samples
    assert cycle_box_loss(boxes, moved).item() == pytest.approx(0.125 / 4 / 2)
    resized = boxes.clone()
    resized[:, 3:6] *= 2  # size is not penalised
    assert cycle_box_loss(boxes, resized).item() == 0.0
    far = boxes.clone()
    far[1, 1] += 3.0  # linear beyond delta: 3 - 0.5
    assert cycle_box_loss(boxes, far).item() == pytest.approx(2.5 / 4 / 2)


def test_cycle_box_loss_compares_sin_yaw_and_takes_poses_and_weights() -> None:
    start = torch.tensor([[0.0, 0.0, 0.0, math.pi - 0.01]])
    wrapped = torch.tensor([[0.0, 0.0, 0.0, -math.pi + 0.01]])
    assert cycle_box_loss(start, wrapped).item() < 1e-4  # sin(pi - e) ~ sin(-pi + e) up to 2e
    turned = torch.tensor([[0.0, 0.0, 0.0, math.pi / 2]])
    expected = 0.5 * (1.0 - math.sin(math.pi - 0.01)) ** 2 / 4
    assert cycle_box_loss(start, turned).item() == pytest.approx(expected, rel=1e-5)
    weighted = cycle_box_loss(start.repeat(2, 1), torch.cat([turned, start]), weight=torch.tensor([0.1, 1.0]))
    assert weighted.item() == pytest.approx(0.1 * expected / 2, rel=1e-5)
    with pytest.raises(ValueError):
        cycle_box_loss(torch.zeros(2, 7), torch.zeros(2, 4))


def test_cycle_box_loss_gradient_flows() -> None:
    start = torch.tensor([[1.0, 2.0, -0.5, 1.8, 4.2, 1.5, 0.3]], dtype=torch.float64)
    back = (
        start + torch.tensor([[0.2, -0.1, 0.05, 0.0, 0.0, 0.0, 0.1]], dtype=torch.float64)
    ).requires_grad_()
    cycle_box_loss(start, back).backward()
    grad = back.grad[0]
    assert torch.all(grad[:3] != 0) and grad[6] != 0
    assert torch.all(grad[3:6] == 0)
    np.testing.assert_allclose(grad[:3].numpy(), [0.2 / 4, -0.1 / 4, 0.05 / 4], rtol=1e-6)


class CentroidPoseNet(torch.nn.Module):
    """Puts the box at ``scale`` times the centroid of the frame-t points (yaw 0); scale 1 is exact
    for an object whose points are symmetric about its centre, wherever the reference box sits."""

    def __init__(self, scale: float) -> None:
        super().__init__()
        self.scale = torch.nn.Parameter(torch.tensor(scale))

    def forward(self, inputs: ModelInputs) -> TrackerOutput:
        cur = inputs.points[:, inputs.n_prev :]
        valid = inputs.valid[:, inputs.n_prev :].unsqueeze(-1).to(cur.dtype)
        centroid = (cur * valid).sum(1) / valid.sum(1).clamp_min(1.0)
        pose = torch.cat([self.scale * centroid, torch.zeros_like(centroid[:, :1])], dim=1)
        return TrackerOutput(box=pose, motion_rtm=pose)


def object_points(box: np.ndarray, seed: int) -> torch.Tensor:
    """(N_POINTS, 4) float32 points filling ``box``, symmetric about its centre (so centroid = centre)."""
    half = np.random.default_rng(seed).uniform(-0.45, 0.45, (N_POINTS // 2, 3)) * box[[4, 3, 5]]
    local = np.concatenate([half, -half])
    return torch.from_numpy(np.column_stack([box_to_world(local, box), np.ones(N_POINTS)]).astype(np.float32))


def two_frames() -> tuple[list[torch.Tensor], list[torch.Tensor], torch.Tensor]:
    moved = apply_rtm(START_BOX, np.append(MOTION, 0.0))
    return [object_points(START_BOX, 0)], [object_points(moved, 1)], torch.from_numpy(START_BOX[None])


def test_perfect_tracker_has_zero_cycle_loss() -> None:
    start_points, other_points, start = two_frames()
    result = cycle_consistency(CentroidPoseNet(1.0), start_points, other_points, start, SEARCH)
    assert result.loss.item() < 1e-10
    expected_forward = apply_rtm(START_BOX, np.append(MOTION, 0.0))
    np.testing.assert_allclose(result.forward_boxes.detach().numpy()[0, :3], expected_forward[:3], atol=1e-5)
    np.testing.assert_allclose(result.back_tracked.detach().numpy()[0, :3], START_BOX[:3], atol=1e-5)


def test_cycle_gradient_goes_through_the_backward_points() -> None:
    """For pose = s * centroid: forward s d, backward -s^2 d, so the cycle misses by (s - s^2) d and
    L = (s - s^2)^2 |d|^2 / 8. Its derivative (1 - 2 s) (s - s^2) |d|^2 / 4 needs the backward
    points' dependence on the forward box; with that path cut it would be s (1 - s)^2 |d|^2 / 4."""
    start_points, other_points, start = two_frames()
    s = 0.8
    network = CentroidPoseNet(s)
    result = cycle_consistency(network, start_points, other_points, start, SEARCH)
    d2 = float(MOTION @ MOTION)
    assert result.loss.item() == pytest.approx((s - s * s) ** 2 * d2 / 8, rel=1e-4)
    result.loss.backward()
    assert network.scale.grad.item() == pytest.approx((1 - 2 * s) * (s - s * s) * d2 / 4, rel=1e-3)


def test_cycle_loss_back_propagates_into_m2track() -> None:
    config = replace(model_preset("cpu", "m2track"), points_per_frame=128)
    network = build_model(config).eval()  # eval: batch statistics of 2 samples are not the point here
    search = SearchRegionConfig(n_prev=config.points_per_frame, n_cur=config.points_per_frame)
    rng = np.random.default_rng(3)
    ground = np.column_stack([rng.uniform(0, 30, (800, 2)) - [0, 15], np.full(800, -1.7), np.zeros(800)])
    start_points, other_points, start = two_frames()
    background = torch.from_numpy(ground.astype(np.float32))
    first = [torch.cat([start_points[0], background])] * 2
    second = [torch.cat([other_points[0], background])] * 2
    boxes = start.repeat(2, 1)
    boxes[1, 6] += 0.3
    result = cycle_consistency(network, first, second, boxes, search, torch.Generator().manual_seed(0))
    assert torch.isfinite(result.loss) and result.loss.item() > 0
    result.loss.backward()
    # Every stage after the segmentation learns from the cycle; the segmentation learns from its
    # own losses only (its box-aware outputs enter the stages detached, its mask is a hard decision).
    named = [(name, p.grad) for name, p in network.named_parameters() if p.requires_grad]
    grads = [g for name, g in named if not name.startswith("segmentation.")]
    assert all(g is not None and torch.all(torch.isfinite(g)) for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    assert all(g is None for name, g in named if name.startswith("segmentation."))


def _m2track_pair_batch(n: int) -> tuple[torch.nn.Module, SearchRegionConfig, list, list, torch.Tensor]:
    config = replace(model_preset("cpu", "m2track"), points_per_frame=128)
    torch.manual_seed(0)
    network = build_model(config).train()
    search = SearchRegionConfig(n_prev=config.points_per_frame, n_cur=config.points_per_frame)
    rng = np.random.default_rng(3)
    ground = torch.from_numpy(
        np.column_stack([rng.uniform(0, 30, (800, 2)) - [0, 15], np.full(800, -1.7), np.zeros(800)]).astype(np.float32)
    )
    start_points, other_points, start = two_frames()
    boxes = start.repeat(n, 1)
    boxes[:, 6] += torch.linspace(0.0, 0.05, n, dtype=boxes.dtype)  # nearly alike samples: tiny batch variance
    first, second = [torch.cat([start_points[0], ground])] * n, [torch.cat([other_points[0], ground])] * n
    return network, search, first, second, boxes


def _grad_norm(network: torch.nn.Module) -> float:
    norms = [p.grad.norm() for p in network.parameters() if p.grad is not None]
    return float(torch.linalg.vector_norm(torch.stack(norms)))


def test_frozen_batch_norm_keeps_the_cycle_gradient_of_two_samples_small_and_the_statistics_unchanged() -> None:
    """BatchNorm over 2 nearly alike cycle samples divides by a tiny batch variance: the gradient explodes."""
    network, search, first, second, boxes = _m2track_pair_batch(2)
    result = cycle_consistency(network, first, second, boxes, search, torch.Generator().manual_seed(0))
    result.loss.backward()
    batch_statistics = _grad_norm(network)

    network.zero_grad()
    norms = [m for m in network.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    before = [m.running_mean.clone() for m in norms]
    with batch_norm_frozen(network):
        assert not any(m.training for m in norms) and network.training  # only the norms change mode
        frozen = cycle_consistency(network, first, second, boxes, search, torch.Generator().manual_seed(0))
    frozen.loss.backward()
    assert all(m.training for m in norms)
    assert all(torch.equal(b, m.running_mean) for b, m in zip(before, norms, strict=True))
    assert np.isfinite(_grad_norm(network)) and _grad_norm(network) * 100 < batch_statistics


def test_a_given_forward_pose_replaces_the_forward_pass() -> None:
    """Every point is used once (N_POINTS per frame), so the passes see the same points in any order."""
    start_points, other_points, start = two_frames()
    network = CentroidPoseNet(0.8)
    full = cycle_consistency(network, start_points, other_points, start, SEARCH)
    forward_pose = torch.cat([0.8 * torch.tensor(MOTION[None], dtype=torch.float32), torch.zeros(1, 1)], dim=1)
    given = cycle_consistency(network, start_points, other_points, start, SEARCH, forward_pose=forward_pose)
    assert given.loss.item() == pytest.approx(full.loss.item(), rel=1e-4)
    with pytest.raises(ValueError, match="forward_pose"):
        cycle_consistency(network, start_points, other_points, start, SEARCH, forward_pose=torch.zeros(2, 4))
