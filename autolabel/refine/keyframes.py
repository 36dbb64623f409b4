"""Keyframe gap-filling: a person labels every K-th frame, the tracker fills the frames between.

Each gap between two keyframes a < b is tracked forward from a (with a's box) and backward
from b (with b's box, over the time-reversed sequence); the two estimates are fused by their
confidences and by how far each has travelled from its keyframe, and the keyframes are held
fixed exactly. The usual tools (CVAT, Segments.ai, SUSTechPOINTS) interpolate the centre and
yaw linearly between keyframes instead (``interpolate_between_keyframes``), which cuts the
corners of every turn and misses any speed change.

Boxes: (7,) ``(x, y, z, w, l, h, yaw)`` in the LiDAR frame, metres, radians; frames are frame
numbers of the sequence. The sequence's frames share one LiDAR frame while tracking (as the
tracking loop assumes).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from autolabel.data.types import Frame, FrameSource, Sequence, Track
from autolabel.geometry import wrap_angle
from autolabel.tracking import Tracker, TrackingConfig, TrackRequest
from autolabel.tracking import track as run_tracking


def select_keyframes(track: Track, every_k: int) -> np.ndarray:
    """(K,) int64 positions into ``track.frames`` of its keyframes, increasing.

    Every ``every_k``-th labelled box counting from the first (positions 0, k, 2k, ...) and the
    last labelled box; positions, not frame numbers, so a track with gaps keeps its rhythm.
    """
    if every_k < 1:
        raise ValueError(f"every_k must be >= 1, got {every_k}")
    n = len(track)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.append(np.arange(0, n, every_k, dtype=np.int64), n - 1))


def keyframe_track(track: Track, every_k: int) -> Track:
    """The track restricted to its keyframes (what a person labelling every K-th frame gives)."""
    keep = select_keyframes(track, every_k)
    scores = None if track.scores is None else track.scores[keep]
    return replace(track, frames=track.frames[keep], boxes=track.boxes[keep], scores=scores, extras={})


def interpolate_between_keyframes(
    key_frames: np.ndarray, key_boxes: np.ndarray, frames: np.ndarray
) -> np.ndarray:
    """(K,) increasing frame numbers, (K, 7) boxes, (F,) query frames -> (F, 7) boxes.

    Linear in centre and size, and in yaw along the shorter arc between consecutive keyframes
    (170 deg -> -170 deg passes through 180 deg); frames outside the keyframes' span get the
    nearest keyframe's box.
    """
    key_frames = np.asarray(key_frames, dtype=np.float64)
    key_boxes = np.asarray(key_boxes, dtype=np.float64)
    frames = np.asarray(frames, dtype=np.float64)
    if len(key_frames) == 0 or key_boxes.shape != (len(key_frames), 7):
        raise ValueError(
            f"need (K>=1,) key frames and (K, 7) boxes, got {key_frames.shape}, {key_boxes.shape}"
        )
    if np.any(np.diff(key_frames) <= 0):
        raise ValueError("key_frames must be strictly increasing")
    if len(key_frames) == 1:
        return np.repeat(key_boxes, len(frames), axis=0)
    continuous = key_boxes.copy()
    # Each step takes the shorter way round, so the yaws become one continuous curve.
    steps = wrap_angle(np.diff(key_boxes[:, 6]))
    continuous[:, 6] = key_boxes[0, 6] + np.concatenate([[0.0], np.cumsum(steps)])
    left = np.clip(np.searchsorted(key_frames, frames, side="right") - 1, 0, len(key_frames) - 2)
    span = key_frames[left + 1] - key_frames[left]
    t = np.clip((frames - key_frames[left]) / span, 0.0, 1.0)[:, None]
    boxes = (1 - t) * continuous[left] + t * continuous[left + 1]
    boxes[:, 6] = wrap_angle(boxes[:, 6])
    return boxes


def fuse_forward_backward(
    forward_boxes: np.ndarray,
    forward_conf: np.ndarray,
    backward_boxes: np.ndarray,
    backward_conf: np.ndarray,
    forward_distance: np.ndarray,
    backward_distance: np.ndarray,
    fixed: np.ndarray | None = None,
    confidence_floor: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Blend two estimates of the same T boxes -> ((T, 7) boxes, (T,) confidence in [0, 1]).

    forward_boxes / backward_boxes: (T, 7) from tracking forward / backward in time.
    forward_conf / backward_conf: (T,) their confidences in [0, 1].
    forward_distance / backward_distance: (T,) frames from the box each run started from (a
        tracker drifts with every frame it goes without a label).
    fixed: (T,) bool rows (keyframes) where forward_boxes is kept exactly, with confidence 1.
    Weights: forward (c_f + floor) * d_b / (d_f + d_b), backward (c_b + floor) * d_f / (d_f + d_b):
    at equal confidences this is linear interpolation between the two runs; the floor keeps
    two zero confidences from dividing by zero. Centre and size: the weighted mean; yaw: the
    weighted circular mean; confidence: the weighted mean of the two.
    """
    forward_boxes = np.asarray(forward_boxes, np.float64)
    backward_boxes = np.asarray(backward_boxes, np.float64)
    c_f = np.clip(np.asarray(forward_conf, np.float64), 0.0, 1.0)
    c_b = np.clip(np.asarray(backward_conf, np.float64), 0.0, 1.0)
    d_f = np.asarray(forward_distance, np.float64)
    d_b = np.asarray(backward_distance, np.float64)
    total = d_f + d_b
    near_forward = np.divide(d_b, total, out=np.full_like(total, 0.5), where=total > 0)
    w_f = (c_f + confidence_floor) * near_forward
    w_b = (c_b + confidence_floor) * (1.0 - near_forward)
    share = (w_f / (w_f + w_b))[:, None]  # (T, 1) weight of the forward run
    boxes = share * forward_boxes + (1 - share) * backward_boxes
    sin = share[:, 0] * np.sin(forward_boxes[:, 6]) + (1 - share[:, 0]) * np.sin(backward_boxes[:, 6])
    cos = share[:, 0] * np.cos(forward_boxes[:, 6]) + (1 - share[:, 0]) * np.cos(backward_boxes[:, 6])
    boxes[:, 6] = wrap_angle(np.arctan2(sin, cos))
    confidence = share[:, 0] * c_f + (1 - share[:, 0]) * c_b
    if fixed is not None:
        fixed = np.asarray(fixed, dtype=bool)
        boxes[fixed] = forward_boxes[fixed]
        confidence[fixed] = 1.0
    return boxes, confidence


