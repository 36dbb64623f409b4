"""The offline labeller: the best boxes autolabel can make from each object's first box.

Offline, every frame of a log is there at once, so each track is estimated twice and smoothed:

1. forward: from the given first box to the track's last frame (``offline_pass.run_pass``:
   motion priors refined by registering the object's accumulated template);
2. backward: from the last frame the forward pass was confident about (``backward_start``)
   back to the first, over the time-reversed sequence, starting with the forward pass's
   template and velocity, so it knows the object's whole shape from the start;
3. per frame, the confidence from both passes' fit and agreement; with ``fuse_backward`` the
   boxes are blended too (``keyframes.fuse_forward_backward``: by confidence and frames travelled);
4. a confidence-weighted local polynomial over the whole track (``smoothing.smooth_boxes``),
   the given box held fixed.

Confidence per box = registration fit (the share of the template matched, times a point-count
factor) times forward/backward agreement exp(-d / agreement_scale_m), d the distance (m)
between the two passes' centres; frames only the forward pass reached get half agreement. So
the review queue puts first the boxes the two passes disagree on or that matched nothing. Each
track keeps the two factors per box as ``extras["fit"]`` and ``extras["agreement"]`` (1 on the
given box), which label-free model selection scores (``model_selection``).

With a motion model (a learned tracker) its proposal is one more prior of every step; without
one the labeller needs no network at all. Boxes: (7,) ``(x, y, z, w, l, h, yaw)`` in the LiDAR
frame, metres, radians; each track keeps its first box's size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import torch

from autolabel.data.types import Sequence, Track
from autolabel.errors import ConfigError
from autolabel.refine.keyframes import fuse_forward_backward
from autolabel.refine.offline_pass import PassConfig, PassResult, PassStart, run_pass
from autolabel.refine.smoothing import SmoothingConfig, smooth_boxes
from autolabel.tracking import Tracker, TrackRequest


@dataclass(frozen=True)
class OfflineLabellerConfig:
    """The passes, their fusion and the smoothing.

    passes: registration and template settings shared by both passes.
    backward: run the backward pass (False: forward and smoothing only).
    fuse_backward: blend the backward pass's boxes into the forward ones (by confidence and
        frames travelled); False keeps the forward boxes and uses the backward pass for the
        confidence alone. On the simulated validation set (seed 303, 97 tracks) the blend lowered
        Success from 36.9 to 33.1: the backward pass starts from an estimate, not a label.
    backward_start_confidence: the backward pass starts at the last frame whose forward
        confidence reaches this; a track with no such frame past its first is forward only.
    agreement_scale_m: metres of forward/backward disagreement that cut the confidence by 1/e.
    smoothing: the local polynomial over the fused track (half_window 0: off).
    """

    passes: PassConfig = field(default_factory=PassConfig)
    backward: bool = True
    fuse_backward: bool = False
    backward_start_confidence: float = 0.5
    agreement_scale_m: float = 0.3
    smoothing: SmoothingConfig = field(default_factory=lambda: SmoothingConfig(half_window=2, order=2))

    def __post_init__(self) -> None:
        if not 0 <= self.backward_start_confidence <= 1 or self.agreement_scale_m <= 0:
            raise ConfigError(
                "OfflineLabellerConfig needs backward_start_confidence in [0, 1] and agreement_scale_m > 0, "
                f"got {self.backward_start_confidence}, {self.agreement_scale_m}"
            )


def label_offline(
    requests: list[TrackRequest],
    motion: Tracker | None = None,
    config: OfflineLabellerConfig | None = None,
    progress: bool = False,
) -> list[Track]:
    """One labelled Track per request (its frames first..last, source "auto", scores = confidence).

    Requests of one sequence run batched; sequences one after another.
    """
    config = config or OfflineLabellerConfig()
    groups: dict[int, list[int]] = {}
    for i, request in enumerate(requests):
        groups.setdefault(id(request.sequence), []).append(i)
    labelled: list[Track | None] = [None] * len(requests)
    with torch.inference_mode():  # a motion model's proposals need no autograd graph
        for rows in groups.values():
            own = [requests[i] for i in rows]
            for i, track in zip(rows, _label_sequence(own, motion, config, progress), strict=True):
                labelled[i] = track
    return [track for track in labelled if track is not None]


def _sweep_loader(sequence: Sequence, reverse: bool = False):  # noqa: ANN202 (a cached closure)
    """Frame number -> (N, C) float32 tensor or None; the last few sweeps are cached."""
    n = len(sequence)

    @lru_cache(maxsize=4)
    def sweep(index: int) -> torch.Tensor | None:
        frame = sequence.frames[n - 1 - index if reverse else index]
        if frame.missing or len(frame.points) == 0:
            return None
        points = frame.points if frame.points.flags.writeable else frame.points.copy()
        return torch.from_numpy(points)

    return sweep


def _label_sequence(
    requests: list[TrackRequest], motion: Tracker | None, config: OfflineLabellerConfig, progress: bool
) -> list[Track]:
    sequence = requests[0].sequence
    n = len(sequence)
    first = np.array([r.first_frame for r in requests], dtype=np.int64)
    last = np.array([r.last_frame for r in requests], dtype=np.int64)
    start = PassStart(first, last, torch.from_numpy(np.stack([r.first_box for r in requests]).astype(np.float64)))
    label = f"{sequence.name} forward" if progress else None
    forward = run_pass(_sweep_loader(sequence), start, motion, config.passes, progress=label)
    ends = _backward_starts(forward, first, config)
    backward = None
    rows = np.flatnonzero(ends > first + 1) if config.backward else np.zeros(0, dtype=np.int64)
    if len(rows):
        index = torch.from_numpy(rows)
        reversed_start = PassStart(
            first_frame=n - 1 - ends[rows],
            last_frame=n - 1 - first[rows],
            first_box=torch.from_numpy(np.stack([forward.boxes[i][ends[i] - first[i]] for i in rows])),
            velocity=-forward.velocity[index],
            template=forward.template[index],
            template_weight=forward.template_weight[index],
        )
        label = f"{sequence.name} backward" if progress else None
        backward = run_pass(_sweep_loader(sequence, reverse=True), reversed_start, motion, config.passes, label)
    tracks = []
    for i, request in enumerate(requests):
        position = np.searchsorted(rows, i)
        own_backward = None
        if backward is not None and position < len(rows) and rows[position] == i:
            own_backward = (backward.boxes[position][::-1], backward.confidence[position][::-1])
        boxes, fit, agreement = _fuse(forward.boxes[i], forward.confidence[i], own_backward, config)
        confidence = fit * agreement
        frames = np.arange(first[i], last[i] + 1, dtype=np.int64)
        fixed = frames == first[i]
        boxes = smooth_boxes(frames, boxes, confidence, config.smoothing, fixed)
        extras = {"fit": fit, "agreement": agreement}
        tracks.append(Track(request.track_id, request.category, frames, boxes, confidence, source="auto",
                            extras=extras))  # fmt: skip
    return tracks


def _backward_starts(forward: PassResult, first: np.ndarray, config: OfflineLabellerConfig) -> np.ndarray:
    """(B,) the frame each track's backward pass starts from: its last confident forward frame."""
    ends = first.copy()
    for i, confidence in enumerate(forward.confidence):
        confident = np.flatnonzero(confidence[1:] >= config.backward_start_confidence)
        if len(confident):
            ends[i] = first[i] + 1 + int(confident[-1])
    return ends


