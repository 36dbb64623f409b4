"""Keyframe gap-filling by registration: each keyframe's object points are tracked onto the frames of
its gaps, starting from the interpolated pose, and blended with the interpolation by how wrong the
interpolation is expected to be there.

For a frame t between keyframes a < b:

1. prior: the linear interpolation C_t of centre, size and yaw (``interpolate_between_keyframes``);
2. forward and backward: the points inside keyframe a's box (its template, in the box's frame) and
   keyframe b's are registered onto frame t's points around C_t by yaw-restricted ICP started at
   C_t (``autolabel.baselines.register_yaw_icp``). The two estimates are fused with weights
   fitness * template points / frames from the keyframe (a template far away in time has changed
   its visible side more); one with a poor fitness or an implausible correction is dropped;
3. blend: C_t + w (R_t - C_t) with w = s_c^2 / (s_c^2 + s_r^2), where s_r is the registration's
   error scale (``registration_sigma_m``) and s_c the interpolation's expected error at t: the
   change of velocity across the gap's keyframes (a second difference of keyframe centres) times
   u (1 - u) / 2 at the gap fraction u, zero at the keyframes. Where the object moves at constant
   velocity the interpolation is exact and kept; on turns and speed changes the points decide.

The learned tracker (``keyframes.fill_gaps_many``) also fills gaps, but a cpu-trained M²-Track
drifts about 0.6 m per frame on the simulated benchmark, far more than interpolation errs between
keyframes 5 or 10 frames apart; see benchmarks/bench_keyframes.py for both against interpolation.

Boxes: (7,) ``(x, y, z, w, l, h, yaw)`` in the LiDAR frame of their frame, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from autolabel.baselines import IcpConfig, register_yaw_icp
from autolabel.data.types import Sequence, Track
from autolabel.geometry import apply_rtm, world_to_box, wrap_angle
from autolabel.refine.keyframes import filled_track, interpolate_between_keyframes


@dataclass(frozen=True)
class RegistrationFillConfig:
    """How frames between keyframes are registered.

    icp: the registration (coarse-to-fine correspondence thresholds start at 0.5 m: the
        interpolated pose is already close). template_margin / search_margin: metres by which a
        keyframe box grows to gather its template / an interpolated box grows to gather the
        frame's points. ground_clearance: points lower than this above a box's bottom are ignored.
    min_fitness: registrations matching fewer of the template's points are dropped.
    max_correction_m: registrations moving the interpolated box farther than this are dropped.
    registration_sigma_m: the registration's error scale s_r (metres).
    """

    icp: IcpConfig = field(default_factory=lambda: IcpConfig(thresholds=(0.5, 0.25, 0.1)))
    template_margin: float = 0.1
    search_margin: float = 0.6
    ground_clearance: float = 0.15
    min_fitness: float = 0.3
    max_correction_m: float = 1.0
    registration_sigma_m: float = 0.05


def points_around(points: np.ndarray, box: np.ndarray, margin: float, ground_clearance: float) -> np.ndarray:
    """(N, C) sweep, (7,) box -> (M, 3) float64 points within ``margin`` of the box, in its frame, ground cut."""
    half = box[[4, 3, 5]] / 2  # l, w, h halves along the box's x, y, z
    # An axis-aligned square around the centre holds the grown box whatever its yaw: only the
    # points in it (a few thousand of a 100k-point sweep) are rotated into the box's frame.
    reach = float(np.hypot(half[0] + margin, half[1] + margin)) + 1e-3
    near = (np.abs(points[:, 0] - box[0]) <= reach) & (np.abs(points[:, 1] - box[1]) <= reach)
    local = world_to_box(points[near, :3].astype(np.float64), box)
    keep = (np.abs(local[:, 0]) <= half[0] + margin) & (np.abs(local[:, 1]) <= half[1] + margin)
    keep &= (local[:, 2] <= half[2] + margin) & (local[:, 2] > -half[2] + ground_clearance)
    return local[keep]


def interpolation_error_scale(key_frames: np.ndarray, key_boxes: np.ndarray, gap: int) -> float:
    """Metres: the largest change of velocity at the two keyframes of gap ``gap`` (between keyframes
    gap and gap + 1), times the gap's length; 0 where a keyframe has no neighbour on one side."""
    length = float(key_frames[gap + 1] - key_frames[gap])
    changes = []
    for k in (gap, gap + 1):
        if 0 < k < len(key_frames) - 1:
            before = (key_boxes[k, :2] - key_boxes[k - 1, :2]) / (key_frames[k] - key_frames[k - 1])
            after = (key_boxes[k + 1, :2] - key_boxes[k, :2]) / (key_frames[k + 1] - key_frames[k])
            changes.append(float(np.linalg.norm(after - before)) * length)
    return max(changes, default=0.0)