@dataclass(frozen=True)
class ReversedFrames:
    """A FrameSource showing ``frames`` back to front: index i is frame len - 1 - i.

    The returned Frame has index i and the negated timestamp, so time still increases.
    """

    frames: FrameSource

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> Frame:
        n = len(self.frames)
        if not 0 <= index < n:
            raise IndexError(f"frame {index} outside 0..{n - 1}")
        frame = self.frames[n - 1 - index]
        return replace(frame, index=index, timestamp=-frame.timestamp)


def reversed_sequence(sequence: Sequence) -> Sequence:
    """The sequence in reverse time order (lazy: frames are read on access)."""
    return Sequence(f"{sequence.name}:reversed", ReversedFrames(sequence.frames))


def unreverse_track(reversed_track: Track, n_frames: int) -> Track:
    """A track found on ``reversed_sequence`` of an ``n_frames`` sequence, in the original frame order."""
    scores = None if reversed_track.scores is None else reversed_track.scores[::-1].copy()
    return replace(
        reversed_track,
        frames=(n_frames - 1 - reversed_track.frames)[::-1].copy(),
        boxes=reversed_track.boxes[::-1].copy(),
        scores=scores,
    )


def _gap_requests(sequence: Sequence, backward: Sequence, keyframes: Track) -> list[TrackRequest]:
    """Per gap between consecutive keyframes a < b - 1: the forward request from a, then the backward one from b."""
    key_frames = np.asarray(keyframes.frames, dtype=np.int64)
    n = len(sequence)
    requests: list[TrackRequest] = []
    for j in np.flatnonzero(np.diff(key_frames) > 1):
        a, b = int(key_frames[j]), int(key_frames[j + 1])
        tid, category = keyframes.track_id, keyframes.category
        requests.append(TrackRequest(sequence, tid, category, a, keyframes.boxes[j], b))
        requests.append(TrackRequest(backward, tid, category, n - 1 - b, keyframes.boxes[j + 1], n - 1 - a))
    return requests


