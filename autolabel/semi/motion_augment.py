"""Alg. 1 as a whole: pick a labelled source pair with the same interval, then delete-cut-paste.

Lines 1-5 of M²-Track's Alg. 1: draw a labelled track uniformly, then a first frame t1'
uniformly among those whose box at t1' + (t2 - t1) is labelled too, so the pasted object
changes between its two frames exactly as much as a real object over that interval. A
"labelled sequence" of the paper is one target's tracklet, so the draw is over tracks.

The augmentation is applied with probability p (``MotionAugmentConfig.probability``); the
random numbers are drawn in a fixed order (coin, track, frame), so a sample's result depends
on its generator only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autolabel.data.types import LabelledSequence, Track
from autolabel.semi.delete_cut_paste import BoxedPair, MotionAugmentConfig, delete_cut_paste_pair, viewing_mismatch


@dataclass(frozen=True)
class SourcePair:
    """Two labelled frames of one track: ``frame_2 - frame_1`` is the requested interval.

    sequence_index / track_index: positions in the sampler's sequences and that sequence's tracks.
    """

    sequence_index: int
    track_index: int
    frame_1: int
    frame_2: int


def pair_starts(track: Track, interval: int) -> np.ndarray:
    """(S,) int64 frames f of ``track`` such that f + interval is labelled too, increasing."""
    frames = np.asarray(track.frames, dtype=np.int64)
    return frames[np.isin(frames + interval, frames)]


class SourcePairSampler:
    """Draws source pairs from labelled sequences (Alg. 1 lines 1-5) and loads their sweeps.

    The start frames for each interval are computed once per interval and reused, so the
    per-sample cost is two integer draws. Only frame numbers are held until ``load``.
    """

    def __init__(self, sequences: Sequence[LabelledSequence]) -> None:
        self.sequences = list(sequences)
        self._tracks = [
            (sequence_index, track_index, track)
            for sequence_index, labelled in enumerate(self.sequences)
            for track_index, track in enumerate(labelled.tracks)
        ]
        self._starts: dict[int, list[np.ndarray]] = {}

    def starts(self, interval: int) -> list[np.ndarray]:
        """Per track (flattened over the sequences), the frames a pair of ``interval`` can start at."""
        if interval < 1:
            raise ValueError(f"interval must be >= 1 frame, got {interval}")
        if interval not in self._starts:
            self._starts[interval] = [pair_starts(track, interval) for _, _, track in self._tracks]
        return self._starts[interval]

    def sample(
        self,
        interval: int,
        rng: np.random.Generator,
        category: str | None = None,
        exclude: tuple[int, int] | None = None,
        like: np.ndarray | None = None,
        candidates: int = 1,
    ) -> SourcePair | None:
        """A random source pair ``interval`` frames apart, or None when no track has one.

        category: only tracks of this category (paste a car into a car's box).
        exclude: a (sequence_index, track_index) never drawn, e.g. the destination's own track
            in the GT-based variant, so the augmentation shows another object's appearance.
        like / candidates: with a (7,) destination box and candidates > 1, draw that many pairs
            and return the one whose first box the sensor sees most like ``like``
            (``viewing_mismatch``); candidates = 1 is the uniform draw, whatever ``like``.
        """
        first = self._sample_one(interval, rng, category, exclude)
        if like is None or candidates == 1 or first is None:
            return first
        drawn = [first] + [self._sample_one(interval, rng, category, exclude) for _ in range(candidates - 1)]
        return min(drawn, key=lambda source: viewing_mismatch(like, self.box(source)))

    def box(self, source: SourcePair) -> np.ndarray:
        """(7,) the source object's box in its first frame."""
        box = self.sequences[source.sequence_index].tracks[source.track_index].box_at(source.frame_1)
        if box is None:
            raise KeyError(f"source track {source.track_index} has no box at frame {source.frame_1}")
        return box

    def _sample_one(
        self, interval: int, rng: np.random.Generator, category: str | None, exclude: tuple[int, int] | None
    ) -> SourcePair | None:
        starts = self.starts(interval)
        eligible = [
            k
            for k, (sequence_index, track_index, track) in enumerate(self._tracks)
            if len(starts[k]) > 0
            and (category is None or track.category == category)
            and (sequence_index, track_index) != exclude
        ]
        drawn = _draw(starts, eligible, rng)
        if drawn is None:
            return None
        k, first = drawn
        sequence_index, track_index, _ = self._tracks[k]
        return SourcePair(sequence_index, track_index, first, first + interval)

    def load(self, source: SourcePair) -> BoxedPair:
        """The source pair's two sweeps (N, C) float32 and ground-truth boxes (7,) float64."""
        labelled = self.sequences[source.sequence_index]
        track = labelled.tracks[source.track_index]
        box_1, box_2 = track.box_at(source.frame_1), track.box_at(source.frame_2)
        if box_1 is None or box_2 is None:
            raise KeyError(f"track {track.track_id} has no box at frame {source.frame_1} or {source.frame_2}")
        frames = labelled.sequence.frames
        return BoxedPair(
            frames[source.frame_1].points, frames[source.frame_2].points, box_1.copy(), box_2.copy()
        )


def sample_source_pair(
    tracks: Sequence[Track], interval: int, rng: np.random.Generator
) -> tuple[int, int, int] | None:
    """Alg. 1 lines 1-5 over plain tracks: -> (track index, t1', t2' = t1' + interval) or None.

    A track is drawn uniformly among those holding two boxes ``interval`` frames apart, then
    t1' uniformly among its such frames. For repeated draws use ``SourcePairSampler``.
    """
    if interval < 1:
        raise ValueError(f"interval must be >= 1 frame, got {interval}")
    starts = [pair_starts(track, interval) for track in tracks]
    drawn = _draw(starts, [k for k, frames in enumerate(starts) if len(frames) > 0], rng)
    if drawn is None:
        return None
    k, first = drawn
    return k, first, first + interval


def _draw(starts: list[np.ndarray], eligible: list[int], rng: np.random.Generator) -> tuple[int, int] | None:
    """A track uniformly among ``eligible`` (each with >= 1 start), then one of its starts."""
    if not eligible:
        return None
    k = eligible[int(rng.integers(len(eligible)))]
    return k, int(starts[k][rng.integers(len(starts[k]))])


def motion_augment(
    dest: BoxedPair,
    interval: int,
    sampler: SourcePairSampler,
    rng: np.random.Generator,
    config: MotionAugmentConfig | None = None,
    category: str | None = None,
    exclude: tuple[int, int] | None = None,
) -> tuple[BoxedPair, SourcePair | None]:
    """With probability p, replace the destination pair's target by a labelled object (Alg. 1).

    dest: frames t1 and t2 = t1 + interval with their pseudo boxes (pseudo-label-based
    augmentation) or ground-truth boxes (GT-based, usually with ``exclude`` = its own track).
    -> (the pair, augmented or not; the source used, None when the coin said no or no labelled
    track has a pair with this interval).
    """
    config = config or MotionAugmentConfig()
    if rng.random() >= config.probability:
        return dest, None
    source = sampler.sample(interval, rng, category=category, exclude=exclude, like=dest.box_1,
                            candidates=config.source_candidates)  # fmt: skip
    if source is None:
        return dest, None
    augmented = delete_cut_paste_pair(dest, sampler.load(source), gamma=config.gamma, anchor=config.anchor)
    return augmented, source
