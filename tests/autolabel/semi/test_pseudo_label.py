"""Unlabelled sequences (first boxes only) and pseudo-labelling them through the shared tracking loop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from autolabel.errors import InputError
from autolabel.model.build import build_model
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.config import PSEUDO_LABELLERS, semim_preset
from autolabel.semi.pseudo_label import (
    FirstBoxes,
    TrackStart,
    confident_prefixes,
    first_boxes_of,
    keep_categories,
    label_statistics,
    leading_frames,
    pseudo_label,
)
from tests.autolabel.train.scenes import synthetic_sequence

SEARCH = SearchRegionConfig(n_prev=64, n_cur=64)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def model() -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(semim_preset("tiny").model).train()


@pytest.fixture(scope="module")
def unlabelled() -> list[FirstBoxes]:
    a = first_boxes_of(synthetic_sequence(6, name="a", seed=1))
    b = synthetic_sequence(5, name="b", seed=2)
    # b: one object followed to the end of the sequence from frame 1, one over frames 2..3.
    starts = (
        TrackStart(7, "Car", 1, b.tracks[0].boxes[1].copy()),
        TrackStart(8, "Pedestrian", 2, b.tracks[2].boxes[2].copy(), last_frame=3),
    )
    return [a, FirstBoxes(b.sequence, starts)]


@pytest.mark.parametrize("labeller", PSEUDO_LABELLERS)
def test_every_followed_frame_gets_a_box_and_a_score(model, unlabelled, labeller) -> None:
    labels = pseudo_label(model, SEARCH, unlabelled, progress=False, model_id="pre.pt", labeller=labeller)
    assert [s.sequence.name for s in labels] == ["a", "b"]
    assert [t.track_id for t in labels[0].tracks] == [0, 1, 2] and [t.track_id for t in labels[1].tracks] == [7, 8]
    spans = {("a", 0): (0, 5), ("a", 1): (0, 5), ("a", 2): (0, 5), ("b", 7): (1, 4), ("b", 8): (2, 3)}
    for sequence, starts in zip(labels, unlabelled, strict=True):
        for track, start in zip(sequence.tracks, starts.tracks, strict=True):
            first, last = spans[(sequence.sequence.name, track.track_id)]
            np.testing.assert_array_equal(track.frames, np.arange(first, last + 1))
            assert track.boxes.shape == (last - first + 1, 7) and np.isfinite(track.boxes).all()
            assert track.scores.shape == (last - first + 1,)
            assert np.all((0 <= track.scores) & (track.scores <= 1)) and track.scores[0] == 1.0
            np.testing.assert_array_equal(track.boxes[0], start.first_box)
            np.testing.assert_allclose(track.boxes[:, 3:6], np.tile(start.first_box[3:6], (len(track), 1)))
            assert track.source == "pseudo" and track.model_id == "pre.pt" and track.category == start.category
    assert model.training  # evaluation mode only while labelling


@pytest.mark.parametrize("labeller", ["offline", "forward"])
def test_batched_labelling_equals_labelling_each_sequence_alone(model, unlabelled, labeller) -> None:
    together = pseudo_label(model, SEARCH, unlabelled, progress=False, labeller=labeller)
    separate = [pseudo_label(model, SEARCH, [u], progress=False, labeller=labeller)[0] for u in unlabelled]
    for alone, batched in zip(separate, together, strict=True):
        for a, b in zip(alone.tracks, batched.tracks, strict=True):
            np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-5)
            np.testing.assert_allclose(a.scores, b.scores, atol=1e-5)


def test_an_unknown_labeller_is_an_input_error(model, unlabelled) -> None:
    with pytest.raises(InputError, match="unknown pseudo labeller 'online'"):
        pseudo_label(model, SEARCH, unlabelled, progress=False, labeller="online")  # type: ignore[arg-type]


def test_first_boxes_are_checked_and_filtered() -> None:
    sequence = synthetic_sequence(4, name="c").sequence
    box = np.array([5.0, 0.0, -0.9, 1.8, 4.2, 1.5, 0.0])
    with pytest.raises(InputError, match="7 finite numbers"):
        FirstBoxes(sequence, (TrackStart(0, "Car", 0, box[:6]),))
    with pytest.raises(InputError, match="outside the 4 frames"):
        FirstBoxes(sequence, (TrackStart(0, "Car", 2, box, last_frame=4),))
    with pytest.raises(InputError, match="outside the 4 frames"):
        FirstBoxes(sequence, (TrackStart(0, "Car", 3, box, last_frame=1),))
    starts = FirstBoxes(sequence, (TrackStart(0, "Car", 0, box), TrackStart(1, "Pedestrian", 1, box)))
    assert [r.last_frame for r in starts.requests()] == [3, 3]
    assert [t.track_id for t in keep_categories([starts], ["Pedestrian"])[0].tracks] == [1]


def test_first_boxes_of_keeps_only_the_first_box_and_label_statistics_count() -> None:
    labelled = synthetic_sequence(5, name="d")
    starts = first_boxes_of(labelled)
    assert [(s.first_frame, s.last_frame) for s in starts.tracks] == [(0, 4)] * 3
    np.testing.assert_array_equal(starts.tracks[1].first_box, labelled.tracks[1].boxes[0])
    assert {s.last_frame for s in first_boxes_of(labelled, to_sequence_end=True).tracks} == {None}
    stats = label_statistics([labelled])
    assert stats["tracks"] == 3 and stats["boxes"] == 15 and np.isnan(stats["mean_score"])  # no scores: GT


def test_confident_prefixes_cut_each_track_before_its_first_low_score() -> None:
    labelled = synthetic_sequence(5, name="c")
    first, second, third = labelled.tracks
    scored = (
        replace(first, scores=np.array([1.0, 0.6, 0.1, 0.9, 0.9]), extras={"flag": np.arange(5)}),
        replace(second, scores=np.array([1.0, 0.05, 0.9, 0.9, 0.9])),
        third,  # no scores (ground truth): kept whole
    )
    kept = confident_prefixes([replace(labelled, tracks=scored)], 0.2)[0].tracks
    assert [len(t) for t in kept] == [2, 1, 5]
    np.testing.assert_array_equal(kept[0].frames, first.frames[:2])
    np.testing.assert_array_equal(kept[0].boxes, first.boxes[:2])
    np.testing.assert_array_equal(kept[0].extras["flag"], [0, 1])
    assert kept[1].scores.tolist() == [1.0]  # the given first box always stays
    assert [len(t) for t in confident_prefixes([replace(labelled, tracks=scored)], 0.0)[0].tracks] == [5, 5, 5]


def test_leading_frames_keep_the_boxes_within_the_window_of_each_first_box() -> None:
    labelled = synthetic_sequence(6, name="w")
    first, second, third = labelled.tracks
    tracks = (
        replace(first, scores=np.linspace(1, 0.5, 6), extras={"flag": np.arange(6)}),
        replace(second, frames=second.frames[2:], boxes=second.boxes[2:]),  # starts at frame 2
        replace(third, frames=third.frames[[0, 3, 5]], boxes=third.boxes[[0, 3, 5]]),  # gaps
    )
    kept = leading_frames([replace(labelled, tracks=tracks)], 3)[0].tracks
    assert [t.frames.tolist() for t in kept] == [[0, 1, 2], [2, 3, 4], [0]]
    np.testing.assert_array_equal(kept[0].boxes, first.boxes[:3])
    np.testing.assert_allclose(kept[0].scores, [1.0, 0.9, 0.8])
    np.testing.assert_array_equal(kept[0].extras["flag"], [0, 1, 2])
    assert kept[1].scores is None  # a track without scores is cut all the same
    assert [len(t) for t in leading_frames([replace(labelled, tracks=tracks)], 100)[0].tracks] == [6, 4, 3]