def _fused_track(keyframes: Track, runs: list[Track], n_frames: int) -> Track:
    """The filled track of ``keyframes`` from its gaps' runs (forward, backward, forward, ... as requested)."""
    key_frames = np.asarray(keyframes.frames, dtype=np.int64)
    gaps = np.flatnonzero(np.diff(key_frames) > 1)
    frames = np.arange(key_frames[0], key_frames[-1] + 1, dtype=np.int64)
    fixed = np.isin(frames, key_frames)
    forward_boxes = np.zeros((len(frames), 7))
    forward_boxes[fixed] = keyframes.boxes
    backward_boxes = forward_boxes.copy()
    forward_conf, backward_conf = fixed.astype(np.float64), fixed.astype(np.float64)
    forward_distance, backward_distance = np.zeros(len(frames)), np.zeros(len(frames))
    for k, j in enumerate(gaps):
        a, b = int(key_frames[j]), int(key_frames[j + 1])
        rows = slice(a - frames[0], b - frames[0] + 1)
        forward_run, backward_run = runs[2 * k], unreverse_track(runs[2 * k + 1], n_frames)
        forward_boxes[rows], forward_conf[rows] = forward_run.boxes, forward_run.scores
        backward_boxes[rows], backward_conf[rows] = backward_run.boxes, backward_run.scores
        forward_distance[rows] = np.arange(b - a + 1)
        backward_distance[rows] = np.arange(b - a, -1, -1)
    boxes, confidence = fuse_forward_backward(
        forward_boxes, forward_conf, backward_boxes, backward_conf, forward_distance, backward_distance, fixed
    )
    boxes[fixed] = keyframes.boxes  # exactly the labelled boxes, whatever the tracker returned there
    return filled_track(keyframes, frames, boxes, confidence, fixed)


def filled_track(
    keyframes: Track, frames: np.ndarray, boxes: np.ndarray, scores: np.ndarray, fixed: np.ndarray
) -> Track:
    """The "auto" track of a filled keyframe track: (T,) frames, (T, 7) boxes, (T,) scores, (T,) bool
    keyframe flags (``extras["keyframe"]``); id, category and provenance from ``keyframes``."""
    return Track(
        track_id=keyframes.track_id,
        category=keyframes.category,
        frames=frames,
        boxes=boxes,
        scores=scores,
        source="auto",
        run_id=keyframes.run_id,
        model_id=keyframes.model_id,
        extras={"keyframe": fixed},
    )


def fill_gaps_many(
    sequence: Sequence,
    keyframe_tracks: list[Track],
    tracker: Tracker,
    config: TrackingConfig | None = None,
    progress: bool = False,
) -> list[Track]:
    """``fill_gaps`` for every track of ``keyframe_tracks`` of one sequence, in one batched ``track`` call.

    Every gap of every track is tracked forward and backward side by side (one network pass
    per frame step for all of them); returns one filled Track per input track, in order.
    """
    for keyframes in keyframe_tracks:
        if len(keyframes) == 0:
            raise ValueError(f"track {keyframes.track_id}: no keyframe to fill from")
    backward = reversed_sequence(sequence)
    per_track = [_gap_requests(sequence, backward, keyframes) for keyframes in keyframe_tracks]
    requests = [request for requests in per_track for request in requests]
    runs = run_tracking(requests, tracker, config or TrackingConfig(), progress=progress) if requests else []
    filled, start = [], 0
    for keyframes, own in zip(keyframe_tracks, per_track, strict=True):
        filled.append(_fused_track(keyframes, runs[start : start + len(own)], len(sequence)))
        start += len(own)
    return filled


def fill_gaps(
    sequence: Sequence,
    keyframes: Track,
    tracker: Tracker,
    config: TrackingConfig | None = None,
    progress: bool = False,
) -> Track:
    """Boxes on every frame from the first to the last keyframe, keyframes unchanged.

    keyframes: the labelled boxes (frames increasing). Every gap is tracked forward and
    backward, all gaps in one batched ``track`` call, then fused (``fuse_forward_backward``).
    Returns source "auto", scores the fused confidence (1 on keyframes), and
    ``extras["keyframe"]`` (T,) bool marking the keyframes.
    """
    return fill_gaps_many(sequence, [keyframes], tracker, config, progress)[0]
