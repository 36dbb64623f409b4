"""A tiny synthetic labelled sequence for fast training tests (the simulator is for realism).

Boxes moving in straight lines over a flat ground, each box's surface sampled with points,
plus a few static clutter boxes: a few thousand points per frame, LiDAR frame, metres.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from autolabel.data.types import Frame, LabelledSequence, Sequence, Track
from autolabel.geometry import box_to_world
from autolabel.model.config import ModelConfig, model_preset
from autolabel.train.config import TrainConfig, train_preset

# (category, start (x, y, z), size (w, l, h), yaw, velocity (m/frame) along x, y)
_OBJECTS = (
    ("Car", (8.0, 2.0, -0.95), (1.8, 4.2, 1.5), 0.1, (0.9, 0.1)),
    ("Car", (14.0, -4.0, -0.95), (1.7, 4.0, 1.5), np.pi, (-0.6, 0.0)),
    ("Pedestrian", (6.0, -2.0, -0.8), (0.7, 0.9, 1.8), 1.5, (0.05, 0.15)),
)
_CLUTTER = ((10.0, 6.0, -1.0, 2.0, 2.0, 1.4, 0.3), (4.0, -6.0, -0.5, 0.4, 0.4, 2.4, 0.0))


def _surface_points(box: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points on the surface of ``box`` (7,): a random face per point, uniform on it."""
    unit = rng.uniform(-0.5, 0.5, size=(n, 3))
    axis = rng.integers(0, 3, size=n)
    unit[np.arange(n), axis] = rng.choice([-0.5, 0.5], size=n)
    local = unit * np.array([box[4], box[3], box[5]])  # box x = length, y = width, z = height
    return box_to_world(local, box)


def synthetic_sequence(n_frames: int = 6, name: str = "synthetic", seed: int = 0) -> LabelledSequence:
    """``n_frames`` frames at 10 Hz with the _OBJECTS labelled (track ids 0, 1, 2)."""
    rng = np.random.default_rng(seed)
    boxes = np.zeros((len(_OBJECTS), n_frames, 7))
    for i, (_, start, size, yaw, velocity) in enumerate(_OBJECTS):
        for t in range(n_frames):
            boxes[i, t] = (start[0] + velocity[0] * t, start[1] + velocity[1] * t, start[2], *size, yaw)
    frames = []
    for t in range(n_frames):
        ground = np.column_stack([rng.uniform(-5, 30, 2500), rng.uniform(-12, 12, 2500), np.full(2500, -1.73)])
        parts = [ground] + [_surface_points(np.array(c), 300, rng) for c in _CLUTTER]
        parts += [_surface_points(boxes[i, t], 400, rng) for i in range(len(_OBJECTS))]
        xyz = np.concatenate(parts) + rng.normal(0, 0.01, size=(sum(len(p) for p in parts), 3))
        points = np.column_stack([xyz, rng.uniform(0, 1, len(xyz))]).astype(np.float32)
        frames.append(Frame(index=t, points=points, timestamp=0.1 * t))
    tracks = tuple(
        Track(track_id=i, category=category, frames=np.arange(n_frames), boxes=boxes[i].copy())
        for i, (category, *_rest) in enumerate(_OBJECTS)
    )
    return LabelledSequence(Sequence(name, frames), tracks)


def tiny_model_config(kind: str = "m2track") -> ModelConfig:
    """The cpu model preset on 128 points per frame: a training step in tens of milliseconds."""
    return replace(model_preset("cpu", kind), points_per_frame=128)  # type: ignore[arg-type]


def tiny_train_config(**overrides: object) -> TrainConfig:
    """The cpu training preset with batch 8 and 2 steps per epoch, one epoch unless overridden.

    One torch thread: these batches are too small to gain from two, and a second thread makes
    every op wait on a busy core when other processes share the machine.
    """
    values: dict[str, object] = {"batch_size": 8, "epochs": 1, "max_steps_per_epoch": 2, "threads": 1}
    values.update(overrides)
    return replace(train_preset("cpu"), **values)  # type: ignore[arg-type]
