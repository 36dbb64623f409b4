"""Alg. 1 lines 1-5 (source pair with the same interval) and the probability-p augmentation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from autolabel.data.types import Frame, LabelledSequence, Sequence, Track
from autolabel.geometry import box_to_world, points_in_box, rtm_between
from autolabel.semi.delete_cut_paste import BoxedPair, MotionAugmentConfig, viewing_mismatch
from autolabel.semi.motion_augment import SourcePairSampler, motion_augment, pair_starts, sample_source_pair


def make_track(track_id: int, frames: list[int], category: str = "Car", x0: float = 5.0) -> Track:
    frames_array = np.asarray(frames, dtype=np.int64)
    boxes = np.zeros((len(frames), 7))
    boxes[:, 0] = x0 + 0.8 * frames_array  # moving 0.8 m/frame along x
    boxes[:, 2] = -0.9
    boxes[:, 3:6] = (1.8, 4.2, 1.5)
    return Track(track_id, category, frames_array, boxes)


def labelled_scene(tracks: tuple[Track, ...], n_frames: int, seed: int = 0) -> LabelledSequence:
    """Each frame: ground plus 200 points filling each track's box (channel 3 = track id + 1)."""
    rng = np.random.default_rng(seed)
    frames = []
    for index in range(n_frames):
        parts = [np.column_stack([rng.uniform(-10, 60, (500, 2)), np.full(500, -1.7), np.zeros(500)])]
        for track in tracks:
            box = track.box_at(index)
            if box is not None:
                local = rng.uniform(-0.45, 0.45, (200, 3)) * box[[4, 3, 5]]
                parts.append(np.column_stack([box_to_world(local, box), np.full(200, track.track_id + 1.0)]))
        frames.append(Frame(index, np.concatenate(parts).astype(np.float32), 0.1 * index))
    return LabelledSequence(Sequence(f"scene{seed}", frames), tracks)


def test_pair_starts_respect_gaps() -> None:
    track = make_track(0, [0, 1, 2, 5, 6, 8])
    np.testing.assert_array_equal(pair_starts(track, 1), [0, 1, 5])
    np.testing.assert_array_equal(pair_starts(track, 3), [2, 5])
    np.testing.assert_array_equal(pair_starts(track, 9), [])


def test_sample_source_pair_draws_labelled_frames_with_the_interval() -> None:
    tracks = [make_track(0, [0, 1]), make_track(1, [3, 4, 5, 6]), make_track(2, [0, 2, 4])]
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(200):
        drawn = sample_source_pair(tracks, 2, rng)
        assert drawn is not None
        k, first, second = drawn
        assert second - first == 2
        assert first in tracks[k].frames and second in tracks[k].frames
        seen.add((k, first))
    # Track 0 has no pair 2 apart; every possible pair of the others is drawn.
    assert seen == {(1, 3), (1, 4), (2, 0), (2, 2)}
    assert sample_source_pair(tracks, 5, rng) is None
    with pytest.raises(ValueError):
        sample_source_pair(tracks, 0, rng)


def test_sampler_draws_tracks_uniformly_then_frames() -> None:
    # Track 0 has 1 start, track 1 has 9: Alg. 1 draws the track first, so each gets about half.
    tracks = (make_track(0, [0, 1]), make_track(1, list(range(10))))
    sampler = SourcePairSampler([labelled_scene(tracks, 10)])
    rng = np.random.default_rng(1)
    draws = [sampler.sample(1, rng) for _ in range(2000)]
    share = np.mean([draw.track_index == 0 for draw in draws])
    assert 0.45 < share < 0.55


def test_sampler_filters_category_and_excludes_a_track() -> None:
    tracks = (make_track(0, [0, 1, 2]), make_track(1, [0, 1, 2], "Pedestrian", x0=20.0))
    sampler = SourcePairSampler([labelled_scene(tracks, 3)])
    rng = np.random.default_rng(2)
    assert all(sampler.sample(1, rng, category="Pedestrian").track_index == 1 for _ in range(20))
    assert all(sampler.sample(1, rng, exclude=(0, 1)).track_index == 0 for _ in range(20))
    assert sampler.sample(1, rng, category="Cyclist") is None


def box_at(range_m: float, bearing: float, yaw: float) -> np.ndarray:
    return np.array([range_m * np.cos(bearing), range_m * np.sin(bearing), -0.9, 1.8, 4.2, 1.5, yaw])


@given(st.floats(2.0, 60.0), st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi))
def test_viewing_mismatch_counts_range_doublings_and_half_turns(range_m: float, bearing: float, yaw: float,
                                                                turn: float) -> None:  # fmt: skip
    box = box_at(range_m, bearing, yaw)
    assert viewing_mismatch(box, box) == pytest.approx(0.0, abs=1e-9)
    # Moving round the sensor with the box (bearing and heading together) shows the same face.
    assert viewing_mismatch(box, box_at(range_m, bearing + turn, yaw + turn)) == pytest.approx(0.0, abs=1e-9)
    assert viewing_mismatch(box, box_at(2 * range_m, bearing, yaw)) == pytest.approx(1.0)
    assert viewing_mismatch(box, box_at(range_m, bearing, yaw + np.pi)) == pytest.approx(1.0)
    other = box_at(range_m * 1.5, bearing, yaw + turn)
    assert viewing_mismatch(box, other) == pytest.approx(viewing_mismatch(other, box))
    assert viewing_mismatch(box, other) == pytest.approx(abs(turn) / np.pi + np.log2(1.5))


