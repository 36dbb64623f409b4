"""Labelled and noisily pseudo-labelled synthetic scenes for the SEMIM pipeline tests."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from autolabel.data.types import LabelledSequence
from tests.autolabel.train.scenes import synthetic_sequence

SHIFT_M = 0.3  # pseudo boxes sit this far ahead of the real objects, along their heading


def pseudo_labelled(labelled: LabelledSequence, shift: float = SHIFT_M) -> LabelledSequence:
    """The sequence with every box moved ``shift`` metres along its heading: misaligned pseudo labels."""
    tracks = []
    for track in labelled.tracks:
        boxes = track.boxes.copy()
        boxes[:, 0] += shift * np.cos(boxes[:, 6])
        boxes[:, 1] += shift * np.sin(boxes[:, 6])
        tracks.append(replace(track, boxes=boxes, scores=np.full(len(track), 0.5), source="pseudo"))
    return LabelledSequence(labelled.sequence, tuple(tracks))


def labelled_and_pseudo(n_frames: int = 6) -> tuple[LabelledSequence, LabelledSequence]:
    """A labelled scene ("lab") and another scene ("unl") with shifted pseudo labels (3 tracks each)."""
    return (
        synthetic_sequence(n_frames, name="lab", seed=0),
        pseudo_labelled(synthetic_sequence(n_frames, name="unl", seed=1)),
    )
