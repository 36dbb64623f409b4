"""Simulated straight-road sequences and the bounded training recipe of the learning tests.

The ego drives at 10 m/s on a straight road and never stops or turns, and only Cars within
40 m are labelled, so every sequence of the family shares one motion distribution (parked cars
move about 1 m a frame towards the sensor) and a different seed gives a held-out sequence of
it. The sensor's azimuth step is 6x the HDL-64E's (about 20k points a sweep): most cars hold a
few dozen points, which is where registration starts to fail and a learned motion prior pays.
"""

from __future__ import annotations

from dataclasses import replace

from autolabel.data.types import LabelledSequence
from autolabel.model.config import ModelConfig, model_preset
from autolabel.sim.config import EgoConfig, SensorConfig, SimConfig, TrafficConfig
from autolabel.sim.simulate import simulate_sequence
from autolabel.train.augment import AugmentConfig
from autolabel.train.config import TrainConfig, train_preset

HELD_OUT_SEEDS = (100, 101)
"""Simulator seeds of the test sequences: never trained on by any learning test."""


def road_sequence(seed: int, n_frames: int) -> LabelledSequence:
    """``n_frames`` sweeps of the straight-road family, simulator seed ``seed``."""
    ego = replace(
        EgoConfig(), cruise_speed=(10.0, 10.5), stationary_probability=0.0, stop_probability=0.0, turn_probability=0.0
    )
    config = replace(
        SimConfig(), n_frames=n_frames, ego=ego,
        traffic=replace(TrafficConfig(), categories=("Car",), label_range_m=40.0),
        sensor=replace(SensorConfig(), azimuth_step_deg=6 * SensorConfig().azimuth_step_deg),
    )  # fmt: skip
    return simulate_sequence(config, seed=seed, name=f"road-{seed}")


def held_out_sequences() -> list[LabelledSequence]:
    """The two 12-frame test sequences (seeds HELD_OUT_SEEDS), 32 Car tracks in all."""
    return [road_sequence(seed, 12) for seed in HELD_OUT_SEEDS]


def recipe_model_config() -> ModelConfig:
    """The cpu preset's network on 64 points per frame (a step in about 0.1 s on one thread)."""
    return replace(model_preset("cpu"), points_per_frame=64)


def recipe_train_config(epochs: int) -> TrainConfig:
    """The cpu training preset, batch 16, lr 2e-3 decayed tenfold after 80 % of ``epochs``.

    One thread, so the result does not depend on a busy second core. The motion augmentation and
    the temporal flip are off: they widen the motion distribution beyond the family's, which
    bounded runs cannot afford; the perturbed reference box stays on.
    """
    augment = replace(AugmentConfig(), motion_probability=0.0, temporal_flip_probability=0.0)
    return replace(
        train_preset("cpu"), epochs=epochs, lr=2e-3, lr_decay_epochs=max(1, int(0.8 * epochs)), batch_size=16,
        augment=augment, threads=1, num_workers=1,
    )  # fmt: skip
