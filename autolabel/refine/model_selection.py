"""Label-free model selection: which of two models' labels of the same target data to keep.

After adaptation (SEMIM offline mode) nobody has labels of the target logs, so the product
cannot measure whether the adapted model labels them better than the model it started from.
Both label the target with the offline labeller, and each labelling is scored from the target
data alone (every box but the given first box of each track, all tracks pooled):

- agreement: the offline labeller's forward/backward agreement, exp(-d / 0.3 m), d the distance
  between the two passes' centres (``extras["agreement"]``; 0.5 where only the forward pass went);
- fit: the share of the accumulated template the registration matched, times a point-count
  factor (``extras["fit"]``);
- occupancy: of the sweep's points in the box grown by ``margin_m`` (ground cut), the share
  inside the box itself: 0 when the box sits on empty road, below 1 when it slid half off the
  object. It does not use the template, so it catches a template that drifted with its box.

score = the mean over boxes of agreement x occupancy x fit^fit_exponent. A product, because a
box is only right when the two passes agree *and* it holds an object; the fit enters softly
(exponent 1/2 by default) because the best prior of each step is chosen by fit, so every
model's boxes reach a high fit whether or not they are on the right object. The mean box
confidence (fit x agreement, what the review queue sorts by) is reported beside it.

The adapted model's labels are kept only when their score beats the starting model's by more
than ``margin`` (a tie or a smaller gain keeps the starting model: adaptation must not make the
labels worse, and a gain below the score's noise is not evidence that it made them better).
Boxes: (7,) ``(x, y, z, w, l, h, yaw)`` in the LiDAR frame, metres, radians.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from autolabel.data.types import Sequence, Track
from autolabel.errors import ConfigError, InputError
from autolabel.refine.batched_icp import crop_around_boxes

Choice = Literal["starting", "adapted"]


@dataclass(frozen=True)
class SelectionConfig:
    """How labels are scored and compared.

    margin: score points (0-1 scale) the adapted labels must gain to be kept. 0.01: on three simulated
        20-frame 32-beam targets (seeds 1-3, the nearest 5-6 cars) the shipped model's labels scored
        0.011, 0.066 and 0.011 above those of a weight-perturbed copy (4.8, 0.0 and 0.2 Success
        better); a gain smaller than the least of those is not taken as evidence.
    margin_m: metres the box grows to gather the points around it (occupancy).
    ground_clearance: points lower than this above the box's bottom are the ground.
    capacity: points sampled per grown box (the occupancy is a share, so a sample suffices).
    fit_exponent: the weight of the registration fit in the score (0: left out).
    """

    margin: float = 0.01
    margin_m: float = 0.5
    ground_clearance: float = 0.2
    capacity: int = 256
    fit_exponent: float = 0.5

    def __post_init__(self) -> None:
        if self.margin < 0 or self.margin_m <= 0 or self.capacity < 1 or self.fit_exponent < 0:
            raise ConfigError(f"SelectionConfig needs margin >= 0, margin_m > 0, capacity >= 1, "
                              f"fit_exponent >= 0, got {self}")  # fmt: skip


@dataclass(frozen=True)
class LabelQuality:
    """The label-free scores of one labelling (means over its boxes but each track's first), 0-1."""

    score: float
    agreement: float
    fit: float
    occupancy: float
    confidence: float
    boxes: int

    def as_metrics(self, prefix: str) -> dict[str, float]:
        """``{prefix}_score``, ``{prefix}_agreement``, ... for a run record."""
        return {f"{prefix}_{name}": float(value) for name, value in vars(self).items()}


@dataclass(frozen=True)
class Selection:
    """Which labels to keep and why: both qualities, the choice and a one-line reason."""

    starting: LabelQuality
    adapted: LabelQuality
    choice: Choice
    margin: float

    @property
    def gain(self) -> float:
        return self.adapted.score - self.starting.score

    @property
    def reason(self) -> str:
        scores = f"label-free score {self.adapted.score:.3f} adapted vs {self.starting.score:.3f} starting"
        if self.choice == "adapted":
            return f"{scores}: the adapted model gains {self.gain:+.3f} (more than the margin {self.margin:.3f})"
        return f"{scores}: a gain of {self.gain:+.3f} is not above the margin {self.margin:.3f}"


def occupancy(sequence: Sequence, tracks: SequenceABC[Track], config: SelectionConfig) -> list[np.ndarray]:
    """Per track, (T_i,) share of the points around each box (grown by ``margin_m``) inside it; 0
    where the grown box holds no point. All tracks' boxes of a frame are cropped in one batch."""
    shares = [np.zeros(len(t)) for t in tracks]
    by_frame: dict[int, list[tuple[int, int]]] = {}
    for i, t in enumerate(tracks):
        for k, frame in enumerate(t.frames.tolist()):
            by_frame.setdefault(int(frame), []).append((i, k))
    for frame, rows in sorted(by_frame.items()):
        sweep = sequence.frames[frame]
        if sweep.missing or len(sweep.points) == 0:
            continue
        boxes = torch.from_numpy(np.stack([tracks[i].boxes[k] for i, k in rows]).astype(np.float64))
        points = torch.from_numpy(np.ascontiguousarray(sweep.points))
        local, valid = crop_around_boxes(points, boxes, config.margin_m, config.ground_clearance, config.capacity,
                                         seed=frame)  # fmt: skip
        half = (boxes[:, [4, 3, 5]] / 2).to(torch.float32)[:, None, :]  # l, w, h halves on the box's x, y, z
        inside = (local.abs() <= half).all(dim=2) & valid
        count = valid.sum(dim=1)
        share = torch.where(count > 0, inside.sum(dim=1) / count.clamp(min=1), torch.zeros(len(rows)))
        for (i, k), value in zip(rows, share.tolist(), strict=True):
            shares[i][k] = value
    return shares


def label_quality(sequence: Sequence, tracks: SequenceABC[Track], config: SelectionConfig) -> LabelQuality:
    """The label-free quality of offline-labeller ``tracks`` of ``sequence`` (their first box each is given)."""
    return pooled_quality([(sequence, tracks)], config)


def pooled_quality(labelled: SequenceABC[tuple[Sequence, SequenceABC[Track]]], config: SelectionConfig) -> LabelQuality:
    """The quality of the tracks of several sequences, every box but each track's first pooled."""
    parts: dict[str, list[np.ndarray]] = {"agreement": [], "fit": [], "occupancy": [], "confidence": []}
    for sequence, tracks in labelled:
        for track, share in zip(tracks, occupancy(sequence, tracks, config), strict=True):
            missing = [name for name in ("fit", "agreement") if name not in track.extras]
            if missing or track.scores is None:
                lacking = ", ".join(missing) or "scores"
                raise InputError(None, f"track {track.track_id} of {sequence.name} has no {lacking}: only the "
                                 "offline labeller's tracks can be scored")  # fmt: skip
            later = slice(1, None)  # the first box is given, not estimated
            parts["agreement"].append(np.asarray(track.extras["agreement"], np.float64)[later])
            parts["fit"].append(np.clip(np.asarray(track.extras["fit"], np.float64)[later], 0, 1))
            parts["occupancy"].append(share[later])
            parts["confidence"].append(np.asarray(track.scores, np.float64)[later])
    pooled = {name: np.concatenate(values) if values else np.zeros(0) for name, values in parts.items()}
    n = len(pooled["agreement"])
    if n == 0:
        return LabelQuality(0.0, 0.0, 0.0, 0.0, 0.0, 0)
    per_box = pooled["agreement"] * pooled["occupancy"] * pooled["fit"] ** config.fit_exponent
    means: Mapping[str, float] = {name: float(values.mean()) for name, values in pooled.items()}
    return LabelQuality(float(per_box.mean()), means["agreement"], means["fit"], means["occupancy"],
                        means["confidence"], n)  # fmt: skip


def select_model(starting: LabelQuality, adapted: LabelQuality, config: SelectionConfig) -> Selection:
    """Keep the adapted model's labels only when they score more than ``config.margin`` higher."""
    if starting.boxes != adapted.boxes:
        raise InputError(None, f"the two labellings hold {starting.boxes} and {adapted.boxes} boxes: "
                         "model selection compares labels of the same objects and frames")  # fmt: skip
    choice: Choice = "adapted" if adapted.score - starting.score > config.margin else "starting"
    return Selection(starting, adapted, choice, config.margin)


def selection_metrics(selection: Selection) -> dict[str, float]:
    """A run record's metrics of ``selection``: both qualities, the margin and the choice (1: adapted)."""
    return {
        **selection.starting.as_metrics("starting"),
        **selection.adapted.as_metrics("adapted"),
        "selection_margin": selection.margin,
        "selected_adapted": float(selection.choice == "adapted"),
    }


def selection_from_metrics(metrics: Mapping[str, float]) -> Selection | None:
    """The Selection a run recorded with ``selection_metrics``; None when it recorded none."""
    if "selected_adapted" not in metrics:
        return None

    def quality(prefix: str) -> LabelQuality:
        values = {name: metrics[f"{prefix}_{name}"] for name in LabelQuality.__dataclass_fields__}
        return LabelQuality(**{**values, "boxes": int(values["boxes"])})

    choice: Choice = "adapted" if metrics["selected_adapted"] == 1.0 else "starting"
    return Selection(quality("starting"), quality("adapted"), choice, metrics["selection_margin"])
