"""Review corrections in SEMIM's mixed stage: what a person checked is truth, the rest stays a pseudo label.

A correction (the review page's save) holds a whole track, but a person usually touches a few of
its boxes. The boxes they moved, drew or accepted carry no score (certain, like ground truth); the
others keep the confidence their labeller gave them. So, per corrected object:

- every box reviewed: the track is labelled data (loss weight 1, as ground truth);
- some boxes reviewed: the track takes the place of the object's pseudo track, its reviewed boxes
  at confidence 1 and the others at their own, so that confidence weighting
  (``SemimConfig.pseudo_weighting``) trusts exactly what a person checked;
- no box left (the person deleted a false track): nothing trains on the object.

Either way the object's pseudo track of this round leaves the pseudo set, so no object is trained
on twice, once as a correction and once as the round's own guess. Objects match by track id, which
comes from the object's first box and so survives from one round's runs to the next.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from autolabel.data.types import LabelledSequence, Track


def reviewed_boxes(track: Track) -> np.ndarray:
    """(T,) bool: the boxes of a corrected track that a person reviewed (those without a score)."""
    if track.scores is None:
        return np.ones(len(track), dtype=bool)
    return np.isnan(track.scores)


@dataclass(frozen=True)
class CorrectedTrainingSets:
    """The mixed stage's extra labelled sequences and its pseudo sequences once corrections are applied.

    labelled: per corrected sequence, its fully reviewed tracks (sequences without one left out).
    pseudo: the pseudo sequences, corrected objects replaced or removed.
    corrected_tracks / reviewed_boxes: how many corrections, and how many of their boxes a person checked.
    """

    labelled: list[LabelledSequence]
    pseudo: list[LabelledSequence]
    corrected_tracks: int
    reviewed_boxes: int


def apply_corrections(
    pseudo: Sequence[LabelledSequence], corrections: Sequence[LabelledSequence]
) -> CorrectedTrainingSets:
    """Split ``corrections`` (per sequence, the latest correction of each object) into labelled data
    and pseudo tracks with reviewed boxes at confidence 1, and drop the objects' own pseudo tracks.

    Sequences match by name; a corrected sequence without a pseudo set gets one of its own.
    """
    by_name = {c.sequence.name: c for c in corrections}
    labelled: list[LabelledSequence] = []
    merged: list[LabelledSequence] = []
    for sequence in pseudo:
        correction = by_name.pop(sequence.sequence.name, None)
        if correction is None:
            merged.append(sequence)
            continue
        full, partial = _split(correction.tracks)
        if full:
            labelled.append(LabelledSequence(correction.sequence, tuple(full)))
        corrected_ids = {t.track_id for t in correction.tracks}
        kept = tuple(t for t in sequence.tracks if t.track_id not in corrected_ids)
        merged.append(LabelledSequence(sequence.sequence, kept + tuple(partial)))
    for correction in by_name.values():  # corrected sequences the pseudo run did not label
        full, partial = _split(correction.tracks)
        if full:
            labelled.append(LabelledSequence(correction.sequence, tuple(full)))
        if partial:
            merged.append(LabelledSequence(correction.sequence, tuple(partial)))
    tracks = [t for c in corrections for t in c.tracks]
    return CorrectedTrainingSets(
        labelled, merged, len(tracks), int(sum(reviewed_boxes(t).sum() for t in tracks))
    )


def _split(tracks: Sequence[Track]) -> tuple[list[Track], list[Track]]:
    """(fully reviewed tracks, partly reviewed ones with their reviewed boxes scored 1); empty tracks dropped."""
    full, partial = [], []
    for track in tracks:
        if not len(track):
            continue
        reviewed = reviewed_boxes(track)
        if reviewed.all():
            full.append(replace(track, scores=None))
        else:
            partial.append(replace(track, scores=np.where(reviewed, 1.0, track.scores)))
    return full, partial
