"""Pedestrians: groups walking along the sidewalks (distractors of one another), groups standing
about, and people crossing the road at zebra crossings while the traffic waits.

Walkers in one sidewalk lane and direction share one speed profile, so groups never catch up;
standing groups keep to the building side; people crossing keep to their own half of the zebra.
Whoever would still come too close to another person or to a vehicle (sidewalks can be narrow,
cars turn across them into side streets) is left out, so no two boxes ever overlap.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from autolabel.sim.actors import sample_size
from autolabel.sim.config import SimConfig
from autolabel.sim.junction import crosses_junction
from autolabel.sim.layout import Path2D, StreetLayout
from autolabel.sim.motion import follow, group_offsets, sample_moving_speed, stationary, sway, walking_speeds
from autolabel.sim.population import Placed, ScenePlan, clear_of, shape_seed

_PERSON_CLEARANCE_M = 0.85
"""Centres of two people never come closer (KITTI pedestrian boxes are ~0.75 x 0.9 m)."""
_VEHICLE_CLEARANCE_M = 0.6
"""Margin around a vehicle's box that a person's centre never enters."""
_CHECK_EVERY = 2  # frames; people move < 0.5 m in between


def place_pedestrians(layout: StreetLayout, plan: ScenePlan, config: SimConfig, rng: np.random.Generator,
                      vehicles: Sequence[Placed] = ()) -> list[Placed]:
    """Walking and standing groups on both sidewalks, and people crossing at the zebra crossings;
    anyone who would come within reach of another person or of one of ``vehicles`` stays home."""
    if "Pedestrian" not in config.traffic.categories:
        return []
    traffic, n, dt = config.traffic, plan.n_frames, plan.frame_period_s
    lo, hi = plan.reach
    placed: list[Placed] = []
    for side in (-1, 1):
        for direction in (-1, 1):
            # Walkers in one sidewalk lane share one speed profile, so groups never catch up.
            speeds = walking_speeds(n, float(np.clip(sample_moving_speed("Pedestrian", rng, 0.8), 0.8, 2.0)), dt, rng)
            fraction = 0.35 if direction == side else 0.65
            lane_s = np.sort(rng.uniform(lo, hi, rng.poisson(traffic.pedestrian_groups_per_100m * (hi - lo) / 200)))
            last = -np.inf
            for s0 in lane_s:
                if s0 - last < 6.0:
                    continue
                last = s0
                standing = rng.random() < traffic.standing_fraction
                size = int(rng.integers(traffic.group_size[0], traffic.group_size[1] + 1))
                # Side by side where the sidewalk is wide enough, else in single file.
                single_file = layout.sidewalk_width < 3.2
                for along, lateral in group_offsets(size, rng, single_file):
                    size_wlh = sample_size("Pedestrian", rng)
                    if standing:
                        base = layout.sidewalk_offset(side, 0.9) - side * abs(lateral)
                        xy, heading = layout.road.pose_at(s0 + along, base)
                        trajectory = stationary(xy, float(heading + rng.uniform(-np.pi, np.pi)), n)
                    else:
                        offset = layout.sidewalk_offset(side, fraction) + lateral + sway(n, 0.05, dt, rng)
                        trajectory = follow(layout.road, s0 + direction * along, speeds, dt, offset, direction)
                    if plan.junction is None or not crosses_junction(layout, plan.junction, trajectory):
                        placed.append(Placed("Pedestrian", size_wlh, shape_seed(rng), trajectory, parked=False))
                last += 1.5 * size  # the next group starts behind this one's last member
    for s_cross, first_frame in plan.zebra_starts:
        placed += _crossing(layout, s_cross, first_frame, config, rng, n, dt)
    return _without_conflicts(placed, vehicles, n)


def _crossing(layout: StreetLayout, s_cross: float, first_frame: int, config: SimConfig,
              rng: np.random.Generator, n: int, dt: float) -> list[Placed]:
    """People crossing the road on the zebra at ``s_cross``: those starting on the left keep to
    one half of the crossing, those from the right to the other, later ones follow 1.5 s behind."""
    low, high = config.traffic.crossing_pedestrians
    placed = []
    slots = {1: 0, -1: 0}
    for _ in range(int(rng.integers(low, high + 1))):
        start_side = 1 if rng.random() < 0.5 else -1
        k = slots[start_side]
        slots[start_side] += 1
        along = start_side * (0.4 + 0.8 * (k % 2))
        delay = int(rng.integers(0, 4)) + int(k // 2) * int(round(1.5 / dt))
        start, _ = layout.road.pose_at(s_cross + along, start_side * (layout.road_half_width + 0.5))
        end, heading = layout.road.pose_at(s_cross + along, -start_side * (layout.road_half_width + 0.8))
        onward = rng.choice([-1.0, 1.0])
        away = end + 60.0 * onward * np.array([np.cos(heading), np.sin(heading)])
        path = Path2D.through_points(np.stack([start, end, away]))
        speed = float(np.clip(sample_moving_speed("Pedestrian", rng, 0.9), 0.9, 2.0))
        speeds = walking_speeds(n, speed, dt, rng, start_frame=first_frame + delay)
        placed.append(Placed("Pedestrian", sample_size("Pedestrian", rng), shape_seed(rng),
                             follow(path, 0.0, speeds, dt), parked=False))
    return placed


def _without_conflicts(people: list[Placed], vehicles: Sequence[Placed], n_frames: int) -> list[Placed]:
    """``people`` minus those (later ones first) who come too close to an earlier one or a vehicle."""
    frames = np.arange(0, n_frames, _CHECK_EVERY)
    kept: list[Placed] = []
    kept_xy: list[np.ndarray] = []
    for person in clear_of(people, vehicles, n_frames, _VEHICLE_CLEARANCE_M, _CHECK_EVERY):
        xy = person.trajectory.xy[frames]
        if kept_xy and np.any(np.linalg.norm(np.stack(kept_xy) - xy, axis=-1) < _PERSON_CLEARANCE_M):
            continue
        kept.append(person)
        kept_xy.append(xy)
    return kept
