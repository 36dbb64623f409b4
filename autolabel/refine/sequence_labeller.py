"""Auto-label every object of one sequence from its init boxes, by one of three labellers.

Without keyframes each object is followed from its first box over its labelled span (to the
sequence's last frame with ``to_end``, and always for an init track of one box) by one of three
labellers (``Labeller``):

- "offline" (the default): autolabel.refine.offline_labeller, a forward pass that registers each
  object's accumulated template from motion priors (constant velocity and the tracker's
  proposal), a backward pass that checks it (the confidence), then smoothing;
- "registration": the same offline labeller without a network (the constant-velocity prior);
- "online": the tracker alone, frame by frame (the single-object-tracking protocol).

With keyframes K the boxes of every K-th labelled frame of each track (counting from its first)
and its last labelled box are kept exactly and every frame between them is filled by registering
the two keyframes' points forward and backward from the interpolated pose
(autolabel.refine.registration_fill: on the simulated benchmark it beats both interpolation and
the cpu-trained tracker's own forward-backward fill); ``to_end`` then also follows the object
from its last keyframe to the sequence's end with the tracker. Boxes: (x, y, z, w, l, h, yaw),
LiDAR frame, metres.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np

from autolabel.data.types import Sequence, Track
from autolabel.errors import InputError
from autolabel.refine.keyframes import keyframe_track
from autolabel.refine.offline_labeller import label_offline
from autolabel.refine.registration_fill import fill_by_registration
from autolabel.tracking import Tracker, TrackingConfig, TrackRequest, request_from_first_box, track

Labeller = Literal["offline", "registration", "online"]
LABELLERS: tuple[str, ...] = ("offline", "registration", "online")


def joined_tail(filled: Track, tail: Track) -> Track:
    """``filled`` (ending on its last keyframe) followed by ``tail`` (which starts there); the tail's
    boxes are not keyframes."""
    keyframe = filled.extras.get("keyframe", np.ones(len(filled), dtype=bool))
    return replace(
        filled,
        frames=np.concatenate([filled.frames, tail.frames[1:]]),
        boxes=np.concatenate([filled.boxes, tail.boxes[1:]]),
        scores=np.concatenate([filled.scores, tail.scores[1:]]),
        extras={"keyframe": np.concatenate([keyframe, np.zeros(len(tail) - 1, dtype=bool)])},
    )


def follow(requests: list[TrackRequest], tracker: Tracker | None, config: TrackingConfig,
           labeller: Labeller) -> list[Track]:  # fmt: skip
    """One Track per request by ``labeller``; ``tracker`` is the offline labeller's motion prior
    (None: model-free) and the online labeller itself."""
    if not requests:
        return []
    if labeller == "online":
        if tracker is None:
            raise InputError(None, "the online labeller needs a tracker model")
        return track(requests, tracker, config, progress=False)
    return label_offline(requests, tracker if labeller == "offline" else None)


def continue_to_end(sequence: Sequence, filled: list[Track], tracker: Tracker | None, config: TrackingConfig,
                    labeller: Labeller) -> list[Track]:  # fmt: skip
    """Each track followed on from its last box to the sequence's last frame, all in one batched call."""
    last = len(sequence) - 1
    open_ended = [i for i, t in enumerate(filled) if t.frames[-1] < last]
    requests = [
        TrackRequest(sequence, t.track_id, t.category, int(t.frames[-1]), t.boxes[-1], last)
        for t in (filled[i] for i in open_ended)
    ]
    tails = follow(requests, tracker, config, labeller)
    joined = list(filled)
    for i, tail in zip(open_ended, tails, strict=True):
        joined[i] = joined_tail(filled[i], tail)
    return joined


def label_sequence(
    sequence: Sequence,
    init: list[Track],
    tracker: Tracker | None,
    config: TrackingConfig,
    keyframes: int | None = None,
    to_end: bool = False,
    labeller: Labeller = "offline",
) -> list[Track]:
    """Auto-label the objects of ``init`` on ``sequence``; one "auto" Track per non-empty init track.

    tracker: the network (or a baseline); None for the model-free labellers ("registration",
    keyframes filled by registration).
    """
    init = [t for t in init if len(t)]
    if keyframes is None:  # a one-box init track is followed to the end (request_from_first_box)
        requests = [request_from_first_box(sequence, t, to_end) for t in init]
        return follow(requests, tracker, config, labeller)
    keyed = [replace(keyframe_track(t, keyframes), run_id=None, model_id=None) for t in init]
    filled = [fill_by_registration(sequence, keys) for keys in keyed]
    return continue_to_end(sequence, filled, tracker, config, labeller) if to_end else filled