def test_sampler_with_candidates_pastes_the_source_seen_most_alike() -> None:
    # Four cars ahead at 5, 10, 20 and 40 m (then moving away 0.8 m per frame); the destination at 10 m.
    tracks = tuple(make_track(k, [0, 1, 2], x0=x0) for k, x0 in enumerate((5.0, 10.0, 20.0, 40.0)))
    sampler = SourcePairSampler([labelled_scene(tracks, 3)])
    like = box_at(10.0, 0.0, 0.0)
    matched = [sampler.sample(1, np.random.default_rng(seed), like=like, candidates=16) for seed in range(50)]
    assert {source.track_index for source in matched} == {1}  # the 10 m car, at 10 or 10.8 m
    assert all(source.frame_1 in (0, 1) for source in matched)
    # One candidate is the paper's uniform draw: the same draws as without a destination box.
    uniform = [sampler.sample(1, np.random.default_rng(seed), like=like, candidates=1) for seed in range(50)]
    assert uniform == [sampler.sample(1, np.random.default_rng(seed)) for seed in range(50)]
    assert len({source.track_index for source in uniform}) == 4
    mismatch = {name: np.mean([viewing_mismatch(like, sampler.box(s)) for s in draws])
                for name, draws in (("matched", matched), ("uniform", uniform))}  # fmt: skip
    assert mismatch["matched"] < 0.1 < 0.5 < mismatch["uniform"]


def test_load_returns_the_source_sweeps_and_boxes() -> None:
    labelled = labelled_scene((make_track(0, [0, 1, 2, 3]),), 4)
    sampler = SourcePairSampler([labelled])
    source = sampler.sample(2, np.random.default_rng(3))
    pair = sampler.load(source)
    assert pair.points_1 is labelled.sequence.frames[source.frame_1].points
    np.testing.assert_array_equal(pair.box_2, labelled.tracks[0].box_at(source.frame_2))


def test_motion_augment_replaces_the_target_and_keeps_the_pseudo_motion() -> None:
    source_scene = labelled_scene((make_track(0, [0, 1, 2, 3, 4]),), 5, seed=1)
    sampler = SourcePairSampler([source_scene])
    # The destination: an unlabelled object (channel 3 = 9) and two slightly wrong pseudo boxes.
    dest_scene = labelled_scene((make_track(8, [0, 1], x0=30.0),), 2, seed=2)
    pseudo_1 = dest_scene.tracks[0].boxes[0] + [0.2, -0.1, 0, 0.1, 0.3, 0, 0.05]
    pseudo_2 = dest_scene.tracks[0].boxes[1] + [0.3, 0.1, 0, 0.1, 0.3, 0, 0.02]
    frames = dest_scene.sequence.frames
    dest = BoxedPair(frames[0].points, frames[1].points, pseudo_1, pseudo_2)

    out, source = motion_augment(
        dest, 1, sampler, np.random.default_rng(4), MotionAugmentConfig(probability=1.0)
    )
    assert source is not None and source.frame_2 - source.frame_1 == 1
    np.testing.assert_allclose(rtm_between(out.box_1, out.box_2), rtm_between(pseudo_1, pseudo_2), atol=1e-9)
    for points, box in ((out.points_1, out.box_1), (out.points_2, out.box_2)):
        inside = points_in_box(points[:, :3].astype(np.float64), box, margin=1e-4)
        # Inside the pseudo box: the labelled object's 200 points (channel 1) and maybe ground, none of 9.
        assert np.sum(points[inside, 3] == 1.0) == 200
        assert not np.any(points[inside, 3] == 9.0)

    unchanged, none = motion_augment(
        dest, 1, sampler, np.random.default_rng(4), MotionAugmentConfig(probability=0.0)
    )
    assert unchanged is dest and none is None
    no_source, none = motion_augment(
        dest, 7, sampler, np.random.default_rng(4), MotionAugmentConfig(probability=1.0)
    )
    assert no_source is dest and none is None


def test_motion_augment_is_applied_with_probability_p() -> None:
    sampler = SourcePairSampler([labelled_scene((make_track(0, [0, 1, 2]),), 3)])
    frames = labelled_scene((make_track(5, [0, 1], x0=30.0),), 2, seed=3).sequence.frames
    dest = BoxedPair(frames[0].points, frames[1].points, np.zeros(7) + 1, np.zeros(7) + 1)
    rng = np.random.default_rng(5)
    applied = [
        motion_augment(dest, 1, sampler, rng, MotionAugmentConfig(probability=0.3))[1] is not None
        for _ in range(1000)
    ]
    assert 0.25 < np.mean(applied) < 0.35