def _register(template: np.ndarray, target: np.ndarray, prior: np.ndarray,
              config: RegistrationFillConfig) -> tuple[np.ndarray, float] | None:  # fmt: skip
    """The template registered onto ``target`` (both in the prior box's frame) -> (box, fitness) or None."""
    if len(template) < config.icp.min_points or len(target) < config.icp.min_points:
        return None
    rtm, fitness = register_yaw_icp(template, target, config.icp)
    if fitness < config.min_fitness or float(np.linalg.norm(rtm[:2])) > config.max_correction_m:
        return None
    return apply_rtm(prior, rtm), fitness


def fill_by_registration(sequence: Sequence, keyframes: Track, config: RegistrationFillConfig | None = None) -> Track:
    """Boxes on every frame from the first to the last keyframe, keyframes unchanged (see the module).

    Returns source "auto", ``scores`` in (0, 1]: 1 on keyframes, elsewhere exp(-s / 0.3 m) of the
    fused estimate's error scale s (low where the interpolation is unsure and no registration
    held), and ``extras["keyframe"]`` (T,) bool.
    """
    config = config or RegistrationFillConfig()
    if len(keyframes) == 0:
        raise ValueError(f"track {keyframes.track_id}: no keyframe to fill from")
    key_frames = np.asarray(keyframes.frames, dtype=np.int64)
    key_boxes = np.asarray(keyframes.boxes, dtype=np.float64)
    frames = np.arange(key_frames[0], key_frames[-1] + 1, dtype=np.int64)
    boxes = interpolate_between_keyframes(key_frames, key_boxes, frames)
    fixed = np.isin(frames, key_frames)
    scores = np.ones(len(frames))
    templates: dict[int, np.ndarray] = {}

    def template(k: int) -> np.ndarray:
        if k not in templates:
            points = sequence.frames[int(key_frames[k])].points
            templates[k] = points_around(points, key_boxes[k], config.template_margin, config.ground_clearance)
        return templates[k]

    sigma_r = config.registration_sigma_m
    for gap in np.flatnonzero(np.diff(key_frames) > 1):
        a, b = int(key_frames[gap]), int(key_frames[gap + 1])
        scale = interpolation_error_scale(key_frames, key_boxes, int(gap))
        for t in range(a + 1, b):
            row = t - int(frames[0])
            prior = boxes[row]
            u = (t - a) / (b - a)
            sigma_c = scale * u * (1 - u) / 2 + 1e-3
            target = points_around(sequence.frames[t].points, prior, config.search_margin, config.ground_clearance)
            estimates, weights = [], []
            for k, distance in ((int(gap), t - a), (int(gap) + 1, b - t)):
                found = _register(template(k), target, prior, config)
                if found is not None:
                    estimates.append(found[0])
                    weights.append(found[1] * len(template(k)) / distance)
            if not estimates:
                scores[row] = float(np.exp(-sigma_c / 0.3))
                continue
            share = np.asarray(weights) / np.sum(weights)
            registered = np.asarray(estimates)
            centre = share @ registered[:, :3]
            yaw = np.arctan2(share @ np.sin(registered[:, 6]), share @ np.cos(registered[:, 6]))
            w = sigma_c**2 / (sigma_c**2 + sigma_r**2)
            boxes[row, :3] = prior[:3] + w * (centre - prior[:3])
            boxes[row, 6] = wrap_angle(prior[6] + w * wrap_angle(yaw - prior[6]))
            fused_sigma = np.sqrt(sigma_c**2 * sigma_r**2 / (sigma_c**2 + sigma_r**2))
            scores[row] = float(np.exp(-fused_sigma / 0.3))
    boxes[fixed] = key_boxes  # exactly the labelled boxes
    return filled_track(keyframes, frames, boxes, scores, fixed)
