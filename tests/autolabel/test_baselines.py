"""Model-free baselines: zero motion and yaw-restricted ICP."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.baselines import IcpConfig, IcpTracker, ZeroMotionTracker, yaw_rigid_fit
from autolabel.data.types import Frame, Sequence
from autolabel.geometry import apply_rtm, box_to_world
from autolabel.tracking import ProposalBatch, TrackingConfig, TrackRequest, track

BOX = np.array([12.0, 5.0, -0.9, 1.8, 4.2, 1.5, 0.3])  # x y z w l h yaw, LiDAR frame


def car_surface(rng: np.random.Generator, n: int = 600) -> np.ndarray:
    """(N, 3) points on what a LiDAR sees of a 4.2 x 1.8 x 1.5 m car: one side, the rear, the roof."""
    length, w, h = BOX[4], BOX[3], BOX[5]
    side = np.column_stack(
        [rng.uniform(-length / 2, length / 2, n), np.full(n, w / 2), rng.uniform(-h / 2, h / 2, n)]
    )
    m = n // 2
    rear = np.column_stack(
        [np.full(m, -length / 2), rng.uniform(-w / 2, w / 2, m), rng.uniform(-h / 2, h / 2, m)]
    )
    roof = np.column_stack(
        [rng.uniform(-length / 2, 0.6, m), rng.uniform(-w / 2, w / 2, m), np.full(m, h / 2)]
    )
    return np.vstack([side, rear, roof])


def sweep(box: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    """A fresh sampling of the car's surface placed at ``box``, on flat ground and with a wall."""
    ground_xy = rng.uniform(-10, 10, (4000, 2)) + BOX[:2]
    ground = np.column_stack([ground_xy, np.full(len(ground_xy), BOX[2] - BOX[5] / 2)])
    wall = np.column_stack([rng.uniform(0, 25, 1500), np.full(1500, 9.5), rng.uniform(-1.6, 1.5, 1500)])
    cloud = np.vstack([box_to_world(car_surface(rng), box), ground, wall])
    return torch.from_numpy(cloud.astype(np.float32))


def test_icp_recovers_translation_and_yaw_within_centimetres() -> None:
    rng = np.random.default_rng(0)
    rtm = np.array([0.9, 0.25, 0.03, 0.12])
    moved = apply_rtm(BOX, rtm)
    batch = ProposalBatch([sweep(BOX, rng)], [sweep(moved, rng)], torch.from_numpy(BOX)[None])
    proposals = IcpTracker().propose(batch)
    found = proposals.boxes[0].numpy()
    assert np.linalg.norm(found[:3] - moved[:3]) < 0.05
    assert abs(found[6] - moved[6]) < 0.01
    np.testing.assert_array_equal(found[3:6], BOX[3:6])  # the size never changes
    assert proposals.scores[0] > 0.8


def test_icp_falls_back_to_the_reference_box_without_points() -> None:
    rng = np.random.default_rng(1)
    empty_ref = torch.zeros(0, 3)
    batch = ProposalBatch(
        [empty_ref, sweep(BOX, rng)], [sweep(BOX, rng), empty_ref], torch.from_numpy(BOX).repeat(2, 1)
    )
    proposals = IcpTracker(IcpConfig(min_points=10)).propose(batch)
    np.testing.assert_allclose(proposals.boxes.numpy(), np.tile(BOX, (2, 1)))
    np.testing.assert_array_equal(proposals.scores.numpy(), [0.0, 0.0])


def test_icp_follows_a_turning_car_through_the_tracking_loop() -> None:
    rng = np.random.default_rng(2)
    rtm = np.array([0.7, 0.0, 0.0, 0.06])
    truth = [BOX]
    for _ in range(5):
        truth.append(apply_rtm(truth[-1], rtm))
    clouds = [sweep(b, rng).numpy() for b in truth]
    frames = [
        Frame(i, np.column_stack([c, np.zeros(len(c), np.float32)]), 0.1 * i) for i, c in enumerate(clouds)
    ]
    sequence = Sequence("turning", frames)
    config = TrackingConfig(ensemble_frames=2)
    (icp,) = track([TrackRequest(sequence, 4, "Car", 0, BOX, 5)], IcpTracker(), config, progress=False)
    errors = np.linalg.norm(icp.boxes[:, :3] - np.array(truth)[:, :3], axis=1)
    assert errors.max() < 0.05
    (zero,) = track(
        [TrackRequest(sequence, 4, "Car", 0, BOX, 5)], ZeroMotionTracker(), config, progress=False
    )
    assert np.linalg.norm(zero.boxes[5, :3] - truth[5][:3]) > 3.0


@settings(max_examples=40, deadline=None)
@given(
    yaw=st.floats(-3.0, 3.0),
    shift=st.tuples(*[st.floats(-5.0, 5.0)] * 3),
    seed=st.integers(0, 1000),
)
def test_yaw_rigid_fit_inverts_an_exact_motion(
    yaw: float, shift: tuple[float, float, float], seed: int
) -> None:
    source = np.random.default_rng(seed).normal(size=(30, 3))
    c, s = np.cos(yaw), np.sin(yaw)
    target = source @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + np.array(shift)
    found_yaw, translation = yaw_rigid_fit(source, target)
    assert abs(np.angle(np.exp(1j * (found_yaw - yaw)))) < 1e-9
    np.testing.assert_allclose(translation, shift, atol=1e-9)


def test_zero_motion_returns_the_reference_boxes() -> None:
    boxes = torch.from_numpy(np.stack([BOX, apply_rtm(BOX, np.array([1.0, 2.0, 0.0, 0.5]))]))
    proposals = ZeroMotionTracker().propose(
        ProposalBatch([torch.zeros(0, 3)] * 2, [torch.zeros(0, 3)] * 2, boxes)
    )
    np.testing.assert_array_equal(proposals.boxes.numpy(), boxes.numpy())
    np.testing.assert_array_equal(proposals.scores.numpy(), [1.0, 1.0])
