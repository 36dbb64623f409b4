"""The review queue: which auto-labelled frames a person should look at first.

Frames are ranked worst first: lowest confidence (the tracking loop's score: the tracker's
own score times how many points the box holds), ties broken by the larger jump, the distance
(metres) between the box centre and where its two neighbouring boxes put it (``motion_jumps``).
A tracker that lost its target either scores low or jumps. Tracks labelled by a person
(ground truth, human reviewed) and keyframes (``extras["keyframe"]``) need no review and are
left out.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from autolabel.data.types import BoxSource, Track


@dataclass(frozen=True)
class ReviewConfig:
    """Thresholds that name why a frame is queued (the ranking itself uses no threshold).

    low_confidence: confidence below which the reason is "low confidence".
    jump_m: jump (metres) above which the reason is "motion jump".
    skip_sources: tracks of these sources are not queued.
    """

    low_confidence: float = 0.5
    jump_m: float = 0.5
    skip_sources: tuple[BoxSource, ...] = ("ground_truth", "human_reviewed")


@dataclass(frozen=True)
class ReviewItem:
    """One frame of one track to review.

    confidence: the box's score in [0, 1] (1 when the track has none); jump: metres, see module.
    reason: "low confidence", "motion jump", "low confidence, motion jump", or "lowest ranked"
        when neither threshold is crossed.
    """

    track_id: int
    frame: int
    confidence: float
    reason: str
    jump: float = 0.0


def motion_jumps(frames: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(T,) frame numbers, (T, 7) boxes -> (T,) metres between each centre and its neighbours' path.

    Interior boxes: distance to the point linearly interpolated (by frame number) between the
    previous and the next centre. End boxes: half the distance to the extrapolation of the two
    nearest, since three boxes cannot tell which one is off (at equal spacing both are half
    the second difference, so an interior outlier does not make the end look as bad as itself).
    Tracks of fewer than 3 boxes have no path to compare with: 0.
    """
    n = len(frames)
    if n < 3:
        return np.zeros(n)
    t = np.asarray(frames, dtype=np.float64)
    centres = np.asarray(boxes, dtype=np.float64)[:, :3]
    # For each box the two reference boxes (a, b): its neighbours inside, the two nearest at the ends.
    a, b = np.arange(n) - 1, np.arange(n) + 1
    a[0], b[0] = 1, 2
    a[-1], b[-1] = n - 3, n - 2
    fraction = ((t - t[a]) / (t[b] - t[a]))[:, None]
    expected = centres[a] + fraction * (centres[b] - centres[a])
    jumps = np.linalg.norm(centres - expected, axis=1)
    jumps[[0, -1]] /= 2
    return jumps


def rank_frames_for_review(
    tracks: Iterable[Track], limit: int | None = None, config: ReviewConfig | None = None
) -> list[ReviewItem]:
    """The frames of ``tracks`` worst first: confidence ascending, then jump descending.

    Remaining ties go by track id then frame, so the order is deterministic. limit: at most
    this many items (None: all).
    """
    config = config or ReviewConfig()
    if limit is not None and limit < 0:
        raise ValueError(f"limit must be >= 0, got {limit}")
    ids, frames, confidences, jumps = [], [], [], []
    for track in tracks:
        if track.source in config.skip_sources or len(track) == 0:
            continue
        scores = np.ones(len(track)) if track.scores is None else np.asarray(track.scores, np.float64)
        queued = ~np.asarray(track.extras.get("keyframe", np.zeros(len(track), bool)), dtype=bool)
        ids.append(np.full(int(queued.sum()), track.track_id, dtype=np.int64))
        frames.append(np.asarray(track.frames, dtype=np.int64)[queued])
        confidences.append(scores[queued])
        jumps.append(motion_jumps(track.frames, track.boxes)[queued])
    if not ids:
        return []
    id_, frame, confidence, jump = (np.concatenate(column) for column in (ids, frames, confidences, jumps))
    order = np.lexsort((frame, id_, -jump, confidence))  # the last key sorts first
    if limit is not None:
        order = order[:limit]
    return [
        ReviewItem(
            int(id_[k]),
            int(frame[k]),
            float(confidence[k]),
            _reason(confidence[k], jump[k], config),
            float(jump[k]),
        )
        for k in order
    ]


def _reason(confidence: float, jump: float, config: ReviewConfig) -> str:
    reasons = []
    if confidence < config.low_confidence:
        reasons.append("low confidence")
    if jump > config.jump_m:
        reasons.append("motion jump")
    return ", ".join(reasons) or "lowest ranked"
