"""A torch Dataset of training pairs and the collator that turns them into a batch.

``PairDataset[i]`` loads the two sweeps of pair spec i, augments them (numpy) and keeps only
the points that can fall in the search region, so workers send small arrays, not sweeps.
``collate_pairs`` then runs the batched ``build_model_inputs`` and ``build_training_targets``.

Worker friendly: the dataset holds specs and LabelledSequences whose frame sources load a
sweep on access (they must not keep files open); nothing is opened in ``__init__``. Each
sample's randomness comes from ``(seed, epoch, index)`` only, so a run is reproducible
whatever the number of workers; call ``set_epoch`` before each epoch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from autolabel.data.types import LabelledSequence
from autolabel.geometry import in_square
from autolabel.model.inputs import ModelInputs, TrainingTargets
from autolabel.search_region import SearchRegionConfig, build_model_inputs
from autolabel.train.augment import AugmentConfig, AugmentedPair, augment_pair
from autolabel.train.pairs import PairSpec
from autolabel.train.targets import DYNAMIC_THRESHOLD_M, build_training_targets


@dataclass(frozen=True)
class RawPair:
    """One augmented pair before batching, in the frame its boxes are given in (LiDAR frame, metres).

    prev_points / cur_points: (N, 3) / (M, 3) float32, cropped to a superset of the search region.
    ref_box, gt_prev, gt_cur: (7,) float64. seed: drives the point sampling in the collator.
    """

    prev_points: np.ndarray
    cur_points: np.ndarray
    ref_box: np.ndarray
    gt_prev: np.ndarray
    gt_cur: np.ndarray
    weight: float
    seed: int
    pair_id: str


class PairDataset(torch.utils.data.Dataset):
    """Training pairs from ``specs`` over ``sequences``; augment=None gives un-augmented pairs."""

    def __init__(
        self,
        sequences: Sequence[LabelledSequence],
        specs: Sequence[PairSpec],
        augment: AugmentConfig | None = None,
        search: SearchRegionConfig | None = None,
        seed: int = 0,
        min_ref_points: int = 1,
    ) -> None:
        self.sequences = list(sequences)
        self.specs = list(specs)
        self.augment = augment
        self.search = search or SearchRegionConfig()
        self.seed = seed
        # The fewest points a box needs to become the reference after a temporal flip
        # (the same rule that built the specs, see autolabel.train.pairs).
        self.min_ref_points = min_ref_points
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Reseed the augmentation for ``epoch`` (workers pick it up when they are re-created)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.specs)

    def pre_crop_margin(self, gt_prev: np.ndarray, gt_cur: np.ndarray) -> float:
        """Metres around ``gt_prev`` (``crop_to_reach``) that hold every point the augmented pair of
        these (7,) boxes can keep: the search margin, the box's motion and AUGMENT_SLACK_M (the most
        augmentation moves a box), plus the ego-motion shift of sweep t when that is on."""
        margin = self.search.margin + float(np.linalg.norm(gt_cur[:2] - gt_prev[:2])) + AUGMENT_SLACK_M
        if self.augment is not None and self.augment.ego_probability > 0:
            margin += float(np.hypot(self.augment.ego_shift_m, self.augment.ego_lateral_shift_m))
        return margin

    def __getitem__(self, index: int) -> RawPair:
        spec = self.specs[index]
        labelled = self.sequences[spec.sequence_index]
        track = labelled.tracks[spec.track_index]
        gt_prev, gt_cur = track.box_at(spec.prev_frame), track.box_at(spec.cur_frame)
        if gt_prev is None or gt_cur is None:
            raise KeyError(f"{spec.pair_id}: the track has no box in one of the frames")
        # Cropping both sweeps around the two ground-truth boxes first lets the augmentation work on
        # a few thousand points instead of a whole sweep.
        pre_margin = self.pre_crop_margin(gt_prev, gt_cur)
        prev_points = crop_to_reach(labelled.sequence.frames[spec.prev_frame].points, gt_prev, pre_margin)
        cur_points = crop_to_reach(labelled.sequence.frames[spec.cur_frame].points, gt_prev, pre_margin)
        rng = np.random.default_rng([self.seed, self.epoch, index])
        if self.augment is None:
            pair = AugmentedPair(prev_points, cur_points, gt_prev.copy(), gt_cur.copy(), gt_prev.copy())
        else:
            flippable = spec.cur_box_points is None or spec.cur_box_points >= self.min_ref_points
            pair = augment_pair(prev_points, cur_points, gt_prev, gt_cur, rng, self.augment, flippable)
        return raw_pair(pair, spec, rng, self.search.margin)


def raw_pair(pair: AugmentedPair, spec: PairSpec, rng: np.random.Generator, margin: float) -> RawPair:
    """An augmented pair cropped to its reference box's search reach, with the collator's seed drawn."""
    return RawPair(
        prev_points=crop_to_reach(pair.prev_points, pair.ref_box, margin),
        cur_points=crop_to_reach(pair.cur_points, pair.ref_box, margin),
        ref_box=np.array(pair.ref_box, dtype=np.float64),
        gt_prev=np.array(pair.gt_prev, dtype=np.float64),
        gt_cur=np.array(pair.gt_cur, dtype=np.float64),
        weight=spec.weight,
        seed=int(rng.integers(0, 2**31 - 1)),
        pair_id=spec.pair_id,
    )


AUGMENT_SLACK_M = 1.0
"""How far augmentation may move a box or its points (0.3 m shifts, 10 degree turns), with room to spare."""


def crop_to_reach(points: np.ndarray, box: np.ndarray, margin: float) -> np.ndarray:
    """(N, C) -> (K, 3) float32 xyz within the square that bounds the enlarged box's circumcircle.

    A superset of the search region, so build_model_inputs gives the same result on the crop.
    """
    reach = float(np.hypot(box[3] / 2 + margin, box[4] / 2 + margin)) + 1e-2
    return np.ascontiguousarray(points[in_square(points, box[:2], reach), :3], dtype=np.float32)


def collate_pairs(
    samples: Sequence[RawPair],
    search: SearchRegionConfig | None = None,
    dynamic_threshold: float = DYNAMIC_THRESHOLD_M,
) -> tuple[ModelInputs, TrainingTargets]:
    """RawPairs -> (ModelInputs, TrainingTargets) batched; sampling seeded by the samples' seeds."""
    seed = int(np.random.SeedSequence([sample.seed for sample in samples]).generate_state(1)[0])
    generator = torch.Generator().manual_seed(seed)
    ref_boxes = torch.from_numpy(np.stack([sample.ref_box for sample in samples]))
    inputs = build_model_inputs(
        [torch.from_numpy(sample.prev_points) for sample in samples],
        [torch.from_numpy(sample.cur_points) for sample in samples],
        ref_boxes,
        search,
        generator,
    )
    targets = build_training_targets(
        inputs,
        torch.from_numpy(np.stack([sample.gt_prev for sample in samples])),
        torch.from_numpy(np.stack([sample.gt_cur for sample in samples])),
        ref_boxes,
        torch.tensor([sample.weight for sample in samples], dtype=torch.float32),
        dynamic_threshold=dynamic_threshold,
    )
    return inputs, targets


@dataclass(frozen=True)
class PairCollator:
    """A picklable ``collate_fn`` for torch DataLoader workers."""

    search: SearchRegionConfig = SearchRegionConfig()
    dynamic_threshold: float = DYNAMIC_THRESHOLD_M

    def __call__(self, samples: Sequence[RawPair]) -> tuple[ModelInputs, TrainingTargets]:
        return collate_pairs(samples, self.search, self.dynamic_threshold)
