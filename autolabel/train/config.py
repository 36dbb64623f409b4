"""Configuration of supervised tracker training; defaults are the paper's (section 3.8).

``TrainConfig()`` is the paper's recipe: Adam, batch 256, learning rate 1e-3 decayed 10 times
every 20 epochs. ``train_preset("cpu")`` pairs with ``model_preset("cpu")`` for runs that fit
a 2-core CPU. Build one from a mapping with ``autolabel.config.config_from_dict(TrainConfig,
values)``: unknown keys raise ConfigError, and so do invalid values (``__post_init__``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from autolabel.errors import ConfigError
from autolabel.search_region import SearchRegionConfig
from autolabel.train.augment import AugmentConfig
from autolabel.train.pairs import PairConfig

TRAIN_PRESETS: tuple[str, ...] = ("paper", "cpu", "cpu-wide")
AmpDtype = Literal["bfloat16", "float16"]


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    epochs: total epochs (a resumed run continues up to this number).
    batch_size: global batch, split evenly over the processes of a distributed run.
    lr / lr_decay_epochs / lr_decay_rate: Adam's initial learning rate, multiplied by
        ``lr_decay_rate`` after every ``lr_decay_epochs`` epochs (StepLR).
    weight_decay: Adam's L2 penalty (0 in the paper and the official code).
    grad_clip_norm: clip the global gradient norm to this value; None: no clipping.
    max_steps_per_epoch: stop an epoch after this many optimiser steps (short runs, tests);
        None: one full pass over the pairs.
    seed: seeds weight initialisation, the pair order and every augmentation draw.
    num_workers: DataLoader worker processes (0 loads in the training process).
    device: "auto" (CUDA when available, else CPU), "cpu", "cuda" or "cuda:N".
    amp: mixed precision on CUDA; amp_dtype: the autocast dtype; float16 also turns on
        gradient scaling.
    cpu_bf16: bfloat16 autocast on a CPU run too, when the start-up probe finds native bf16
        kernels (oneDNN, e.g. AVX512-BF16 / AMX); elsewhere it is ignored (emulated bf16 is
        slower than fp32). On this project's 2-core box a cpu-preset step at batch 32 took
        0.76x the fp32 time at 1 thread (benchmarks/bench_training.py --bf16-steps).
    deterministic: torch.use_deterministic_algorithms (warn-only where an op has no
        deterministic kernel) and no cuDNN autotuning, so CPU runs repeat bit for bit.
    threads: torch intra-op CPU threads; None leaves torch's default.
    use_augmentation: apply ``augment`` (section 3.7); False trains on the raw pairs, with the
        reference box equal to the t-1 ground truth.
    checkpoint_every: write the checkpoint every this many epochs (and after the last one).
    log_path: the CSV log (one row per epoch); None: beside the checkpoint, OUT with suffix .csv.
    pairs / augment / search: the pair selection, the augmentation and the search region.
        The search region's ``n_prev`` / ``n_cur`` are replaced by the model's
        ``points_per_frame`` when training, so the two cannot disagree.
    """

    epochs: int = 60
    batch_size: int = 256
    lr: float = 1e-3
    lr_decay_epochs: int = 20
    lr_decay_rate: float = 0.1
    weight_decay: float = 0.0
    grad_clip_norm: float | None = None
    max_steps_per_epoch: int | None = None
    seed: int = 0
    num_workers: int = 8
    device: str = "auto"
    amp: bool = True
    amp_dtype: AmpDtype = "bfloat16"
    cpu_bf16: bool = False
    deterministic: bool = True
    threads: int | None = None
    use_augmentation: bool = True
    checkpoint_every: int = 1
    log_path: str | None = None
    pairs: PairConfig = field(default_factory=PairConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    search: SearchRegionConfig = field(default_factory=SearchRegionConfig)

    def __post_init__(self) -> None:
        positive = {
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "lr_decay_epochs": self.lr_decay_epochs,
            "checkpoint_every": self.checkpoint_every,
        }
        for name, value in positive.items():
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"TrainConfig.{name} must be an integer >= 1, got {value!r}")
        if self.batch_size < 2:
            # BatchNorm needs two samples per batch in training mode.
            raise ConfigError(f"TrainConfig.batch_size must be >= 2, got {self.batch_size}")
        if not self.lr > 0:
            raise ConfigError(f"TrainConfig.lr must be > 0, got {self.lr}")
        if not 0 < self.lr_decay_rate <= 1:
            raise ConfigError(f"TrainConfig.lr_decay_rate must be in (0, 1], got {self.lr_decay_rate}")
        if self.weight_decay < 0:
            raise ConfigError(f"TrainConfig.weight_decay must be >= 0, got {self.weight_decay}")
        if self.grad_clip_norm is not None and not self.grad_clip_norm > 0:
            raise ConfigError(f"TrainConfig.grad_clip_norm must be > 0 or None, got {self.grad_clip_norm}")
        if self.max_steps_per_epoch is not None and self.max_steps_per_epoch < 1:
            raise ConfigError(f"TrainConfig.max_steps_per_epoch must be >= 1 or None, got {self.max_steps_per_epoch}")
        if self.num_workers < 0:
            raise ConfigError(f"TrainConfig.num_workers must be >= 0, got {self.num_workers}")
        if self.threads is not None and self.threads < 1:
            raise ConfigError(f"TrainConfig.threads must be >= 1 or None, got {self.threads}")
        if self.amp_dtype not in ("bfloat16", "float16"):
            raise ConfigError(f"TrainConfig.amp_dtype must be 'bfloat16' or 'float16', got {self.amp_dtype!r}")
        if not (self.device == "auto" or self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError(f"TrainConfig.device must be 'auto', 'cpu' or 'cuda[:N]', got {self.device!r}")


def train_preset(name: str) -> TrainConfig:
    """The named preset, to be used with ``model_preset`` of the same name.

    "paper": ``TrainConfig()``. 60 epochs: after three decays the learning rate is 1e-6 and
        nothing more is learnt (the official config runs 180 but keeps its best validation epoch).
    "cpu": batch 32 (the cpu model's step takes a fraction of a second on 2 cores), learning
        rate 3e-3 (a run of a few hundred steps learns more than at 1e-3: a lower total loss at every
        epoch in benchmarks/bench_label_efficiency.py), 30 epochs decayed every 10, the batch
        assembled in the training process (num_workers 0: with two
        cores a loader process competes with torch's threads; see benchmarks/bench_training.py)
        on 2 threads, under bf16 autocast where the CPU has native bf16 (``cpu_bf16``). The
        ego-motion augmentation stays off: at 0.5 it did not help (autolabel.train.augment).
    "cpu-wide": the same recipe for ``model_preset("cpu-wide")``.
    """
    if name == "paper":
        return TrainConfig()
    if name in ("cpu", "cpu-wide"):
        return replace(
            TrainConfig(),
            batch_size=32,
            lr=3e-3,
            epochs=30,
            lr_decay_epochs=10,
            num_workers=0,
            threads=2,
            device="cpu",
            cpu_bf16=True,
        )
    raise ConfigError(f"unknown training preset {name!r}; valid presets: {list(TRAIN_PRESETS)}")
