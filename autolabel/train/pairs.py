"""Training pair specs: (sequence, track, frame t - gap, frame t) drawn from labelled sequences.

M²-Track trains on frame pairs; with gaps 1..max_gap (default 2) the network also sees RTMs
over longer intervals, which the tracker's multi-frame ensembling (t-1 and t-2) relies on.

Pairs whose previous ground-truth box holds fewer than ``min_prev_points`` points are dropped
here, once, instead of being rejected and retried inside the data loader (the official code
asserts and retries). Why drop them: the previous box is the network's reference; with no
point in it the prior-targetness and box-aware channels describe nothing and the target at t-1
is unobservable, and such fully occluded boxes are where labels are least reliable. Counting
needs each labelled sweep once, so it is optional (``min_prev_points=0`` reads no sweep).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autolabel.data.types import LabelledSequence, Track
from autolabel.errors import ConfigError
from autolabel.geometry import count_in_box


@dataclass(frozen=True)
class PairConfig:
    """Which pairs to train on.

    max_gap: the largest frame gap t - (t-gap) used (gaps 1..max_gap).
    min_prev_points: fewest points the previous ground-truth box must hold (0: no check,
        and no sweep is read while building the specs).
    categories: tracks of these categories only; empty = every category.
    """

    max_gap: int = 2
    min_prev_points: int = 1
    categories: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.max_gap < 1 or self.min_prev_points < 0:
            raise ConfigError(f"PairConfig needs max_gap >= 1 and min_prev_points >= 0, got {self}")


@dataclass(frozen=True)
class PairSpec:
    """One training pair: the track's boxes at ``prev_frame`` and ``cur_frame`` of one sequence.

    sequence_index / track_index: positions in the list given to build_pair_specs and in that
    sequence's tracks. prev_box_points / cur_box_points: points inside each ground-truth box,
    None when not counted. weight: loss weight (1 for labelled data, lambda for pseudo labels).
    """

    sequence_index: int
    sequence_name: str
    track_index: int
    track_id: int
    prev_frame: int
    cur_frame: int
    weight: float = 1.0
    prev_box_points: int | None = None
    cur_box_points: int | None = None

    @property
    def pair_id(self) -> str:
        """Stable id, independent of list positions: ``sequence/track/prev-cur``.

        Unique as long as sequence names are (a track id is unique within its sequence).
        """
        return f"{self.sequence_name}/{self.track_id}/{self.prev_frame}-{self.cur_frame}"


def build_pair_specs(
    sequences: Sequence[LabelledSequence], config: PairConfig | None = None, weight: float = 1.0
) -> list[PairSpec]:
    """Every (track, t - gap, t) pair with both boxes labelled, in sequence/track/frame order."""
    config = config or PairConfig()
    specs: list[PairSpec] = []
    for sequence_index, labelled in enumerate(sequences):
        tracks = [
            (index, track)
            for index, track in enumerate(labelled.tracks)
            if not config.categories or track.category in config.categories
        ]
        candidates = [
            (index, track, prev, cur) for index, track in tracks for prev, cur in _frame_pairs(track, config)
        ]
        counts = _box_point_counts(labelled, candidates) if config.min_prev_points > 0 else {}
        for track_index, track, prev, cur in candidates:
            prev_count = counts.get((track_index, prev))
            if prev_count is not None and prev_count < config.min_prev_points:
                continue
            specs.append(
                PairSpec(
                    sequence_index=sequence_index,
                    sequence_name=labelled.sequence.name,
                    track_index=track_index,
                    track_id=track.track_id,
                    prev_frame=prev,
                    cur_frame=cur,
                    weight=weight,
                    prev_box_points=prev_count,
                    cur_box_points=counts.get((track_index, cur)),
                )
            )
    return specs


def data_fingerprint(specs: Sequence[PairSpec]) -> str:
    """sha256 hex of the sorted pair ids and weights: what a checkpoint records as its data."""
    digest = hashlib.sha256()
    for pair_id, weight in sorted((spec.pair_id, spec.weight) for spec in specs):
        digest.update(f"{pair_id}:{weight!r}\n".encode())
    return digest.hexdigest()


def _frame_pairs(track: Track, config: PairConfig) -> list[tuple[int, int]]:
    """(prev, cur) frame numbers with both boxes labelled and cur - prev in 1..max_gap."""
    labelled = {int(frame) for frame in track.frames}
    return [
        (cur - gap, cur)
        for cur in sorted(labelled)
        for gap in range(1, config.max_gap + 1)
        if cur - gap in labelled
    ]


def _box_point_counts(
    labelled: LabelledSequence, candidates: list[tuple[int, Track, int, int]]
) -> dict[tuple[int, int], int]:
    """{(track_index, frame): points inside that track's box} for the frames the pairs use.

    Reads each needed sweep once; a missing sweep counts 0 points for every box.
    """
    boxes_by_frame: dict[int, dict[int, np.ndarray]] = {}
    for track_index, track, prev, cur in candidates:
        for frame in (prev, cur):
            box = track.box_at(frame)
            if box is not None:
                boxes_by_frame.setdefault(frame, {})[track_index] = box
    counts: dict[tuple[int, int], int] = {}
    for frame_number in sorted(boxes_by_frame):
        frame = labelled.sequence.frames[frame_number]
        xyz = frame.xyz
        for track_index, box in boxes_by_frame[frame_number].items():
            counts[(track_index, frame_number)] = 0 if frame.missing else count_in_box(xyz, box)
    return counts
