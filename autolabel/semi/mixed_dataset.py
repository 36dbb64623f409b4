"""SEMIM's mixed training set: labelled pairs and pseudo-labelled pairs in one torch Dataset.

Index i < len(labelled specs) is a labelled pair (loss weight 1), the rest are pseudo-labelled
pairs (weight lambda, ``PairSpec.weight``). Each sample is a ``MixedSample``: the same
``RawPair`` as ``autolabel.train.dataset.PairDataset`` gives (the supervised pipeline's
augmentation included), so ``PairCollator`` batches it, plus what SEMIM needs to know:

- a pseudo-labelled pair is, with probability p, replaced by delete-cut-paste (Alg. 1): its
  target's points become those of a labelled object of the same category, sampled with the
  same frame interval, pasted at the pseudo boxes (resized to the object). With the GT-based
  variant, labelled pairs get the same treatment with their ground truth and another track;
- pairs that delete-cut-paste left alone (unlabelled ones; labelled ones too with
  ``labelled_cycle``) enter the cycle-consistent loss; an augmented pair's points and boxes
  agree exactly, so the paper treats it like labelled data and leaves it out of the cycle.

Randomness per sample comes from ``(seed, epoch, index)``, so a run repeats whatever the
worker count, and a labelled pair that is not augmented (nor a cycle sample) is bit-identical
to what PairDataset gives for it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from autolabel.data.types import LabelledSequence
from autolabel.geometry import count_in_box
from autolabel.model.inputs import ModelInputs, TrainingTargets
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.delete_cut_paste import BoxedPair, MotionAugmentConfig, delete_cut_paste_pair
from autolabel.semi.motion_augment import SourcePairSampler
from autolabel.train.augment import AugmentConfig, AugmentedPair, augment_pair
from autolabel.train.dataset import PairCollator, PairDataset, RawPair, crop_to_reach, raw_pair
from autolabel.train.pairs import PairConfig, PairSpec, build_pair_specs
from autolabel.train.targets import DYNAMIC_THRESHOLD_M

PSEUDO_PREFIX = "pseudo:"
"""Prefix of a pseudo-labelled pair's sequence name in pair ids, so the two sets never collide."""
_DCP_STREAM = 7  # separates a sample's delete-cut-paste draws from its augmentation draws
_CYCLE_SALT = 0x5E31  # separates the cycle loss's point sampling from the batch's


def pseudo_pair_specs(
    pseudo: Sequence[LabelledSequence], config: PairConfig, weight: float, by_confidence: bool = False
) -> list[PairSpec]:
    """The pair specs of pseudo-labelled sequences, weight ``weight``, names prefixed PSEUDO_PREFIX.

    by_confidence: each pair's weight is ``weight`` times ``pair_confidence`` (SemimConfig
    pseudo_weighting "confidence"); a pair whose boxes were scored 0 weighs 0.
    """
    specs = build_pair_specs(pseudo, config, weight=weight)
    if by_confidence:
        specs = [replace(spec, weight=weight * pair_confidence(pseudo, spec)) for spec in specs]
    return [replace(spec, sequence_name=PSEUDO_PREFIX + spec.sequence_name) for spec in specs]


def pair_confidence(pseudo: Sequence[LabelledSequence], spec: PairSpec) -> float:
    """The lower score of the pair's two pseudo boxes, in [0, 1]; 1 for a track without scores.

    The lower one, because the target is the motion between the boxes and the previous box
    places the search region: either one wrong makes the pair wrong.
    """
    track = pseudo[spec.sequence_index].tracks[spec.track_index]
    if track.scores is None:
        return 1.0
    rows = np.searchsorted(track.frames, [spec.prev_frame, spec.cur_frame])
    return float(np.clip(track.scores[rows].min(), 0.0, 1.0))


@dataclass(frozen=True)
class MixedSample:
    """One training pair and its role in the SEMIM loss.

    unlabelled: a pseudo-labelled pair. augmented: delete-cut-paste replaced its target.
    cycle: the pair enters the cycle-consistent loss (its points are cropped wider for it).
    """

    pair: RawPair
    unlabelled: bool
    augmented: bool
    cycle: bool


def _stream_seed(seed: int, stream: int) -> int:
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0])


