"""Auto-labelling and evaluation compute tasks: thin Prefect wrappers around the library.

The labelling itself (the three labellers, keyframes, ``to_end``) is
autolabel.refine.sequence_labeller; scoring is autolabel.metrics. Boxes: (x, y, z, w, l, h, yaw),
LiDAR frame, metres.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
from prefect import task
from prefect.cache_policies import NO_CACHE

from autolabel.baselines import IcpTracker, ZeroMotionTracker
from autolabel.data.types import LabelledSequence, Track
from autolabel.errors import InputError
from autolabel.metrics import aggregate, evaluate_sequence, report_to_dict
from autolabel.refine.sequence_labeller import Labeller, label_sequence
from autolabel.tracking import Tracker, TrackingConfig
from autolabel.train.checkpoint import load_tracker
from flows.tasks_store import read_init_tracks
from storage.frames import read_sequence
from storage.layout import Store

ModelFree = Literal["zero-motion", "icp", "registration"]
"""Labellers without a network: the two baseline trackers (followed frame to frame, as the
network is) and the offline labeller on registration alone."""


def model_free_labeller(name: ModelFree) -> tuple[Tracker | None, Labeller]:
    """The tracker and labeller that ``name`` stands for (label_sequence's arguments)."""
    if name == "zero-motion":
        return ZeroMotionTracker(), "online"
    if name == "icp":
        return IcpTracker(), "online"
    if name == "registration":
        return None, "registration"
    raise InputError(None, f"unknown model-free labeller {name!r}; expected zero-motion, icp or registration")


@task(cache_policy=NO_CACHE)
def auto_label_sequence(
    store: Store,
    dataset: str,
    sequence: str,
    checkpoint: Path | None,
    init_run_id: str | None = None,
    keyframes: int | None = None,
    to_end: bool = False,
    ensemble: bool = True,
    device: str = "cpu",
    threads: int = 1,
    labeller: Labeller = "offline",
    model_free: ModelFree | None = None,
) -> list[Track]:
    """Label one stored sequence from its init tracks (run ``init_run_id``'s, else ground truth).

    checkpoint: the tracker's weights; None with the model-free "registration" labeller.
    model_free: label without a network instead (checkpoint and labeller are then not read).
    """
    # A fixed, small torch pool: tasks run side by side, and oversubscribed cores slow torch 10x.
    torch.set_num_threads(threads)
    init = read_init_tracks.fn(store, dataset, sequence, init_run_id)
    if model_free is not None:
        tracker, labeller = model_free_labeller(model_free)
    else:
        tracker = None if checkpoint is None or labeller == "registration" else load_tracker(checkpoint, device)
    config = TrackingConfig(ensemble_frames=3 if ensemble else 2)
    sweeps = read_sequence(store, dataset, sequence)
    return label_sequence(sweeps, init, tracker, config, keyframes, to_end, labeller)


@task(cache_policy=NO_CACHE)
def score_predictions(truth: list[LabelledSequence], predicted: dict[str, list[Track]], categories: list[str]) -> dict:
    """OPE Success / Precision of ``predicted`` (sequence name -> tracks) against ``truth``.

    A ground-truth track without a prediction of the same track id counts as failed on every
    frame. Returns autolabel.metrics.report_to_dict's summary.
    """
    evaluations = [
        evaluation
        for labelled in truth
        for evaluation in evaluate_sequence(
            labelled.sequence.name, labelled.tracks, predicted.get(labelled.sequence.name, []), categories
        )
    ]
    if not evaluations:
        raise InputError(None, f"no ground-truth track of {', '.join(categories)} to score")
    return report_to_dict(aggregate(evaluations))
