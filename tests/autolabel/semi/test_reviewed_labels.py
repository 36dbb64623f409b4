"""Review corrections in the mixed stage: reviewed boxes are certain, the rest stay pseudo labels."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from autolabel.data.types import LabelledSequence
from autolabel.semi.mixed_dataset import pseudo_pair_specs
from autolabel.semi.reviewed_labels import apply_corrections, reviewed_boxes
from autolabel.train.pairs import PairConfig
from tests.autolabel.semi.pseudo_scenes import labelled_and_pseudo
from tests.autolabel.train.scenes import synthetic_sequence

PAIRS = PairConfig(max_gap=1, min_prev_points=0)


@pytest.fixture()
def pseudo() -> LabelledSequence:
    """Scene "unl": 3 pseudo tracks of 6 boxes each, every box scored 0.5."""
    return labelled_and_pseudo(n_frames=6)[1]


def _corrected(track, reviewed: list[bool]):
    """``track`` as a person saved it: reviewed boxes without a score, the others keeping theirs."""
    return replace(track, source="human_reviewed", scores=np.where(reviewed, np.nan, track.scores))


def test_a_fully_reviewed_track_is_labelled_and_its_pseudo_track_leaves(pseudo: LabelledSequence) -> None:
    first = pseudo.tracks[0]
    correction = LabelledSequence(pseudo.sequence, (replace(first, scores=None, source="human_reviewed"),))
    sets = apply_corrections([pseudo], [correction])
    assert [t.track_id for s in sets.labelled for t in s.tracks] == [first.track_id]
    assert sets.labelled[0].tracks[0].scores is None
    assert [t.track_id for t in sets.pseudo[0].tracks] == [t.track_id for t in pseudo.tracks[1:]]
    assert (sets.corrected_tracks, sets.reviewed_boxes) == (1, len(first))


def test_a_partly_reviewed_track_replaces_its_pseudo_track_with_the_reviewed_boxes_certain(
    pseudo: LabelledSequence,
) -> None:
    second = pseudo.tracks[1]
    reviewed = [False, False, True, False, False, False]
    sets = apply_corrections([pseudo], [LabelledSequence(pseudo.sequence, (_corrected(second, reviewed),))])
    assert sets.labelled == [] and (sets.corrected_tracks, sets.reviewed_boxes) == (1, 1)
    ids = [t.track_id for t in sets.pseudo[0].tracks]
    assert sorted(ids) == sorted(t.track_id for t in pseudo.tracks) and len(ids) == len(set(ids))  # once each
    merged = next(t for t in sets.pseudo[0].tracks if t.track_id == second.track_id)
    np.testing.assert_array_equal(merged.scores, [0.5, 0.5, 1.0, 0.5, 0.5, 0.5])
    # Confidence weighting then trusts the pairs of the reviewed box as far as their other box.
    weights = {s.cur_frame: s.weight for s in pseudo_pair_specs(sets.pseudo, PAIRS, 1.0, by_confidence=True)
               if s.track_index == sets.pseudo[0].tracks.index(merged)}  # fmt: skip
    assert weights[merged.frames[2]] == pytest.approx(0.5) and weights[merged.frames[3]] == pytest.approx(0.5)


def test_a_deleted_track_trains_nothing_and_other_sequences_are_untouched(pseudo: LabelledSequence) -> None:
    other = labelled_and_pseudo(n_frames=6)[0]
    empty = replace(pseudo.tracks[2], frames=np.zeros(0, np.int64), boxes=np.zeros((0, 7)), scores=None)
    sets = apply_corrections([other, pseudo], [LabelledSequence(pseudo.sequence, (empty,))])
    assert sets.pseudo[0] is other and sets.labelled == []
    assert pseudo.tracks[2].track_id not in {t.track_id for t in sets.pseudo[1].tracks}
    assert len(sets.pseudo[1].tracks) == len(pseudo.tracks) - 1


def test_a_corrected_sequence_without_pseudo_labels_brings_its_own(pseudo: LabelledSequence) -> None:
    elsewhere = synthetic_sequence(6, name="else", seed=4)
    track = replace(elsewhere.tracks[0], scores=np.full(6, 0.3))
    partly = _corrected(track, [True, True, False, False, False, False])
    sets = apply_corrections([pseudo], [LabelledSequence(elsewhere.sequence, (partly,))])
    assert [s.sequence.name for s in sets.pseudo] == ["unl", "else"]
    np.testing.assert_array_equal(sets.pseudo[1].tracks[0].scores, [1, 1, 0.3, 0.3, 0.3, 0.3])


def test_no_corrections_change_nothing(pseudo: LabelledSequence) -> None:
    sets = apply_corrections([pseudo], [])
    assert sets.pseudo == [pseudo] and sets.labelled == [] and sets.corrected_tracks == 0
    assert reviewed_boxes(replace(pseudo.tracks[0], scores=None)).all()