class MixedPairDataset(torch.utils.data.Dataset):
    """Labelled pairs, then pseudo-labelled pairs; ``__getitem__`` -> MixedSample.

    labelled_specs / pseudo_specs index into ``labelled`` / ``pseudo`` (build_pair_specs and
    pseudo_pair_specs). augment: the supervised augmentation (None: none). The source objects
    of delete-cut-paste come from ``labelled``. cycle_reach: metres by which the points of a
    cycle sample reach beyond the search region (see SemimConfig.cycle_reach_m).
    """

    def __init__(
        self,
        labelled: Sequence[LabelledSequence],
        pseudo: Sequence[LabelledSequence],
        labelled_specs: Sequence[PairSpec],
        pseudo_specs: Sequence[PairSpec],
        augment: AugmentConfig | None = None,
        search: SearchRegionConfig | None = None,
        motion: MotionAugmentConfig | None = None,
        *,
        gt_motion_augment: bool = False,
        labelled_cycle: bool = False,
        cycle_reach: float = 2.0,
        seed: int = 0,
        min_ref_points: int = 1,
    ) -> None:
        self.search = search or SearchRegionConfig()
        self.motion = motion or MotionAugmentConfig()
        self.gt_motion_augment = gt_motion_augment
        self.labelled_cycle = labelled_cycle
        # The collator cuts the same search region out of a wider crop (sampled from other
        # indices, equally at random); the crop only gives the cycle's backward region its points.
        wide = replace(self.search, margin=self.search.margin + cycle_reach)
        self._labelled = PairDataset(
            labelled, labelled_specs, augment, wide if labelled_cycle else self.search, seed, min_ref_points
        )
        self._pseudo = PairDataset(pseudo, pseudo_specs, augment, wide, _stream_seed(seed, 1), min_ref_points)
        self.sources = SourcePairSampler(labelled)

    @property
    def labelled_pairs(self) -> PairDataset:
        """The labelled pairs (indices 0 .. n_labelled - 1), as the supervised pipeline gives them."""
        return self._labelled

    @property
    def pseudo_pairs(self) -> PairDataset:
        """The pseudo-labelled pairs before delete-cut-paste (indices n_labelled onwards)."""
        return self._pseudo

    @property
    def specs(self) -> list[PairSpec]:
        """Every pair spec, in index order (labelled first)."""
        return self._labelled.specs + self._pseudo.specs

    @property
    def n_labelled(self) -> int:
        return len(self._labelled)

    def set_epoch(self, epoch: int) -> None:
        """Reseed every draw for ``epoch``."""
        self._labelled.set_epoch(epoch)
        self._pseudo.set_epoch(epoch)

    def __len__(self) -> int:
        return len(self._labelled) + len(self._pseudo)

    def __getitem__(self, index: int) -> MixedSample:
        unlabelled = index >= len(self._labelled)
        part = self._pseudo if unlabelled else self._labelled
        local = index - len(self._labelled) if unlabelled else index
        if unlabelled or self.gt_motion_augment:
            pasted = self._delete_cut_paste(part, local, unlabelled)
            if pasted is not None:
                return MixedSample(pasted, unlabelled, augmented=True, cycle=False)
        return MixedSample(part[local], unlabelled, augmented=False, cycle=unlabelled or self.labelled_cycle)

    def _delete_cut_paste(self, part: PairDataset, local: int, unlabelled: bool) -> RawPair | None:
        """Alg. 1 on pair ``local`` of ``part`` with probability p; None when it is left alone.

        Also None when no labelled track of the category has a pair of this interval, or when
        the pasted object has fewer than ``min_ref_points`` points in the reference frame (the
        rule that keeps unobservable pairs out of training, see autolabel.train.pairs).
        """
        spec = part.specs[local]
        labelled = part.sequences[spec.sequence_index]
        track = labelled.tracks[spec.track_index]
        rng = np.random.default_rng([part.seed, part.epoch, local, _DCP_STREAM])
        # The draws of motion_augment (coin, track, frame), made before any sweep is read, so a
        # pair the coin leaves alone costs no sweep read here.
        if rng.random() >= self.motion.probability:
            return None
        exclude = None if unlabelled else (spec.sequence_index, spec.track_index)
        interval = spec.cur_frame - spec.prev_frame
        box_1, box_2 = track.box_at(spec.prev_frame), track.box_at(spec.cur_frame)
        if box_1 is None or box_2 is None:
            return None
        source = self.sources.sample(interval, rng, category=track.category, exclude=exclude, like=box_1,
                                     candidates=self.motion.source_candidates)  # fmt: skip
        if source is None:
            return None
        frames = labelled.sequence.frames
        whole = self.sources.load(source)
        # Delete-cut-paste on the few thousand points the pair can keep rather than on whole sweeps:
        # the source's objects, and the destination around its box grown to the pasted size as far
        # as PairDataset crops (the same pair, several times faster).
        src = BoxedPair(crop_to_reach(whole.points_1, whole.box_1, 0.0),
                        crop_to_reach(whole.points_2, whole.box_2, 0.0), whole.box_1, whole.box_2)  # fmt: skip
        reach = np.array(box_1, dtype=np.float64)
        reach[3:5] = np.maximum.reduce([box_1[3:5], box_2[3:5], src.box_1[3:5], src.box_2[3:5]])
        margin = part.pre_crop_margin(box_1, box_2)
        dest = BoxedPair(crop_to_reach(frames[spec.prev_frame].points, reach, margin),
                         crop_to_reach(frames[spec.cur_frame].points, reach, margin), box_1, box_2)  # fmt: skip
        pasted = delete_cut_paste_pair(dest, src, self.motion.gamma, self.motion.anchor)
        if count_in_box(pasted.points_1, pasted.box_1) < part.min_ref_points:
            return None
        flippable = count_in_box(pasted.points_2, pasted.box_2) >= part.min_ref_points
        # From here on as PairDataset.__getitem__, with the same generator it would use.
        rng = np.random.default_rng([part.seed, part.epoch, local])
        if part.augment is None:
            b1, b2 = pasted.box_1, pasted.box_2
            pair = AugmentedPair(pasted.points_1, pasted.points_2, b1.copy(), b2.copy(), b1.copy())
        else:
            pair = augment_pair(
                pasted.points_1, pasted.points_2, pasted.box_1, pasted.box_2, rng, part.augment, flippable
            )
        return raw_pair(pair, spec, rng, self.search.margin)


