"""Offline refinement of a finished track: forward/backward fusion, then temporal smoothing.

Online tracking only looks back; offline, every box can also be estimated from the future.
``refine_track`` tracks the object again backward in time from its last box and fuses the two
runs (``fuse_forward_backward``), then ``smooth_boxes`` fits a confidence-weighted local
polynomial (a Savitzky-Golay filter that tolerates missing frames and unequal weights) to the
centre, size and unwrapped yaw of each window of frames. A polynomial of degree >= 1 keeps a
constant-velocity track exactly, and frames held fixed (keyframes, the given first box) are
returned unchanged.

Boxes: (T, 7) ``(x, y, z, w, l, h, yaw)`` in the LiDAR frame, metres, radians; frames are frame
numbers (strictly increasing, gaps allowed).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from autolabel.data.types import Sequence, Track
from autolabel.errors import ConfigError
from autolabel.geometry import wrap_angle
from autolabel.refine.keyframes import fuse_forward_backward, reversed_sequence, unreverse_track
from autolabel.tracking import Tracker, TrackingConfig, TrackRequest
from autolabel.tracking import track as run_tracking


@dataclass(frozen=True)
class SmoothingConfig:
    """The local polynomial smoother.

    half_window: boxes on each side of the one being smoothed (0 turns smoothing off).
    order: polynomial degree; 1 keeps constant velocity, 2 also constant acceleration (turns).
    confidence_floor: weight of a box whose confidence is 0 (a hold-over on a missing sweep),
        so a window of zero-confidence boxes is still defined.
    """

    half_window: int = 3
    order: int = 2
    confidence_floor: float = 0.05

    def __post_init__(self) -> None:
        if self.half_window < 0 or self.order < 0:
            raise ConfigError(f"SmoothingConfig needs half_window >= 0 and order >= 0, got {self}")
        if not 0.0 < self.confidence_floor <= 1.0:
            raise ConfigError(
                f"SmoothingConfig.confidence_floor must be in (0, 1], got {self.confidence_floor}"
            )


def smooth_boxes(
    frames: np.ndarray,
    boxes: np.ndarray,
    confidence: np.ndarray | None = None,
    config: SmoothingConfig | None = None,
    fixed: np.ndarray | None = None,
) -> np.ndarray:
    """(T,) frame numbers, (T, 7) boxes, (T,) confidence in [0, 1] -> (T, 7) smoothed boxes.

    Each box is replaced by the value at its own frame of the weighted least-squares polynomial
    through the 2 * half_window + 1 boxes around it (fewer at the ends), weights
    max(confidence, floor). Yaw is unwrapped first so a track crossing +-pi stays continuous.
    fixed: (T,) bool rows returned exactly as given. Windows with fewer boxes than the
    polynomial has coefficients keep their box.
    """
    config = config or SmoothingConfig()
    boxes = np.asarray(boxes, dtype=np.float64)
    frames = np.asarray(frames, dtype=np.float64)
    n = len(boxes)
    if boxes.shape != (n, 7) or frames.shape != (n,):
        raise ValueError(f"need (T,) frames and (T, 7) boxes, got {frames.shape} and {boxes.shape}")
    if n == 0 or config.half_window == 0:
        return boxes.copy()
    weights = np.ones(n) if confidence is None else np.clip(np.asarray(confidence, np.float64), 0.0, 1.0)
    weights = np.maximum(weights, config.confidence_floor)
    values = boxes.copy()
    values[:, 6] = np.unwrap(boxes[:, 6])

    offsets = np.arange(-config.half_window, config.half_window + 1)
    neighbour = np.arange(n)[:, None] + offsets[None, :]  # (T, W) positions
    inside = (neighbour >= 0) & (neighbour < n)
    neighbour = np.clip(neighbour, 0, n - 1)
    tau = frames[neighbour] - frames[:, None]  # (T, W) frames from the box being smoothed
    # Scaling each window's times into [-1, 1] keeps the normal equations well conditioned.
    tau = tau / np.maximum(np.abs(tau).max(axis=1, keepdims=True), 1.0)
    w = weights[neighbour] * inside  # (T, W); 0 outside the track
    degree = config.order + 1
    design = tau[..., None] ** np.arange(degree)  # (T, W, D)
    normal = np.einsum("tw,twi,twj->tij", w, design, design)  # (T, D, D)
    rhs = np.einsum("tw,twi,twc->tic", w, design, values[neighbour])  # (T, D, 7)

    smoothed = values.copy()
    solvable = inside.sum(axis=1) >= degree
    if np.any(solvable):
        # The polynomial's value at tau = 0 is its constant coefficient.
        smoothed[solvable] = np.linalg.solve(normal[solvable], rhs[solvable])[:, 0, :]
    smoothed[:, 6] = wrap_angle(smoothed[:, 6])
    if fixed is not None:
        fixed = np.asarray(fixed, dtype=bool)
        smoothed[fixed] = boxes[fixed]
    return smoothed


def smooth_track(
    track: Track, config: SmoothingConfig | None = None, fixed: np.ndarray | None = None
) -> Track:
    """``smooth_boxes`` on a track, weighted by its scores (all 1 when it has none)."""
    boxes = smooth_boxes(track.frames, track.boxes, track.scores, config, fixed)
    return replace(track, boxes=boxes)


def track_backward(
    sequence: Sequence, track: Track, tracker: Tracker, config: TrackingConfig | None = None
) -> Track:
    """Track the object back in time from ``track``'s last box to its first frame; original frame order.

    The returned scores are the tracker's, times the confidence of the starting box (it is an
    estimate too, unless the track says it is 1).
    """
    n = len(sequence)
    first, last = int(track.frames[0]), int(track.frames[-1])
    request = TrackRequest(
        reversed_sequence(sequence),
        track.track_id,
        track.category,
        n - 1 - last,
        track.boxes[-1],
        n - 1 - first,
    )
    backward = unreverse_track(
        run_tracking([request], tracker, config or TrackingConfig(), progress=False)[0], n
    )
    start_confidence = 1.0 if track.scores is None else float(np.clip(track.scores[-1], 0.0, 1.0))
    return replace(backward, scores=backward.scores * start_confidence)


def refine_track(
    sequence: Sequence,
    track: Track,
    tracker: Tracker,
    tracking_config: TrackingConfig | None = None,
    smoothing: SmoothingConfig | None = None,
    fixed_frames: np.ndarray | None = None,
) -> Track:
    """Forward/backward fusion of a finished (forward-tracked) track, then smoothing.

    fixed_frames: frame numbers whose boxes are kept exactly; by default the track's
    ``extras["keyframe"]`` when it has them, else its first frame (the given box).
    Returns the same frames, the refined boxes, and the fused confidences as scores.
    """
    if len(track) == 0:
        return track
    frames = np.asarray(track.frames, dtype=np.int64)
    if fixed_frames is not None:
        fixed = np.isin(frames, fixed_frames)
    elif "keyframe" in track.extras:
        fixed = np.asarray(track.extras["keyframe"], dtype=bool)
    else:
        fixed = frames == frames[0]
    backward = track_backward(sequence, track, tracker, tracking_config)
    rows = frames - frames[0]  # the backward run has a box on every frame from first to last
    forward_conf = np.ones(len(frames)) if track.scores is None else track.scores
    boxes, confidence = fuse_forward_backward(
        track.boxes,
        forward_conf,
        backward.boxes[rows],
        backward.scores[rows],
        forward_distance=frames - frames[0],
        backward_distance=frames[-1] - frames,
        fixed=fixed,
    )
    boxes = smooth_boxes(frames, boxes, confidence, smoothing, fixed)
    return replace(track, boxes=boxes, scores=confidence)
