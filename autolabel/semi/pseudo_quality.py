"""How good pseudo labels are against the hidden ground truth of a (simulated) unlabelled set.

Every estimated pseudo box (each track's given first box left out) is matched to the ground-truth
box of its track (same sequence name and track id) on its frame and scored by 3D IoU. The summary
(``pseudo_label_quality``) says what SEMIM's mixed stage would train on: the mean IoU and the
share of boxes above IoU 0.5; Spearman's rank correlation of the labeller's confidence with IoU
(does the confidence know which boxes are good: the premise of weighting L_forward by it); the
confidence-weighted mean IoU (what ``pseudo_weighting="confidence"`` trains on, in effect); and,
for a confidence floor, the share of boxes the confident prefixes keep and their IoU.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autolabel.data.types import LabelledSequence
from autolabel.errors import InputError
from autolabel.metrics import evaluate_predicted_track
from autolabel.semi.pseudo_label import confident_prefixes

IOU_GOOD = 0.5
"""A pseudo box with a 3D IoU above this counts as a good label."""


@dataclass(frozen=True)
class ScoredBoxes:
    """Per estimated pseudo box (N,): its confidence, its 3D IoU with the truth, and whether the
    confident prefix of its track keeps it (all True without a floor)."""

    scores: np.ndarray
    ious: np.ndarray
    kept: np.ndarray


def score_pseudo_boxes(
    truth: Sequence[LabelledSequence], pseudo: Sequence[LabelledSequence], min_confidence: float | None = None
) -> ScoredBoxes:
    """Every pseudo box past its track's first, on a frame the truth labels, scored against the truth.

    truth / pseudo: the same sequences (by name), with the ground truth / the pseudo labels;
    a pseudo track needs a ground-truth track of its id. A box without a score counts as 1.
    min_confidence: the floor of ``confident_prefixes`` that sets ``kept``.
    """
    truths = {(s.sequence.name, t.track_id): t for s in truth for t in s.tracks}
    cut = confident_prefixes(pseudo, min_confidence) if min_confidence is not None else pseudo
    scores, ious, kept = [], [], []
    for labelled, prefixes in zip(pseudo, cut, strict=True):
        for track, prefix in zip(labelled.tracks, prefixes.tracks, strict=True):
            gt = truths.get((labelled.sequence.name, track.track_id))
            if gt is None:
                raise InputError(None, f"{labelled.sequence.name}: no ground truth for pseudo track {track.track_id}")
            if len(track) < 2:
                continue
            evaluation = evaluate_predicted_track(gt, track)
            estimated = np.isin(evaluation.frames, track.frames[1:])
            frames = evaluation.frames[estimated]
            rows = np.searchsorted(track.frames, frames)
            scores.append(np.ones(len(frames)) if track.scores is None else track.scores[rows])
            ious.append(evaluation.ious[estimated])
            kept.append(np.isin(frames, prefix.frames))
    if not scores:
        return ScoredBoxes(np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))
    return ScoredBoxes(np.concatenate(scores), np.concatenate(ious), np.concatenate(kept))


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rho of two (N,) arrays (ties get their mean rank); NaN below 3 values or for a constant."""
    if len(a) < 3:
        return float("nan")
    ranks = [_mean_ranks(np.asarray(v, dtype=np.float64)) for v in (a, b)]
    if min(np.std(r) for r in ranks) == 0:
        return float("nan")
    return float(np.corrcoef(*ranks)[0, 1])


def _mean_ranks(values: np.ndarray) -> np.ndarray:
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values))
    ranks[order] = np.arange(len(values))
    unique, inverse = np.unique(values, return_inverse=True)
    sums = np.bincount(inverse, weights=ranks, minlength=len(unique))
    return (sums / np.bincount(inverse, minlength=len(unique)))[inverse]


def pseudo_label_quality(boxes: ScoredBoxes) -> dict[str, float]:
    """The summary of ``score_pseudo_boxes``: boxes, mean_iou, share_good (IoU > IOU_GOOD),
    mean_score, spearman (confidence vs IoU), weighted_iou (confidence-weighted mean IoU), and of
    the kept boxes: kept_share, kept_mean_iou, kept_share_good. NaN where there is nothing to average."""
    n, kept = len(boxes.ious), boxes.kept
    total = float(boxes.scores.sum())
    return {
        "boxes": float(n),
        "mean_iou": _mean(boxes.ious),
        "share_good": _mean(boxes.ious > IOU_GOOD),
        "mean_score": _mean(boxes.scores),
        "spearman": rank_correlation(boxes.scores, boxes.ious),
        "weighted_iou": float((boxes.scores * boxes.ious).sum() / total) if total > 0 else float("nan"),
        "kept_share": _mean(kept),
        "kept_mean_iou": _mean(boxes.ious[kept]),
        "kept_share_good": _mean(boxes.ious[kept] > IOU_GOOD),
    }


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values)) if len(values) else float("nan")