@dataclass
class MixedBatch:
    """A batch of B MixedSamples.

    inputs / targets: as PairCollator builds them (targets.weight: 1 or lambda per sample).
    unlabelled / augmented / cycle: (B,) bool, the samples' MixedSample flags.
    cycle_start_points / cycle_other_points: C = cycle.sum() sweeps (N, 3) float32 of frames
        t-1 and t of the cycle samples (LiDAR frame, cropped wide); cycle_start_boxes: (C, 7)
        float64 their reference boxes, where the forward-backward cycle starts.
    cycle_seed: seeds the cycle's point sampling.
    """

    inputs: ModelInputs
    targets: TrainingTargets
    unlabelled: torch.Tensor
    augmented: torch.Tensor
    cycle: torch.Tensor
    cycle_start_points: list[torch.Tensor]
    cycle_other_points: list[torch.Tensor]
    cycle_start_boxes: torch.Tensor
    cycle_seed: int

    def to(self, device: torch.device | str) -> MixedBatch:
        moved = {f.name: getattr(self, f.name) for f in fields(self)}
        moved["inputs"], moved["targets"] = self.inputs.to(device), self.targets.to(device)
        for name in ("unlabelled", "augmented", "cycle", "cycle_start_boxes"):
            moved[name] = moved[name].to(device)
        for name in ("cycle_start_points", "cycle_other_points"):
            moved[name] = [points.to(device) for points in moved[name]]
        return MixedBatch(**moved)


@dataclass(frozen=True)
class MixedCollator:
    """A picklable ``collate_fn``: MixedSamples -> MixedBatch (PairCollator for the pairs)."""

    search: SearchRegionConfig = SearchRegionConfig()
    dynamic_threshold: float = DYNAMIC_THRESHOLD_M

    def __call__(self, samples: Sequence[MixedSample]) -> MixedBatch:
        inputs, targets = PairCollator(self.search, self.dynamic_threshold)([s.pair for s in samples])
        cycle = [s.pair for s in samples if s.cycle]
        start_boxes = np.stack([pair.ref_box for pair in cycle]) if cycle else np.zeros((0, 7))
        seeds = [s.pair.seed for s in samples] + [_CYCLE_SALT]
        return MixedBatch(
            inputs=inputs,
            targets=targets,
            unlabelled=torch.tensor([s.unlabelled for s in samples], dtype=torch.bool),
            augmented=torch.tensor([s.augmented for s in samples], dtype=torch.bool),
            cycle=torch.tensor([s.cycle for s in samples], dtype=torch.bool),
            cycle_start_points=[torch.from_numpy(pair.prev_points) for pair in cycle],
            cycle_other_points=[torch.from_numpy(pair.cur_points) for pair in cycle],
            cycle_start_boxes=torch.from_numpy(start_boxes.astype(np.float64)),
            cycle_seed=int(np.random.SeedSequence(seeds).generate_state(1)[0]),
        )
