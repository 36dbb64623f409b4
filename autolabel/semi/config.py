"""Configuration of a SEMIM run (M²-Track Sec. 4); defaults are the paper's (Sec. 5.4 details)
but for the pseudo labels.

``SemimConfig()`` is the paper's recipe: pre-train 60 epochs on the labelled data, pseudo-label
the unlabelled data with the last model, then train a new model from scratch for another 60
epochs on both, with lambda = alpha = 0.1, delete-cut-paste with p = 0.5 and gamma = 1.25 and
gradient norms clipped at 1. The departures, both about pseudo labels: they come from the
offline labeller (the last model as its motion prior, forward and backward passes,
registration, smoothing) instead of the model's raw forward tracking, and each pseudo pair
weighs lambda times its confidence in L_forward. ``semim_preset("paper")`` is the paper's
recipe exactly (``pseudo_labeller="forward"``, ``pseudo_weighting="uniform"``).
``semim_preset("cpu")`` fits a 2-core CPU, ``semim_preset("tiny")``
runs in seconds (tests). Build one from a mapping with
``autolabel.config.config_from_dict(SemimConfig, values)``: unknown keys raise ConfigError.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from autolabel.config import config_from_dict, config_to_dict
from autolabel.data.types import CATEGORIES
from autolabel.errors import ConfigError
from autolabel.model.config import ModelConfig, model_preset
from autolabel.refine.offline_labeller import OfflineLabellerConfig
from autolabel.semi.delete_cut_paste import MotionAugmentConfig
from autolabel.tracking import TrackingConfig
from autolabel.train.config import TrainConfig, train_preset

SemimMode = Literal["semi", "uda", "offline"]
SEMIM_MODES: tuple[str, ...] = ("semi", "uda", "offline")
SemimPreset = Literal["paper", "cpu", "tiny"]
SEMIM_PRESETS: tuple[str, ...] = ("paper", "cpu", "tiny")
MixedInit = Literal["scratch", "parent"]
PseudoLabeller = Literal["offline", "registration", "forward"]
PSEUDO_LABELLERS: tuple[str, ...] = ("offline", "registration", "forward")
PseudoWeighting = Literal["uniform", "confidence"]
PSEUDO_WEIGHTINGS: tuple[str, ...] = ("uniform", "confidence")


@dataclass(frozen=True)
class SemimConfig:
    """One SEMIM run: its two training stages and the pseudo-labelling between them.

    mode: "semi" (labelled and unlabelled sequences of one domain), "uda" (labelled source
        domain, unlabelled target domain; the same pipeline, recorded as such), "offline"
        (the unlabelled sequences are what gets labelled: after mixed training the final model
        labels them again, and those labels are the result, Sec. 5.3 "offline auto-labeling").
    categories: the object categories trained on and pseudo-labelled; ("all",) = every one.
    pretrain_epochs / mixed_epochs: epochs of each stage (they replace ``train.epochs``).
    unlabelled_weight: lambda of eq. (loss_forward), the loss weight of a pseudo-labelled pair.
    cycle_weight: alpha of eq. (loss_total), the weight of the mean cycle-consistent loss.
    motion_augment: the pseudo-label-based motion augmentation (delete-cut-paste, Alg. 1):
        its probability p and its deletion scale gamma.
    gt_motion_augment: also apply delete-cut-paste to labelled pairs, with their ground truth
        as destination boxes and another track as source (the GT-based variant, Sec. 5.4.4).
    labelled_cycle: also add the cycle loss of labelled pairs (Sec. 5.4.4); off in SEMIM,
        where only unlabelled pairs that delete-cut-paste left alone enter the cycle loss.
    labelled_fraction: the share of each mixed-training batch drawn from the labelled pairs
        (autolabel.semi.balanced_batches; the paper's separate means of the two sets); None:
        batches drawn uniformly from both sets, in their natural proportion.
    pseudo_labeller: what makes the pseudo labels from each first box (``pseudo_label``):
        "offline" (the product's offline labeller, autolabel.refine.offline_labeller, with the
        pre-trained model as its motion prior; score = registration fit x forward/backward
        agreement), "registration" (the same without the model) or "forward" (the model's own
        frame-by-frame tracking through ``tracking``; score = the tracker's confidence; the
        paper's). The offline labeller is the default because its boxes are much closer to the
        truth (benchmarks/bench_pseudo_labels.py).
    offline_labeller: the offline labeller's passes and smoothing ("offline" / "registration").
    pseudo_weighting: the loss weight of a pseudo-labelled pair in L_forward: "uniform" (lambda,
        the paper's) or "confidence" (lambda times the lower score of the pair's two boxes,
        ``mixed_dataset.pair_confidence``: a box its labeller doubts adds proportionally less,
        one scored 0 adds nothing). Applies beside ``pseudo_min_confidence``. "confidence" is
        the default because the offline labeller's scores rank its boxes (Spearman 0.62 with
        IoU on the simulated unlabelled set, bench_pseudo_labels.py): weighted by them the
        boxes' mean IoU is 0.76 against 0.53 unweighted, and unlike a confidence floor no box
        is dropped.
    pseudo_min_confidence: the mixed stage trains on each pseudo track only up to its first
        frame scored below this (``confident_prefixes``); None: on every pseudo box, as the
        paper does. The pseudo labels themselves are kept whole.
    pseudo_max_frames: the mixed stage trains on each pseudo track only over the frames less
        than this many after its first box (``leading_frames``), where pseudo labels have drifted
        least; None: on every frame (the paper). Applies beside ``pseudo_min_confidence``.
    grad_clip_norm: the mixed stage clips the global gradient norm at this value (paper: 1,
        against exploding gradients of the cycle); None: no clipping. The pre-training stage
        keeps ``train.grad_clip_norm``.
    mixed_lr: the mixed stage's initial learning rate (then decayed as ``train`` says); None:
        ``train.lr``, as the pre-training (the paper trains a new network, so both start alike).
        Fine-tuning (``mixed_init="parent"``) at a lower rate keeps more of what the parent
        learnt: the demo fine-tunes at the pre-training's last rate (benchmarks/results/demo_semim.md).
    cycle_reach_m: points of a cycle sample are kept this much farther out than the search
        region, so that the backward search region around the forward box is complete as long
        as the forward box lies within that distance of the reference box.
    mixed_init: where the mixed stage's weights start: "scratch" (a new network, the paper's
        recipe) or "parent" (fine-tuning the model that made the pseudo labels: what
        ``auto-label --adapt`` does with the shipped model, in a few epochs instead of 30).
    model / train: the network and the optimisation of both stages (epochs and, for the mixed
        stage, gradient clipping replaced as said above).
    tracking: the tracking loop that produces the pseudo labels.
    """

    mode: SemimMode = "semi"
    categories: tuple[str, ...] = ("Car",)
    pretrain_epochs: int = 60
    mixed_epochs: int = 60
    unlabelled_weight: float = 0.1
    cycle_weight: float = 0.1
    motion_augment: MotionAugmentConfig = field(default_factory=MotionAugmentConfig)
    gt_motion_augment: bool = False
    labelled_cycle: bool = False
    labelled_fraction: float | None = 0.5
    pseudo_labeller: PseudoLabeller = "offline"
    offline_labeller: OfflineLabellerConfig = field(default_factory=OfflineLabellerConfig)
    pseudo_weighting: PseudoWeighting = "confidence"
    pseudo_min_confidence: float | None = None
    pseudo_max_frames: int | None = None
    grad_clip_norm: float | None = 1.0
    mixed_lr: float | None = None
    cycle_reach_m: float = 2.0
    mixed_init: MixedInit = "scratch"
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def __post_init__(self) -> None:
        if self.mixed_init not in ("scratch", "parent"):
            raise ConfigError(f"SemimConfig.mixed_init: expected 'scratch' or 'parent', got {self.mixed_init!r}")
        if self.pseudo_labeller not in PSEUDO_LABELLERS:
            raise ConfigError(
                f"SemimConfig.pseudo_labeller: expected one of {PSEUDO_LABELLERS}, got {self.pseudo_labeller!r}"
            )
        if self.pseudo_weighting not in PSEUDO_WEIGHTINGS:
            raise ConfigError(
                f"SemimConfig.pseudo_weighting: expected one of {PSEUDO_WEIGHTINGS}, got {self.pseudo_weighting!r}"
            )
        if self.mode not in SEMIM_MODES:
            raise ConfigError(f"SemimConfig.mode: expected one of {SEMIM_MODES}, got {self.mode!r}")
        names = tuple(self.categories)
        if names != ("all",) and (not names or any(name not in CATEGORIES for name in names)):
            raise ConfigError(
                f"SemimConfig.categories: expected some of {CATEGORIES} or ('all',), got {self.categories!r}"
            )
        for name in ("pretrain_epochs", "mixed_epochs"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"SemimConfig.{name} must be an integer >= 1, got {value!r}")
        for name in ("unlabelled_weight", "cycle_weight", "cycle_reach_m"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"SemimConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.labelled_fraction is not None and not 0 < self.labelled_fraction < 1:
            raise ConfigError(f"SemimConfig.labelled_fraction must be in (0, 1) or None, got {self.labelled_fraction}")
        if self.pseudo_min_confidence is not None and not 0 <= self.pseudo_min_confidence <= 1:
            raise ConfigError(
                f"SemimConfig.pseudo_min_confidence must be in [0, 1] or None, got {self.pseudo_min_confidence}"
            )
        window = self.pseudo_max_frames
        if window is not None and (not isinstance(window, int) or window < 2):
            raise ConfigError(f"SemimConfig.pseudo_max_frames must be an integer >= 2 or None, got {window!r}")
        if self.grad_clip_norm is not None and not self.grad_clip_norm > 0:
            raise ConfigError(f"SemimConfig.grad_clip_norm must be > 0 or None, got {self.grad_clip_norm}")
        if self.mixed_lr is not None and not self.mixed_lr > 0:
            raise ConfigError(f"SemimConfig.mixed_lr must be > 0 or None, got {self.mixed_lr}")

    def pseudo_labels_are_auto_labels(self, categories: Collection[str]) -> bool:
        """Whether the pseudo labels of objects of ``categories`` followed to the sequence's end
        are what auto-labelling them with the pseudo-labelling model gives: the offline labeller
        at autolabel.refine.sequence_labeller's defaults, and every one of ``categories`` among
        the pseudo-labelled ones. Then labelling the sequence again with that model repeats the
        pseudo labels (up to the last bits of batched float arithmetic)."""
        labelled = CATEGORIES if tuple(self.categories) == ("all",) else self.categories
        return (
            self.pseudo_labeller == "offline"
            and self.offline_labeller == OfflineLabellerConfig()
            and set(categories) <= set(labelled)
        )

    def pretrain_config(self) -> TrainConfig:
        """The TrainConfig of the pre-training stage: ``train`` for ``pretrain_epochs``."""
        return replace(self.train, epochs=self.pretrain_epochs)

    def mixed_config(self) -> TrainConfig:
        """The TrainConfig of the mixed stage: ``train`` for ``mixed_epochs``, clipped gradients,
        starting at ``mixed_lr``."""
        lr = self.train.lr if self.mixed_lr is None else self.mixed_lr
        return replace(self.train, epochs=self.mixed_epochs, grad_clip_norm=self.grad_clip_norm, lr=lr)


def semim_preset(name: str, kind: Literal["m2track", "mvanilla"] = "m2track") -> SemimConfig:
    """The named preset.

    "paper": the paper's recipe (a GPU): ``SemimConfig()`` with the paper's network and training
        and the paper's pseudo labels (the model's forward tracking, every box weighing lambda).
    "cpu": the cpu model and training presets (``model_preset("cpu")``, ``train_preset("cpu")``)
        and 30 epochs per stage, as the cpu training preset; offline-labeller pseudo labels
        weighted by confidence, no confidence floor. (The forward tracker's pseudo labels were
        cut at 0.2 here: it loses targets. The offline labeller's scores drop on a single hard
        frame, so a floor of 0.2 keeps only 28 % of its boxes, IoU 0.88, where weighting keeps
        all at a weighted IoU of 0.76; bench_pseudo_labels.py, 2 x 60 frames.)
    "tiny": for tests, seconds per stage: the cpu network on 64 points per frame, batches of 8,
        two steps per epoch, one epoch per stage, one thread.
    """
    if name == "paper":
        return SemimConfig(pseudo_labeller="forward", pseudo_weighting="uniform", model=model_preset("paper", kind))
    if name == "cpu":
        return SemimConfig(
            pretrain_epochs=30,
            mixed_epochs=30,
            model=model_preset("cpu", kind),
            train=train_preset("cpu"),
        )
    if name == "tiny":
        train = replace(train_preset("cpu"), batch_size=8, max_steps_per_epoch=2, threads=1, epochs=1)
        return SemimConfig(
            pretrain_epochs=1,
            mixed_epochs=1,
            model=replace(model_preset("cpu", kind), points_per_frame=64),
            train=train,
        )
    raise ConfigError(f"unknown SEMIM preset {name!r}; valid presets: {list(SEMIM_PRESETS)}")


def merged_overrides(base: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``overrides`` on top, nested mappings merged key by key (not replaced whole)."""
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = merged_overrides(merged[key], value)
        else:
            merged[key] = value
    return merged


def semim_config(preset: SemimPreset, overrides: Mapping[str, Any] | None = None) -> SemimConfig:
    """The preset, with ``overrides`` (nested keys of SemimConfig) on top; ConfigError for unknown keys."""
    config = semim_preset(preset)
    if not overrides:
        return config
    return config_from_dict(SemimConfig, merged_overrides(config_to_dict(config), overrides))
