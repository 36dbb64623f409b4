"""Batched yaw ICP and the crops it runs on, against known transforms and a numpy reference."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.refine.batched_icp import BatchedIcpConfig, crop_around_boxes, surface_geometry, yaw_icp
from autolabel.refine.registration_fill import points_around
from tests.autolabel.refine.scenes import SIZE, visible_surface


def rotate(points: np.ndarray, yaw: float, shift: np.ndarray) -> np.ndarray:
    cos, sin = np.cos(yaw), np.sin(yaw)
    rotation = np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]])
    return points @ rotation.T + shift


@settings(max_examples=15, deadline=None)
@given(
    yaw=st.floats(-0.18, 0.18),  # within max_yaw_step_rad (0.2)
    dx=st.floats(-0.8, 0.8),
    dy=st.floats(-0.8, 0.8),
    seed=st.integers(0, 1000),
)
def test_icp_recovers_a_known_move_of_an_l_shaped_car(yaw: float, dx: float, dy: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    box = np.array([0.0, 0.0, 0.0, *SIZE, 0.0])
    template = visible_surface(np.array([-10.0, -6.0, 0.0, *SIZE, 0.0]), 300, rng, noise=0.0) - [-10.0, -6.0, 0.0]
    shift = np.array([dx, dy, 0.05])
    target = rotate(template, yaw, shift)  # the same surface, moved: an exact fit exists
    fit = yaw_icp(
        torch.tensor(template[None], dtype=torch.float32), torch.ones(1, 300),
        torch.tensor(target[None], dtype=torch.float32), torch.ones(1, 300, dtype=torch.bool), BatchedIcpConfig(),
    )  # fmt: skip
    rtm = fit.rtm[0].numpy()
    assert abs(rtm[3] - yaw) < 0.01
    np.testing.assert_allclose(rtm[:3], shift, atol=0.03)
    assert fit.fitness[0] > 0.95 and box[3] == SIZE[0]


def test_rows_of_a_batch_are_independent_and_an_empty_target_keeps_the_identity() -> None:
    rng = np.random.default_rng(1)
    template = visible_surface(np.array([-8.0, 5.0, 0.0, *SIZE, 0.0]), 200, rng, noise=0.0) - [-8.0, 5.0, 0.0]
    moves = [(0.1, np.array([0.5, 0.0, 0.0])), (-0.2, np.array([0.0, -0.6, 0.0]))]
    targets = np.stack([rotate(template, yaw, shift) for yaw, shift in moves] + [template])
    valid = torch.ones(3, 200, dtype=torch.bool)
    valid[2] = False
    source = torch.tensor(np.repeat(template[None], 3, axis=0), dtype=torch.float32)
    fit = yaw_icp(source, torch.ones(3, 200), torch.tensor(targets, dtype=torch.float32), valid, BatchedIcpConfig())
    for row, (yaw, shift) in enumerate(moves):
        assert abs(float(fit.rtm[row, 3]) - yaw) < 0.01
        np.testing.assert_allclose(fit.rtm[row, :3].numpy(), shift, atol=0.03)
    np.testing.assert_array_equal(fit.rtm[2].numpy(), np.zeros(4))
    assert float(fit.fitness[2]) == 0.0


def test_crops_hold_the_same_points_as_the_numpy_reference() -> None:
    rng = np.random.default_rng(2)
    sweep = rng.uniform([-20, -20, -2], [20, 20, 2], (20000, 3)).astype(np.float32)
    boxes = np.array([[3.0, 2.0, -0.5, 1.8, 4.2, 1.5, 0.7], [-6.0, 9.0, 0.0, 0.8, 0.8, 1.7, -2.5]])
    crop, valid = crop_around_boxes(torch.from_numpy(sweep), torch.from_numpy(boxes), 0.6, 0.2, capacity=4096)
    for row, box in enumerate(boxes):
        reference = points_around(sweep, box, 0.6, 0.2)
        mine = crop[row][valid[row]].numpy()
        assert len(mine) == len(reference) > 0
        order = np.lexsort(mine.T)
        np.testing.assert_allclose(mine[order], reference[np.lexsort(reference.T)], atol=1e-4)
    small, small_valid = crop_around_boxes(torch.from_numpy(sweep), torch.from_numpy(boxes), 0.6, 0.2, capacity=16)
    assert small_valid.sum(dim=1).tolist() == [16, 16]


def test_surface_geometry_finds_the_plane_normal_and_the_spacing() -> None:
    grid = np.stack(np.meshgrid(np.arange(10) * 0.2, np.arange(10) * 0.2, indexing="ij"), -1).reshape(-1, 2)
    plane = np.column_stack([grid, np.zeros(100)])  # z = 0, points 0.2 m apart
    spacing, normals = surface_geometry(torch.tensor(plane[None], dtype=torch.float32),
                                        torch.ones(1, 100, dtype=torch.bool), neighbours=6)  # fmt: skip
    assert abs(float(spacing[0]) - 0.2) < 1e-5
    np.testing.assert_allclose(normals[0, :, 2].abs().numpy(), 1.0, atol=1e-4)
