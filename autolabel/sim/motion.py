"""Motion models of road users, with speeds drawn from real KITTI statistics.

A Trajectory is an object's world-frame pose per frame. Vehicles and cyclists move in lane
platoons (autolabel.sim.traffic); this module holds what the platoons and the pedestrians draw
on: the measured speed tables, speed sampling, and the pedestrian models (walking in groups,
standing, crossing).

The tables come from the labels of KITTI tracking training sequences 0001-0020, with the ego
motion removed by a trimmed rigid fit per frame pair, by
`python benchmarks/calibrate_sim_statistics.py ../shared/data/kitti-tracking-mini/training`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autolabel.sim.layout import Path2D

QUANTILE_LEVELS: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 0.9)
EGO_SPEED_QUANTILES: tuple[float, ...] = (0.79, 1.68, 5.05, 8.92, 11.42)
"""Ego speed (m/s) over frame pairs with at least 4 labelled objects."""
MOVING_SPEED_QUANTILES: dict[str, tuple[float, ...]] = {
    "Car": (0.66, 1.02, 2.55, 7.73, 12.30),
    "Van": (0.59, 0.79, 1.37, 5.52, 13.96),
    "Pedestrian": (0.60, 0.78, 1.19, 1.64, 2.35),
    "Cyclist": (0.81, 1.19, 2.58, 4.01, 4.90),
}
"""World speed (m/s, over 0.5 s) of the objects that move (>= 0.5 m/s)."""
STATIC_FRACTION: dict[str, float] = {"Car": 0.59, "Van": 0.55, "Pedestrian": 0.53, "Cyclist": 0.10}
"""Fraction of labelled boxes whose object stands still (< 0.5 m/s)."""
APPARENT_DISPLACEMENT_QUANTILES: dict[str, tuple[float, ...]] = {
    "Car": (0.044, 0.255, 0.711, 1.016, 1.362),
    "Van": (0.150, 0.337, 0.710, 1.098, 1.649),
    "Pedestrian": (0.082, 0.126, 0.154, 0.308, 0.608),
    "Cyclist": (0.001, 0.193, 0.421, 0.654, 0.888),
}
"""Centre displacement (m) between consecutive frames in the sensor frame (ego motion included):
what a tracker sees; the simulator is checked against it."""


def sample_from_quantiles(quantiles: tuple[float, ...], rng: np.random.Generator,
                          low: float, high: float) -> float:
    """One draw from the distribution with QUANTILE_LEVELS -> ``quantiles``, tails linear to [low, high]."""
    levels = np.concatenate([[0.0], QUANTILE_LEVELS, [1.0]])
    values = np.concatenate([[low], quantiles, [high]])
    return float(np.interp(rng.random(), levels, values))


def sample_moving_speed(category: str, rng: np.random.Generator, minimum: float = 0.5) -> float:
    """A moving object's cruise speed (m/s) from KITTI's distribution for ``category``.

    Speeds below ``minimum`` are redrawn; vehicles in the simulator drive at least a few m/s
    (crawling in queues comes from the car-following model, not from the draw).
    """
    q = MOVING_SPEED_QUANTILES[category]
    for _ in range(100):
        speed = sample_from_quantiles(q, rng, 0.5, q[-1] * 1.25)
        if speed >= minimum:
            return speed
    return minimum


def sample_ego_speed(rng: np.random.Generator, minimum: float, maximum: float) -> float:
    """The ego's cruise speed (m/s): KITTI's ego speed distribution above ``minimum`` (the slower
    part of it is queueing and stopping, which the lane model produces), capped at ``maximum``."""
    for _ in range(100):
        speed = sample_from_quantiles(EGO_SPEED_QUANTILES, rng, 0.0, 14.0)
        if speed >= minimum:
            return float(min(speed, maximum))
    return minimum


@dataclass(frozen=True)
class Trajectory:
    """World-frame poses per frame: xy (T, 2) metres, heading (T,) radians, distance (T,)
    metres travelled so far (drives the gait / pedalling animation)."""

    xy: np.ndarray
    heading: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        return len(self.heading)

    def speed(self, frame_period_s: float) -> np.ndarray:
        """(T,) speed in m/s (the first frame repeats the second's)."""
        step = np.hypot(*np.diff(self.xy, axis=0).T) / frame_period_s
        return np.concatenate([step[:1], step]) if len(step) else np.zeros(1)


def stationary(xy: np.ndarray, heading: float, n_frames: int) -> Trajectory:
    """An object that stays put (a parked car, a standing pedestrian)."""
    return Trajectory(np.tile(np.asarray(xy, np.float64), (n_frames, 1)), np.full(n_frames, heading),
                      np.zeros(n_frames))


def follow(path: Path2D, s_start: float, speeds: np.ndarray, frame_period_s: float,
           lateral: np.ndarray | float = 0.0, direction: int = 1) -> Trajectory:
    """Move along ``path`` from arc length ``s_start`` with per-frame ``speeds`` (T,) m/s.

    direction -1 travels towards decreasing arc length (heading flipped); ``lateral`` (scalar or
    (T,)) is the offset to the left of the path's own direction.
    """
    travelled = np.concatenate([[0.0], np.cumsum(speeds[:-1]) * frame_period_s])
    xy, heading = path.pose_at(s_start + direction * travelled, lateral)
    if direction < 0:
        heading = heading + np.pi
    return Trajectory(xy, heading, travelled)


def walking_speeds(n_frames: int, cruise: float, frame_period_s: float, rng: np.random.Generator,
                   start_frame: int = 0, stop_frame: int | None = None) -> np.ndarray:
    """(T,) walking speed: 0 before ``start_frame`` and after ``stop_frame``, ``cruise`` with a slow
    +-10 % wobble in between, with half-second ramps (people neither start nor stop instantly)."""
    t = np.arange(n_frames)
    wobble = 1 + 0.1 * np.sin(2 * np.pi * t * frame_period_s / rng.uniform(4, 9) + rng.uniform(0, 2 * np.pi))
    ramp_frames = 0.5 / frame_period_s
    gate = np.clip((t - start_frame) / ramp_frames, 0, 1)
    if stop_frame is not None:
        gate = np.minimum(gate, np.clip((stop_frame - t) / ramp_frames, 0, 1))
    return cruise * wobble * gate


def group_offsets(size: int, rng: np.random.Generator, single_file: bool = False) -> list[tuple[float, float]]:
    """(along, lateral) slots of a walking group: pairs side by side (or one behind the other),
    rows 1.3-1.6 m apart, so the members' boxes do not overlap."""
    row_gap = rng.uniform(1.3, 1.6)
    offsets = []
    for i in range(size):
        row, column = (i, 0) if single_file else divmod(i, 2)
        lateral = 0.0 if size == 1 or single_file else (0.5 if column == 0 else -0.5)
        offsets.append((-row * row_gap + rng.uniform(-0.05, 0.05), lateral + rng.uniform(-0.03, 0.03)))
    return offsets


def sway(n_frames: int, amplitude: float, frame_period_s: float, rng: np.random.Generator) -> np.ndarray:
    """(T,) slow lateral wander of a walker, metres."""
    t = np.arange(n_frames) * frame_period_s
    return amplitude * np.sin(2 * np.pi * t / rng.uniform(5.0, 12.0) + rng.uniform(0, 2 * np.pi))


def turn_path(start_xy: np.ndarray, start_heading: float, radius: float, angle: float,
              run_out: float = 80.0) -> Path2D:
    """A path that turns by ``angle`` (+ left) on an arc of ``radius`` then runs straight."""
    arc = abs(angle) * radius
    return Path2D.from_segments(start_xy, start_heading, [(arc, np.sign(angle) / radius), (run_out, 0.0)])
