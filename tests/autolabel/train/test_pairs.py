"""Pair specs from labelled sequences: gaps, point-count filter, laziness, stable ids."""

from __future__ import annotations

import numpy as np
import pytest

from autolabel.data.types import LabelledSequence, Track
from autolabel.errors import ConfigError
from autolabel.train.pairs import PairConfig, build_pair_specs, data_fingerprint
from tests.autolabel.train.synthetic import synthetic_sequence


def test_gaps_one_and_two_for_every_labelled_frame() -> None:
    specs = build_pair_specs([synthetic_sequence(n_frames=4)])
    moving = [(s.prev_frame, s.cur_frame) for s in specs if s.track_id == 1]
    assert moving == [(0, 1), (1, 2), (0, 2), (2, 3), (1, 3)]  # by current frame, then gap
    assert len(specs) == 10  # the same five pairs for the static track
    assert all(s.prev_box_points == 150 and s.cur_box_points == 150 for s in specs)


def test_pairs_need_both_boxes_and_respect_max_gap() -> None:
    labelled = synthetic_sequence(n_frames=5)
    sparse = Track(7, "Pedestrian", np.array([0, 1, 4]), labelled.tracks[0].boxes[[0, 1, 4]])
    specs = build_pair_specs([LabelledSequence(labelled.sequence, (sparse,))], PairConfig(max_gap=3))
    assert [(s.prev_frame, s.cur_frame) for s in specs] == [(0, 1), (1, 4)]


def test_pairs_with_an_empty_previous_box_are_dropped() -> None:
    specs = build_pair_specs([synthetic_sequence(n_frames=6, hidden=(2,), missing=(4,))])
    moving = {(s.prev_frame, s.cur_frame): s for s in specs if s.track_id == 1}
    assert set(moving) == {(0, 1), (1, 2), (0, 2), (1, 3), (3, 4), (3, 5)}  # not from 2 (hidden) nor 4
    assert moving[(3, 4)].cur_box_points == 0  # a missing current sweep is kept: the target vanished
    assert moving[(1, 2)].cur_box_points == 0
    static = {(s.prev_frame, s.cur_frame) for s in specs if s.track_id == 2}
    assert (2, 3) in static and (3, 5) in static and (4, 5) not in static


def test_no_sweep_is_read_without_the_point_filter() -> None:
    labelled = synthetic_sequence(n_frames=6)
    specs = build_pair_specs([labelled], PairConfig(min_prev_points=0))
    assert labelled.sequence.frames.loads == 0
    assert len(specs) == 2 * 9 and specs[0].prev_box_points is None
    build_pair_specs([labelled])
    assert labelled.sequence.frames.loads == 6  # each needed sweep read once


def test_category_filter_and_weight() -> None:
    labelled = synthetic_sequence(n_frames=3)
    assert build_pair_specs([labelled], PairConfig(categories=("Pedestrian",))) == []
    specs = build_pair_specs([labelled], weight=0.25)
    assert {s.weight for s in specs} == {0.25}


def test_pair_ids_are_stable_and_fingerprint_tracks_data() -> None:
    first = build_pair_specs([synthetic_sequence(name="a"), synthetic_sequence(name="b")])
    assert first[0].pair_id == "a/1/0-1"
    assert len({s.pair_id for s in first}) == len(first)
    again = build_pair_specs([synthetic_sequence(name="b"), synthetic_sequence(name="a")])  # other order
    assert data_fingerprint(first) == data_fingerprint(again)
    assert data_fingerprint(first) != data_fingerprint(first[1:])
    assert data_fingerprint(first) != data_fingerprint(
        build_pair_specs([synthetic_sequence(name="a")], weight=0.5)
    )


def test_bad_pair_config_is_an_error() -> None:
    with pytest.raises(ConfigError, match="max_gap"):
        PairConfig(max_gap=0)