def _fuse(
    forward_boxes: np.ndarray,
    forward_conf: np.ndarray,
    backward: tuple[np.ndarray, np.ndarray] | None,
    config: OfflineLabellerConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, 7) forward boxes and (T,) confidence, with an optional backward run over the first
    T_b <= T frames -> (T, 7) boxes (blended with the backward run only with ``fuse_backward``),
    (T,) registration fit and (T,) forward/backward agreement (0.5 where only the forward pass
    went); their product is the confidence, both are 1 on the given first box."""
    boxes, fit, agreement = forward_boxes.copy(), forward_conf.copy(), np.full(len(forward_conf), 0.5)
    if backward is not None:
        backward_boxes, backward_conf = backward
        span = len(backward_boxes)
        backward_conf = backward_conf.copy()
        backward_conf[-1] = forward_conf[span - 1]  # the backward start is the forward box itself
        fixed = np.zeros(span, dtype=bool)
        fixed[0] = True
        fused, fit[:span] = fuse_forward_backward(
            forward_boxes[:span], forward_conf[:span], backward_boxes, backward_conf,
            forward_distance=np.arange(span), backward_distance=np.arange(span)[::-1], fixed=fixed,
        )  # fmt: skip
        disagreement = np.linalg.norm(forward_boxes[:span, :3] - backward_boxes[:, :3], axis=1)
        if config.fuse_backward:
            boxes[:span] = fused
        agreement[:span] = np.exp(-disagreement / config.agreement_scale_m)
    fit[0] = agreement[0] = 1.0
    return boxes, fit, agreement

