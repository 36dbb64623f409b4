"""The tracking loop, driven by stand-in networks whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from autolabel.baselines import ZeroMotionTracker
from autolabel.data.types import Frame, Sequence
from autolabel.geometry import apply_rtm, box_to_world
from autolabel.geometry_torch import points_in_boxes
from autolabel.model.inputs import ModelInputs, TrackerOutput
from autolabel.network_tracker import NetworkTracker, segmentation_agreement
from autolabel.search_region import SearchRegionConfig, build_model_inputs
from autolabel.tracking import TrackingConfig, TrackRequest, count_points_in_boxes, track

SIZE = (1.8, 4.2, 1.5)  # w, l, h of the synthetic car
FIRST_BOX = np.array([10.0, 4.0, -0.9, *SIZE, 0.3])
SEARCH = SearchRegionConfig(n_prev=128, n_cur=128)
OFF = TrackingConfig(ensemble_frames=2)
ON = TrackingConfig(ensemble_frames=3)


class ConstantMotionNet(torch.nn.Module):
    """Predicts the same pose (= RTM from the reference box) for every sample."""

    def __init__(self, rtm: tuple[float, float, float, float]) -> None:
        super().__init__()
        self.register_buffer("rtm", torch.tensor(rtm, dtype=torch.float32))

    def forward(self, inputs: ModelInputs) -> TrackerOutput:
        pose = self.rtm.expand(inputs.points.shape[0], 4)
        return TrackerOutput(box=pose, motion_rtm=pose)


class CentroidNet(torch.nn.Module):
    """Calls every frame-t point above the ground target and puts the box on their centroid."""

    def forward(self, inputs: ModelInputs) -> TrackerOutput:
        cur = inputs.points[:, inputs.n_prev :]
        height = inputs.box_size[:, 2:3]
        target = (cur[..., 2] > -height / 2 + 0.05) & inputs.valid[:, inputs.n_prev :]
        weight = target.float().unsqueeze(-1)
        centre = (cur * weight).sum(1) / weight.sum(1).clamp_min(1.0)
        pose = torch.cat([centre[:, :2], torch.zeros_like(centre[:, :2])], dim=1)
        logits = torch.zeros(*inputs.points.shape[:2], 2)
        logits[:, inputs.n_prev :, 1] = torch.where(target, 10.0, -10.0)
        return TrackerOutput(box=pose, motion_rtm=pose, seg_logits=logits)


def car_points(box: np.ndarray, rng: np.random.Generator, n: int = 400) -> np.ndarray:
    """(n, 3) points filling ``box`` (slightly inset so none sit on a face)."""
    local = rng.uniform(-0.48, 0.48, (n, 3)) * box[[4, 3, 5]]  # l, w, h along the box's x, y, z
    return box_to_world(local, box)


def ground(rng: np.random.Generator, z: float = -1.7) -> np.ndarray:
    xy = rng.uniform([-5.0, -10.0], [40.0, 20.0], (3000, 2))
    return np.column_stack([xy, np.full(len(xy), z)])


def make_sequence(
    boxes: list[np.ndarray | None], name: str = "synthetic", missing: tuple[int, ...] = (), seed: int = 0
) -> Sequence:
    """One frame per entry: the car filling the box (None: no car), on a ground plane."""
    rng = np.random.default_rng(seed)
    frames = []
    for index, box in enumerate(boxes):
        if index in missing:
            frames.append(Frame(index, np.zeros((0, 4), np.float32), 0.1 * index, missing=True))
            continue
        cloud = ground(rng) if box is None else np.vstack([ground(rng), car_points(box, rng)])
        points = np.column_stack([cloud, np.zeros(len(cloud))]).astype(np.float32)
        frames.append(Frame(index, points, 0.1 * index))
    return Sequence(name, frames)


def moving_boxes(n: int, rtm: np.ndarray, first: np.ndarray = FIRST_BOX) -> list[np.ndarray]:
    boxes = [first]
    for _ in range(n - 1):
        boxes.append(apply_rtm(boxes[-1], rtm))
    return boxes


def request(sequence: Sequence, first_box: np.ndarray = FIRST_BOX, first: int = 0, last: int | None = None,
            track_id: int = 1) -> TrackRequest:  # fmt: skip
    last = len(sequence) - 1 if last is None else last
    return TrackRequest(sequence, track_id, "Car", first, np.asarray(first_box), last)


@pytest.mark.parametrize("config", [OFF, ON], ids=["single", "ensemble"])
def test_true_motion_network_tracks_a_moving_car_exactly(config: TrackingConfig) -> None:
    rtm = np.array([1.5, 0.2, 0.01, 0.05])
    truth = moving_boxes(8, rtm)
    tracker = NetworkTracker(ConstantMotionNet(tuple(rtm)), SEARCH)
    (result,) = track([request(make_sequence(truth))], tracker, config, progress=False)
    np.testing.assert_array_equal(result.frames, np.arange(8))
    np.testing.assert_allclose(result.boxes, np.array(truth), atol=1e-5)
    assert result.scores[0] == 1.0
    # 400 car points in every box: the count factor is 1 - exp(-40), the network score 1.
    np.testing.assert_allclose(result.scores[1:], 1.0, atol=1e-9)
    assert result.source == "auto" and result.track_id == 1 and result.category == "Car"


def test_zero_motion_keeps_the_first_box() -> None:
    truth = moving_boxes(5, np.array([2.0, 0.0, 0.0, 0.0]))
    (result,) = track([request(make_sequence(truth))], ZeroMotionTracker(), ON, progress=False)
    np.testing.assert_array_equal(result.boxes, np.tile(FIRST_BOX, (5, 1)))
    # The car drives out of the kept box: ~half its points at frame 1, none from frame 3 on.
    assert 0.9 < result.scores[1] < 1.0
    np.testing.assert_array_equal(result.scores[3:], 0.0)


def test_ensembling_keeps_the_proposal_holding_most_points() -> None:
    # The car pauses at frame 2; a constant-motion network overshoots from t-1 but is right from t-2.
    step = np.array([5.0, 0.0, 0.0, 0.0])
    b1 = apply_rtm(FIRST_BOX, step)
    truth = [FIRST_BOX, b1, b1, apply_rtm(b1, step), apply_rtm(b1, 2 * step)]
    sequence = make_sequence(truth)
    tracker = NetworkTracker(ConstantMotionNet(tuple(step)), SEARCH)
    (ensembled,) = track([request(sequence)], tracker, ON, progress=False)
    np.testing.assert_allclose(ensembled.boxes, np.array(truth), atol=1e-5)
    (single,) = track([request(sequence)], tracker, OFF, progress=False)
    np.testing.assert_allclose(single.boxes[2], apply_rtm(b1, step), atol=1e-5)
    assert single.scores[2] == 0.0  # the overshooting box holds no point


def test_first_box_without_points_stays_put_until_points_appear() -> None:
    # The car is elsewhere for frames 0-2 and stands in the first box from frame 3 on.
    elsewhere = apply_rtm(FIRST_BOX, np.array([0.0, 12.0, 0.0, 0.0]))
    sequence = make_sequence([elsewhere, elsewhere, None, FIRST_BOX, FIRST_BOX, FIRST_BOX])
    step = (1.0, 0.0, 0.0, 0.0)
    tracker = NetworkTracker(ConstantMotionNet(step), SEARCH)
    (result,) = track([request(sequence)], tracker, ON, progress=False)
    np.testing.assert_array_equal(result.boxes[:4], np.tile(FIRST_BOX, (4, 1)))
    np.testing.assert_array_equal(result.scores[1:4], 0.0)
    # Frame 3's box holds points, so the network runs from frame 4 on.
    np.testing.assert_allclose(result.boxes[4], apply_rtm(FIRST_BOX, np.array(step)), atol=1e-5)
    assert result.scores[4] > 0.9


def test_missing_and_empty_sweeps_carry_the_box_over() -> None:
    rtm = np.array([1.0, 0.0, 0.0, 0.02])
    truth = moving_boxes(7, rtm)
    sequence = make_sequence(truth, missing=(3,))
    frames = list(sequence.frames)
    frames[5] = Frame(5, np.zeros((0, 4), np.float32), 0.5)  # present but empty
    sequence = Sequence("gaps", frames)
    tracker = NetworkTracker(ConstantMotionNet(tuple(rtm)), SEARCH)
    (result,) = track([request(sequence)], tracker, ON, progress=False)
    np.testing.assert_allclose(result.boxes[:3], np.array(truth[:3]), atol=1e-5)
    np.testing.assert_array_equal(result.boxes[3], result.boxes[2])
    np.testing.assert_array_equal(result.boxes[5], result.boxes[4])
    np.testing.assert_array_equal(result.scores[[3, 5]], 0.0)
    # After a gap the latest present sweep is the reference (frame 2 for frame 4, 4 for 6).
    np.testing.assert_allclose(result.boxes[4], apply_rtm(result.boxes[2], rtm), atol=1e-5)
    np.testing.assert_allclose(result.boxes[6], apply_rtm(result.boxes[4], rtm), atol=1e-5)


def test_batched_over_sequences_equals_one_at_a_time() -> None:
    a = make_sequence(moving_boxes(9, np.array([0.8, 0.1, 0.0, 0.0])), name="a", seed=1)
    second_car = np.array([20.0, -3.0, -0.9, *SIZE, -1.2])
    b_boxes = moving_boxes(6, np.array([0.5, -0.2, 0.0, 0.0]), second_car)
    b = make_sequence(b_boxes, name="b", missing=(2,), seed=2)
    requests = [
        request(a, track_id=1, last=7),
        request(b, b_boxes[1], first=1, last=5, track_id=2),
        request(a, moving_boxes(9, np.array([0.8, 0.1, 0.0, 0.0]))[3], first=3, last=8, track_id=3),
    ]
    tracker = NetworkTracker(CentroidNet(), SEARCH)
    together = track(requests, tracker, ON, progress=False)
    alone = [track([r], tracker, ON, progress=False)[0] for r in requests]
    for batched, single in zip(together, alone, strict=True):
        assert batched.track_id == single.track_id
        np.testing.assert_array_equal(batched.frames, single.frames)
        np.testing.assert_allclose(batched.boxes, single.boxes, atol=1e-6)
        np.testing.assert_allclose(batched.scores, single.scores, atol=1e-6)
    # The centroid network follows the cars (its error is the sampled points' centroid spread).
    assert (
        np.abs(
            together[0].boxes[:, :2] - np.array(moving_boxes(8, np.array([0.8, 0.1, 0.0, 0.0])))[:, :2]
        ).max()
        < 0.3
    )
    assert together[1].scores[1] == 0.0  # b's frame 2 is missing


def test_segmentation_agreement_is_one_on_the_box_and_zero_off_it() -> None:
    rng = np.random.default_rng(0)
    cloud = torch.from_numpy(np.vstack([ground(rng), car_points(FIRST_BOX, rng)]).astype(np.float32))
    ref = torch.from_numpy(FIRST_BOX)[None]
    inputs = build_model_inputs([cloud], [cloud], ref, SEARCH)
    output = CentroidNet()(inputs)
    assert segmentation_agreement(inputs, output).item() > 0.95
    far = TrackerOutput(box=torch.tensor([[6.0, 0.0, 0.0, 0.0]]), motion_rtm=output.motion_rtm,
                        seg_logits=output.seg_logits)  # fmt: skip
    assert segmentation_agreement(inputs, far).item() == 0.0


def test_count_points_in_boxes() -> None:
    points = torch.tensor([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [3.0, 0.0, 0.0]])
    boxes = torch.tensor([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0], [3.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]])
    assert count_points_in_boxes(points, boxes).tolist() == [2, 1]
    assert count_points_in_boxes(None, boxes).tolist() == [0, 0]
    # Rotated boxes on a random cloud: the same counts as the geometry's exact membership test.
    generator = torch.Generator().manual_seed(0)
    cloud = torch.rand(20_000, 4, generator=generator) * 20 - 10
    centres = torch.rand(50, 3, generator=generator) * 16 - 8
    sizes = torch.rand(50, 3, generator=generator) * 4 + 0.5
    yaws = torch.rand(50, 1, generator=generator) * 6 - 3
    many = torch.cat([centres, sizes, yaws], dim=1).double()
    expected = points_in_boxes(cloud[:, :3], many.float()).sum(-1)
    assert count_points_in_boxes(cloud, many).tolist() == expected.tolist()
    assert expected.sum() > 1000


def test_bad_requests_are_refused() -> None:
    sequence = make_sequence([FIRST_BOX, FIRST_BOX])
    with pytest.raises(ValueError, match="outside sequence"):
        track([request(sequence, last=5)], ZeroMotionTracker(), ON, progress=False)
    with pytest.raises(ValueError, match="7 finite numbers"):
        track([request(sequence, np.array([1.0, np.nan, 0, 1, 1, 1, 0]))], ZeroMotionTracker(), ON)
    with pytest.raises(ValueError, match="ensemble_frames"):
        TrackingConfig(ensemble_frames=1)


def test_one_frame_tracks_and_request_order() -> None:
    sequence = make_sequence(moving_boxes(4, np.array([1.0, 0.0, 0.0, 0.0])))
    requests = [request(sequence, first=2, last=3, track_id=7), request(sequence, last=0, track_id=3)]
    late, single = track(requests, ZeroMotionTracker(), ON, progress=False)
    assert (late.track_id, single.track_id) == (7, 3)
    np.testing.assert_array_equal(single.frames, [0])
    np.testing.assert_array_equal(single.scores, [1.0])
    np.testing.assert_array_equal(late.frames, [2, 3])
