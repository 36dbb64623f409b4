"""Every track is labelled as if alone: batching the tracks of a sequence is for speed only.

The offline labeller advances all tracks of a sequence in one batch (``offline_pass.run_pass``);
nothing of one row may reach another. The first such leak found: ``crop_around_boxes`` drew its
random subset keys per (point, box) candidate, so a box's subset of a dense crop changed with
the other boxes of the call, and car 13 of simulated sequence 0000 (seed 0), followed from a
page-fitted first box, drifted to 1.6 m from the truth beside car 12 against 0.3 m alone.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.data.types import LabelledSequence, Track
from autolabel.model.build import build_model
from autolabel.network_tracker import NetworkTracker
from autolabel.refine.batched_icp import crop_around_boxes
from autolabel.refine.offline_labeller import label_offline
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.config import semim_preset
from autolabel.sim.config import SimConfig
from autolabel.sim.simulate import sequence_seed, simulate_sequence
from autolabel.tracking import TrackRequest

# Ground-truth ids of simulated sequence 0000 (seed 0, 12 frames) near the sensor, whose crops hold
# more points than the labeller keeps (so they are subsampled): the parked cars 11-14 (12 and 13 the
# reported pair), the van 3 and the pedestrians 22, 23.
TRACKS = (3, 11, 12, 13, 14, 22, 23)
TOLERANCE_M = 1e-6  # batched float maths may round differently; a leak moves boxes by centimetres


@pytest.fixture(scope="module")
def scene() -> LabelledSequence:
    """Sequence 0000 of ``simulate_dataset(root, 2, 12, seed=0)`` (tests/flows/conftest.py), in memory."""
    return simulate_sequence(SimConfig(n_frames=12), sequence_seed(0, 0), name="0000")


def requests(scene: LabelledSequence, ids: tuple[int, ...]) -> list[TrackRequest]:
    """Follow each of ``ids`` from its first ground-truth box to the sequence's end."""
    truth = {t.track_id: t for t in scene.tracks}
    last = len(scene.sequence) - 1
    return [
        TrackRequest(scene.sequence, i, truth[i].category, int(truth[i].frames[0]), truth[i].boxes[0], last)
        for i in ids
    ]


def assert_same_boxes(batched: list[Track], alone: dict[int, Track]) -> None:
    for track in batched:
        own = alone[track.track_id]
        np.testing.assert_array_equal(track.frames, own.frames)
        np.testing.assert_allclose(track.boxes, own.boxes, rtol=0, atol=TOLERANCE_M, err_msg=f"track {track.track_id}")
        np.testing.assert_allclose(track.scores, own.scores, rtol=0, atol=1e-6, err_msg=f"track {track.track_id}")


def test_each_track_gets_the_same_boxes_alone_together_and_in_random_subsets(scene: LabelledSequence) -> None:
    """No motion model: the "registration" labeller (and "offline" without one). Measured with the
    leak, alone against all seven: van 3's boxes 6.3 m apart, car 13's 1.3 m (0.95 m beside car 12 only)."""
    alone = {i: label_offline(requests(scene, (i,)))[0] for i in TRACKS}
    assert_same_boxes(label_offline(requests(scene, TRACKS)), alone)
    rng = np.random.default_rng(0)
    for _ in range(2):
        subset = tuple(int(i) for i in rng.choice(TRACKS, size=int(rng.integers(2, 4)), replace=False))
        assert_same_boxes(label_offline(requests(scene, subset)), alone)


def test_with_a_motion_model_each_track_gets_the_same_boxes_alone_and_together(scene: LabelledSequence) -> None:
    """The "offline" labeller: an untrained tiny network (random weights, seeded) proposes one more
    prior per track; its proposals of a batch must not depend on each other either."""
    config = semim_preset("tiny").model
    torch.manual_seed(0)
    search = SearchRegionConfig(n_prev=config.points_per_frame, n_cur=config.points_per_frame)
    motion = NetworkTracker(build_model(config), search)
    ids = (3, 12, 13, 14)
    alone = {i: label_offline(requests(scene, (i,)), motion)[0] for i in ids}
    assert_same_boxes(label_offline(requests(scene, ids), motion), alone)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), capacity=st.integers(4, 64), batch=st.integers(2, 6))
def test_a_crop_holds_the_same_points_in_the_same_order_whatever_the_other_boxes(
    seed: int, capacity: int, batch: int
) -> None:
    """Overlapping boxes on a dense sweep, every crop subsampled: row i of a batch == box i alone."""
    rng = np.random.default_rng(seed)
    sweep = torch.from_numpy(rng.uniform([-6, -6, -1, 0], [6, 6, 1, 1], (5000, 4)).astype(np.float32))
    centres = rng.uniform(-2, 2, (batch, 2))
    boxes = torch.from_numpy(np.column_stack([centres, np.zeros(batch), np.full((batch, 3), [1.8, 4.2, 1.5]),
                                              rng.uniform(-np.pi, np.pi, batch)]))  # fmt: skip
    margin = torch.from_numpy(rng.uniform(0.1, 1.0, batch))
    crop, valid = crop_around_boxes(sweep, boxes, margin, 0.2, capacity, seed=seed)
    assert bool(valid.all())  # every box has more points than capacity: all are subsampled
    for row in range(batch):
        own, own_valid = crop_around_boxes(sweep, boxes[row : row + 1], margin[row : row + 1], 0.2, capacity, seed)
        torch.testing.assert_close(crop[row], own[0], rtol=0, atol=0)
        torch.testing.assert_close(valid[row], own_valid[0])
