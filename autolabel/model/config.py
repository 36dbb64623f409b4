"""Configuration of the tracker networks and their loss; defaults are the paper's values.

``ModelConfig()`` is M²-Track as in the paper (appendix "Network Architecture", section 3.8);
``model_preset("cpu")`` is a narrower network on fewer points so that training fits a 2-core CPU.
Build one from a mapping with ``autolabel.config.config_from_dict(ModelConfig, values)``: an
unknown key raises ConfigError, and so does an invalid value (checked in ``__post_init__``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from autolabel.errors import ConfigError

ModelKind = Literal["m2track", "mvanilla"]
BoxAwarePoints = Literal["target", "all"]
MODEL_KINDS: tuple[str, ...] = ("m2track", "mvanilla")
PRESETS: tuple[str, ...] = ("paper", "cpu", "cpu-wide")


@dataclass(frozen=True)
class LossConfig:
    """Weights of eq. (loss_full) and the regression/classification details.

    seg_weight: lambda_1, target segmentation cross-entropy.
    motion_cls_weight: lambda_2, static/dynamic cross-entropy.
    box_aware_weight: lambda_3, Huber regression of the 9 predicted box-aware distances.
    regression_weight: lambda_4, Huber regressions of the motion RTM, the refined previous box,
        the stage I box and the stage II box.
    seg_class_weights: cross-entropy weights of (background, target) points. The paper is silent;
        (0.5, 2.0) is the official implementation's value (targets are a small share of the region).
    huber_delta: where the Huber loss turns from quadratic to linear (metres / radians); 1 is the
        smooth-L1 of Faster R-CNN that the paper cites.
    box_aware_points: which points' box-aware distances are regressed: "target" (the points
        inside the ground-truth boxes, where the distances say which part of the object a point
        is) or "all" valid points (the paper's words allow both). For a background point of frame
        t the distances to the unknown current box are as hard as the box itself, and their
        metres-large errors swamped the segmentation early on: after 480 steps of the cpu preset
        the segmentation loss was 0.40 with "target" and 0.52 with "all".
    """

    seg_weight: float = 0.1
    motion_cls_weight: float = 0.1
    box_aware_weight: float = 1.0
    regression_weight: float = 1.0
    seg_class_weights: tuple[float, float] = (0.5, 2.0)
    huber_delta: float = 1.0
    box_aware_points: BoxAwarePoints = "target"

    def __post_init__(self) -> None:
        weights = (self.seg_weight, self.motion_cls_weight, self.box_aware_weight, self.regression_weight)
        if any(w < 0 for w in weights):
            raise ConfigError(f"LossConfig: loss weights must be >= 0, got {weights}")
        if len(self.seg_class_weights) != 2 or any(w <= 0 for w in self.seg_class_weights):
            raise ConfigError(
                f"LossConfig.seg_class_weights: expected two positive numbers, got {self.seg_class_weights}"
            )
        if self.huber_delta <= 0:
            raise ConfigError(f"LossConfig.huber_delta must be > 0, got {self.huber_delta}")
        if self.box_aware_points not in ("target", "all"):
            raise ConfigError(f"LossConfig.box_aware_points: expected 'target' or 'all', got {self.box_aware_points!r}")


@dataclass(frozen=True)
class ModelConfig:
    """Layer sizes of M²-Track (kind "m2track") or M-Vanilla (kind "mvanilla").

    points_per_frame: points sampled from the search region in each of frames t-1 and t (the
        network itself accepts any count; the input builder reads this value).
    seg_point_widths: target segmentation, first per-point MLP (its max-pool is the global feature).
    seg_skip_layer: 1-based layer of that MLP whose output is concatenated with the global feature.
    seg_head_widths: second per-point MLP, before the 2 logits + 9 box-aware outputs.
    encoder_point_widths / encoder_global_widths: stage I PointNet (M-Vanilla's mini-PointNet).
    head_hidden_widths: hidden layers of the motion-state and previous-box-refinement heads.
    refine_point_widths / refine_global_widths: stage II PointNet; a plain linear layer maps its
        last width to the refining RTM (the paper's "512, 256, 4").
    """

    kind: ModelKind = "m2track"
    points_per_frame: int = 1024
    seg_point_widths: tuple[int, ...] = (64, 64, 64, 128, 1024)
    seg_skip_layer: int = 2
    seg_head_widths: tuple[int, ...] = (512, 256, 128, 128)
    encoder_point_widths: tuple[int, ...] = (64, 128, 256, 512)
    encoder_global_widths: tuple[int, ...] = (512, 256)
    head_hidden_widths: tuple[int, ...] = (128, 128, 128)
    refine_point_widths: tuple[int, ...] = (64, 128, 256, 512)
    refine_global_widths: tuple[int, ...] = (512, 256)
    loss: LossConfig = field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        if self.kind not in MODEL_KINDS:
            raise ConfigError(f"ModelConfig.kind: expected one of {MODEL_KINDS}, got {self.kind!r}")
        if self.points_per_frame < 1:
            raise ConfigError(f"ModelConfig.points_per_frame must be >= 1, got {self.points_per_frame}")
        for name in (
            "seg_point_widths",
            "seg_head_widths",
            "encoder_point_widths",
            "encoder_global_widths",
            "refine_point_widths",
            "refine_global_widths",
        ):
            widths = getattr(self, name)
            if len(widths) == 0 or any(not isinstance(w, int) or w < 1 for w in widths):
                raise ConfigError(f"ModelConfig.{name}: expected positive integers, got {widths}")
        if any(not isinstance(w, int) or w < 1 for w in self.head_hidden_widths):
            raise ConfigError(
                f"ModelConfig.head_hidden_widths: expected positive integers, got {self.head_hidden_widths}"
            )
        if not 1 <= self.seg_skip_layer < len(self.seg_point_widths):
            raise ConfigError(
                f"ModelConfig.seg_skip_layer must be in [1, {len(self.seg_point_widths) - 1}], "
                f"got {self.seg_skip_layer}"
            )


WIDTH_FIELDS: tuple[str, ...] = (
    "seg_point_widths",
    "seg_head_widths",
    "encoder_point_widths",
    "encoder_global_widths",
    "head_hidden_widths",
    "refine_point_widths",
    "refine_global_widths",
)
"""The ModelConfig fields that hold layer widths."""


def _narrowed(kind: ModelKind, divisor: int, points_per_frame: int) -> ModelConfig:
    """The paper's network on ``points_per_frame`` points with every layer width divided by ``divisor``."""
    paper = ModelConfig(kind=kind)
    widths = {name: tuple(width // divisor for width in getattr(paper, name)) for name in WIDTH_FIELDS}
    return replace(paper, points_per_frame=points_per_frame, **widths)


def model_preset(name: str, kind: ModelKind = "m2track") -> ModelConfig:
    """The named preset for ``kind``.

    "paper": the paper's network (1024 + 1024 points), the default for a GPU.
    "cpu": 256 + 256 points and every layer a quarter as wide, so that a training step of batch
        32 takes a fraction of a second on a 2-core CPU (see benchmarks/bench_model_forward.py).
    "cpu-wide": the same 256 + 256 points with every layer half as wide as the paper's (twice
        "cpu"): the segmentation, whose mask decides what stage I pools over, is where the cpu
        model was short (benchmarks/bench_learning_curve.py); a step costs about 3x "cpu".
    """
    if name == "paper":
        return ModelConfig(kind=kind)
    if name == "cpu":
        return _narrowed(kind, divisor=4, points_per_frame=256)
    if name == "cpu-wide":
        return _narrowed(kind, divisor=2, points_per_frame=256)
    raise ConfigError(f"unknown model preset {name!r}; valid presets: {list(PRESETS)}")
