"""Unlabelled sequences (a first box per object) and their pseudo labels (SEMIM Sec. 4.2).

In SEMIM's setting an unlabelled sequence comes with only the first box of each target
(``FirstBoxes``). ``pseudo_label`` follows every target of every sequence from its first box
and returns the tracks as pseudo labels: a box and a confidence on every frame from the first
box to the last frame asked for, ``source="pseudo"``. Three labellers (``SemimConfig.pseudo_labeller``):

- "offline" (the default): the offline labeller (autolabel.refine.offline_labeller) with the
  trained network as its motion prior: forward and backward passes registering each object's
  accumulated template, smoothing; confidence = registration fit x forward/backward agreement.
  Every track of a sequence advances in one batch, the sequences one after another;
- "registration": the same without the network (constant-velocity prior only);
- "forward": the network's own frame-by-frame tracking through the shared tracking loop
  (``autolabel.tracking.track``, batched over all sequences at once), as in the paper.

Boxes: (7,) float64 ``(x, y, z, w, l, h, yaw)`` in the LiDAR frame of their frame, metres.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn

from autolabel.data.types import LabelledSequence, Sequence, Track
from autolabel.errors import InputError
from autolabel.network_tracker import NetworkTracker
from autolabel.refine.offline_labeller import OfflineLabellerConfig, label_offline
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.config import PSEUDO_LABELLERS, PseudoLabeller
from autolabel.tracking import TrackingConfig, TrackRequest, track


@dataclass(frozen=True)
class TrackStart:
    """One object to follow: its id, category and first box.

    first_frame: the frame of ``first_box`` (7,) float64. last_frame: the last frame to follow
    (inclusive); None: to the end of the sequence.
    """

    track_id: int
    category: str
    first_frame: int
    first_box: np.ndarray
    last_frame: int | None = None


@dataclass(frozen=True)
class FirstBoxes:
    """An unlabelled sequence: its sweeps and, per object, only the first box (SEMIM's setting)."""

    sequence: Sequence
    tracks: tuple[TrackStart, ...]

    def __post_init__(self) -> None:
        n = len(self.sequence)
        for start in self.tracks:
            where = f"sequence {self.sequence.name!r}, track {start.track_id}"
            box = np.asarray(start.first_box)
            if box.shape != (7,) or not np.all(np.isfinite(box)):
                raise InputError(None, f"{where}: the first box must be 7 finite numbers, got {box}")
            last = n - 1 if start.last_frame is None else start.last_frame
            if not 0 <= start.first_frame <= last < n:
                raise InputError(None, f"{where}: frames {start.first_frame}..{last} outside the {n} frames")

    def requests(self) -> list[TrackRequest]:
        """One tracking request per object, in ``tracks`` order."""
        end = len(self.sequence) - 1
        return [
            TrackRequest(
                sequence=self.sequence,
                track_id=start.track_id,
                category=start.category,
                first_frame=start.first_frame,
                first_box=np.asarray(start.first_box, dtype=np.float64),
                last_frame=end if start.last_frame is None else start.last_frame,
            )
            for start in self.tracks
        ]


def first_boxes_of(labelled: LabelledSequence, to_sequence_end: bool = False) -> FirstBoxes:
    """Drop the labels of ``labelled`` but each track's first box.

    to_sequence_end: follow every object to the end of the sequence, not only over its
    labelled span (which is unknown in a real unlabelled sequence).
    """
    return FirstBoxes(
        labelled.sequence,
        tuple(
            TrackStart(
                track_id=t.track_id,
                category=t.category,
                first_frame=int(t.frames[0]),
                first_box=np.array(t.boxes[0], dtype=np.float64),
                last_frame=None if to_sequence_end else int(t.frames[-1]),
            )
            for t in labelled.tracks
            if len(t)
        ),
    )


def keep_categories(unlabelled: SequenceABC[FirstBoxes], categories: SequenceABC[str]) -> list[FirstBoxes]:
    """The same sequences with only the objects of ``categories``."""
    wanted = set(categories)
    return [FirstBoxes(u.sequence, tuple(t for t in u.tracks if t.category in wanted)) for u in unlabelled]


def pseudo_label(
    model: nn.Module,
    search_config: SearchRegionConfig,
    unlabelled: SequenceABC[FirstBoxes],
    device: str | torch.device = "cpu",
    progress: bool = True,
    tracking_config: TrackingConfig | None = None,
    model_id: str | None = None,
    labeller: PseudoLabeller = "offline",
    offline_config: OfflineLabellerConfig | None = None,
) -> list[LabelledSequence]:
    """Label every object of ``unlabelled`` by ``labeller``; one LabelledSequence per input, in order.

    search_config: the search region the model was trained on (``LoadedCheckpoint.search_config``).
    Each track has a box and a score in [0, 1] (the labeller's confidence, 1 on the given first
    box) on every frame from its first box to its last frame, ``source="pseudo"`` and
    ``model_id``. tracking_config: the "forward" labeller's loop; offline_config: the "offline"
    and "registration" labellers'. The model runs in eval mode and gets its previous mode back.
    """
    if labeller not in PSEUDO_LABELLERS:
        raise InputError(None, f"unknown pseudo labeller {labeller!r}; expected one of {PSEUDO_LABELLERS}")
    requests = [request for u in unlabelled for request in u.requests()]
    was_training = model.training
    try:
        tracker = NetworkTracker(model, search_config, device)
        if not requests:
            tracks = []
        elif labeller == "forward":
            tracks = track(requests, tracker, tracking_config or TrackingConfig(), progress=progress)
        else:
            motion = tracker if labeller == "offline" else None
            tracks = label_offline(requests, motion, offline_config or OfflineLabellerConfig(), progress=progress)
    finally:
        model.train(was_training)
    labelled: list[LabelledSequence] = []
    position = 0
    for u in unlabelled:
        mine = tracks[position : position + len(u.tracks)]
        position += len(u.tracks)
        pseudo = tuple(replace(t, source="pseudo", model_id=model_id) for t in mine)
        labelled.append(LabelledSequence(u.sequence, pseudo))
    return labelled


def confident_prefixes(sequences: SequenceABC[LabelledSequence], min_confidence: float) -> list[LabelledSequence]:
    """Each pseudo track cut before its first frame scored below ``min_confidence``.

    A tracker that loses its target rarely finds it again, and every later box of the track
    is then a label of the background; the frames before the first low score are the ones
    worth training on. The first box (the given one) is always kept; a track without scores
    is kept whole. Tracks left with a single box give no training pair.
    """

    def end(t: Track) -> int:
        if t.scores is None:
            return len(t)
        low = np.flatnonzero(t.scores[1:] < min_confidence)
        return len(t) if len(low) == 0 else int(low[0]) + 1

    return _cut_tracks(sequences, end)


def leading_frames(sequences: SequenceABC[LabelledSequence], max_frames: int) -> list[LabelledSequence]:
    """Each pseudo track cut to the boxes less than ``max_frames`` frames after its first.

    A pseudo track drifts away from its object with the distance from the given first box (on the
    long-track domain-shift benchmark its mean IoU falls from 0.50 over the first 10 frames to 0.14
    after 150), and its scores rank that drift only weakly; the frame distance itself does not
    depend on the labeller's scores.
    """
    return _cut_tracks(sequences, lambda t: int(np.count_nonzero(t.frames - t.frames[0] < max_frames)))


def _cut_tracks(sequences: SequenceABC[LabelledSequence], end: Callable[[Track], int]) -> list[LabelledSequence]:
    """Every track of ``sequences`` cut to its first ``end(track)`` boxes (frames ascending)."""
    kept: list[LabelledSequence] = []
    for labelled in sequences:
        tracks = []
        for t in labelled.tracks:
            stop = end(t) if len(t) else 0
            extras = {name: values[:stop] for name, values in t.extras.items()}
            scores = None if t.scores is None else t.scores[:stop]
            tracks.append(replace(t, frames=t.frames[:stop], boxes=t.boxes[:stop], scores=scores, extras=extras))
        kept.append(LabelledSequence(labelled.sequence, tuple(tracks)))
    return kept


def label_statistics(sequences: SequenceABC[LabelledSequence]) -> dict[str, float]:
    """Counts and the mean per-frame confidence of some (pseudo) labels, for reports."""
    tracks = [t for s in sequences for t in s.tracks]
    scores = [t.scores for t in tracks if t.scores is not None and len(t.scores)]
    return {
        "sequences": float(len(sequences)),
        "tracks": float(len(tracks)),
        "boxes": float(sum(len(t) for t in tracks)),
        "mean_score": float(np.mean(np.concatenate(scores))) if scores else float("nan"),
    }
