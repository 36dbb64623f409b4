"""Training-time augmentation of a frame pair (M²-Track Sec. 3.7 and Sec. 3.8).

Order, per sample: temporal flip (swap t-1 and t), then the improved motion augmentation of
the target at frame t, then the ego-motion augmentation (the whole sweep t shifted), then the
perturbed reference box drawn around the t-1 ground truth.

The ego-motion augmentation exists because sweeps are not ego-compensated (neither here nor in
tracking), so a target's motion between frames is mostly the ego car's: in the simulated
training set the median per-frame displacement of the 8 sequences ranged 0.00-0.75 m (two with
the ego stopped) and in the held-out test set 0.18-0.89 m, and the cpu model, having learned the
training sequences' motions, did worse than predicting no motion on the test pairs (0.68 m
median centre error against 0.58 m). Shifting all of sweep t and its box by one random
translation is what another ego speed would do to the pair (up to the fixed scan pattern).
Measured with the cpu preset (benchmarks/bench_learning_curve.py): at probability 0.5 it reached
0.38 m after 24k samples against 0.31 m without it after 27k (learning-rate schedules differ,
so not conclusive); it is therefore off by default and in every preset.

Motion augmentation moves the *frame-t target only* (its points and its ground-truth box), the
background and frame t-1 stay: that is what synthesises a new relative motion (moving both
frames together would leave the RTM unchanged). The official code does the same (its
``search_transform`` acts on the current frame). It runs with the coin-flip probability
p = 0.5, so real motions, static ones included, are kept half of the time.

All arithmetic is numpy float64 on (N, C) float32 sweeps; extra channels ride along untouched.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autolabel.errors import ConfigError
from autolabel.geometry import box_to_world, points_in_box, world_to_box, wrap_angle


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation probabilities and magnitudes.

    motion_probability: the coin flip p of the improved motion augmentation (paper: 0.5).
    flip_probability: within an augmented sample, chance of mirroring the target about its
        box's x-z plane (canonical y -> -y; the paper's "flip in the horizontal axes").
    max_rotation_deg: rotation about the box's up axis, Uniform[-10, 10] degrees (paper).
    max_translation_m: Uniform[-0.3, 0.3] m offsets along the box's x and y (paper).
    max_translation_z_m: vertical offset range; 0 by default, since the target stays on the
        ground (the paper does not name the axes).
    target_box_scale: scale of the ground-truth box whose points move with the target (1.25,
        as the official code, so surface points just outside a tight label move too).
    temporal_flip_probability: chance of swapping t-1 and t (the paper gives no value).
    ref_shift_m / ref_shift_z_m / ref_rotation_deg: the perturbed reference box, Uniform
        offsets of the t-1 ground truth in its own x, y / z / yaw. Open3DSOT's M²-Track draws
        x, y in [-0.3, 0.3] m and yaw in [-5, 5] degrees, and no z offset.
    ego_probability: chance of the ego-motion augmentation (0: off, the paper's recipe).
    ego_shift_m / ego_lateral_shift_m: its Uniform translation of sweep t along the sensor's
        x (driving direction) / y, metres; 1 m a frame is 36 km/h at 10 Hz.
    """

    motion_probability: float = 0.5
    flip_probability: float = 0.5
    max_rotation_deg: float = 10.0
    max_translation_m: float = 0.3
    max_translation_z_m: float = 0.0
    target_box_scale: float = 1.25
    temporal_flip_probability: float = 0.5
    ref_shift_m: float = 0.3
    ref_shift_z_m: float = 0.0
    ref_rotation_deg: float = 5.0
    ego_probability: float = 0.0
    ego_shift_m: float = 1.0
    ego_lateral_shift_m: float = 0.2

    def __post_init__(self) -> None:
        for name in ("motion_probability", "flip_probability", "temporal_flip_probability", "ego_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"AugmentConfig.{name} must be in [0, 1], got {getattr(self, name)}")


@dataclass(frozen=True)
class AugmentedPair:
    """A frame pair after augmentation: sweeps (N, C) float32 and (7,) float64 boxes."""

    prev_points: np.ndarray
    cur_points: np.ndarray
    gt_prev: np.ndarray
    gt_cur: np.ndarray
    ref_box: np.ndarray


def augment_pair(
    prev_points: np.ndarray,
    cur_points: np.ndarray,
    gt_prev: np.ndarray,
    gt_cur: np.ndarray,
    rng: np.random.Generator,
    config: AugmentConfig | None = None,
    allow_temporal_flip: bool = True,
) -> AugmentedPair:
    """Apply the training augmentation to one pair; the inputs are not modified.

    allow_temporal_flip: False when the frame-t box holds too few points to serve as the
    reference after a swap (see PairSpec.cur_box_points).
    """
    config = config or AugmentConfig()
    # Draw every random number in a fixed order, so a sample's augmentation depends only on its rng.
    swap = rng.random() < config.temporal_flip_probability
    move = rng.random() < config.motion_probability
    if swap and allow_temporal_flip:
        prev_points, cur_points, gt_prev, gt_cur = cur_points, prev_points, gt_cur, gt_prev
    motion = random_target_motion(rng, config)
    if move:
        cur_points, gt_cur = move_target(cur_points, gt_cur, *motion, box_scale=config.target_box_scale)
    # Drawn after every earlier number, so a config without it leaves the other draws unchanged.
    if config.ego_probability > 0 and rng.random() < config.ego_probability:
        shift = rng.uniform(-1.0, 1.0, size=2) * (config.ego_shift_m, config.ego_lateral_shift_m)
        cur_points, gt_cur = shift_sweep(cur_points, gt_cur, shift)
    ref_box = perturb_box(gt_prev, rng, config)
    return AugmentedPair(prev_points, cur_points, np.asarray(gt_prev, np.float64), gt_cur, ref_box)


def random_target_motion(rng: np.random.Generator, config: AugmentConfig) -> tuple[bool, float, np.ndarray]:
    """-> (flip, rotation rad, (3,) translation m in the box's frame) for move_target."""
    flip = bool(rng.random() < config.flip_probability)
    rotation = np.deg2rad(rng.uniform(-config.max_rotation_deg, config.max_rotation_deg))
    reach = np.array([config.max_translation_m, config.max_translation_m, config.max_translation_z_m])
    return flip, float(rotation), rng.uniform(-reach, reach)


def move_target(
    points: np.ndarray,
    box: np.ndarray,
    flip: bool,
    rotation: float,
    translation: np.ndarray,
    box_scale: float = 1.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Move the target's points and box rigidly; -> (points (N, C) float32 copy, box (7,)).

    In the box's canonical frame q: q' = R_z(rotation) F q + translation, F = diag(1, -1, 1)
    when ``flip``. The new box has centre at box_to_world(translation) and yaw + rotation, so a
    point's coordinates in the moved box are F q: points inside stay inside.
    """
    box = np.asarray(box, dtype=np.float64)
    target = points_in_box(points[:, :3], box, scale=box_scale)
    local = world_to_box(points[target, :3].astype(np.float64), box)
    if flip:
        local[:, 1] = -local[:, 1]
    cos, sin = np.cos(rotation), np.sin(rotation)
    local = local @ np.array([[cos, sin, 0.0], [-sin, cos, 0.0], [0.0, 0.0, 1.0]]) + translation
    moved = points.copy()
    moved[target, :3] = box_to_world(local, box)
    new_box = box.copy()
    new_box[:3] = box_to_world(np.asarray(translation, np.float64)[None], box)[0]
    new_box[6] = wrap_angle(box[6] + rotation)
    return moved, new_box


def shift_sweep(points: np.ndarray, box: np.ndarray, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every point and the box moved by (2,) ``shift`` in x, y (sensor frame, metres); copies."""
    moved = points.copy()
    moved[:, :2] += np.asarray(shift, dtype=np.float32)
    new_box = np.array(box, dtype=np.float64)
    new_box[:2] += shift
    return moved, new_box


def perturb_box(box: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """(7,) box shifted by uniform offsets in its own frame (x, y, z) and yaw; size unchanged.

    Simulates the tracker's error on the previous box (Sec. 3.8 "Network input").
    """
    box = np.asarray(box, dtype=np.float64)
    reach = np.array([config.ref_shift_m, config.ref_shift_m, config.ref_shift_z_m])
    offset = rng.uniform(-reach, reach)
    turn = np.deg2rad(rng.uniform(-config.ref_rotation_deg, config.ref_rotation_deg))
    shifted = box.copy()
    shifted[:3] = box_to_world(offset[None], box)[0]
    shifted[6] = wrap_angle(box[6] + turn)
    return shifted
