"""A signalled junction: a side street crossing the road, with cross traffic while the road has red.

KITTI drives through many intersections; waiting at one, the sensor sees vehicles cross in front
of it side-on. The cross street runs perpendicular to the road through ``s_centre``; its two
lanes are lane platoons (autolabel.sim.traffic) with stop lines at the road's edges that are
green only during [green_first, green_last). The road's own stop lines (set by the scenario)
are red for longer, so the junction is clear whenever anyone enters it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autolabel.sim.actors import sample_size
from autolabel.sim.config import SimConfig
from autolabel.sim.layout import Path2D, StreetLayout
from autolabel.sim.motion import Trajectory, sample_moving_speed
from autolabel.sim.traffic import CYCLIST_LATERAL_M, VEHICLE_LATERAL_M, LaneMember, StopLine, simulate_lane

_ARM_M = 120.0
"""Length of each arm of the cross street from the junction."""


@dataclass(frozen=True)
class Junction:
    """s_centre: arc length of the cross street's axis; width: its width between the building
    lines (metres); cross traffic may enter during frames [green_first, green_last)."""

    s_centre: float
    width: float
    green_first: int
    green_last: int

    def opening(self) -> tuple[float, float]:
        """The arc-length interval the cross street occupies along the road."""
        return (self.s_centre - self.width / 2, self.s_centre + self.width / 2)


def cross_street(layout: StreetLayout, junction: Junction) -> Path2D:
    """The cross street's centreline, from the road's right (s = 0) to its left; the road's
    centreline crosses it at s = _ARM_M."""
    centre, heading = layout.road.pose_at(junction.s_centre)
    left = float(heading) + np.pi / 2
    start = centre - _ARM_M * np.array([np.cos(left), np.sin(left)])
    return Path2D.from_segments(start, left, [(2 * _ARM_M, 0.0)], step=0.5)


def place_cross_traffic(layout: StreetLayout, junction: Junction, config: SimConfig, n_frames: int,
                        frame_period_s: float, rng: np.random.Generator
                        ) -> list[tuple[str, tuple[float, float, float], Trajectory]]:
    """(category, size (w, l, h), trajectory) of the vehicles and cyclists using the cross street."""
    traffic = config.traffic
    kinds = [c for c in ("Car", "Van", "Cyclist") if c in traffic.categories]
    if not kinds:
        return []
    path = cross_street(layout, junction)
    edge = layout.road_half_width + 1.5  # stop lines just outside the road's curbs
    weights = np.array([{"Car": 0.75, "Van": traffic.van_fraction, "Cyclist": 0.1}[k] for k in kinds])
    placed = []
    for direction in (1, -1):
        red = (StopLine(direction * (_ARM_M - direction * edge), 0, junction.green_first),
               StopLine(direction * (_ARM_M - direction * edge), junction.green_last, n_frames + 1))
        platoons: dict[bool, list[LaneMember]] = {False: [], True: []}  # vehicles, cyclists
        shapes = []
        for _ in range(rng.poisson(traffic.vehicles_per_100m * 2 * _ARM_M / 100)):
            category = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
            size = sample_size(category, rng)
            s = rng.uniform(0.0, 2 * _ARM_M)
            if abs(s - _ARM_M) < edge + size[1]:
                continue  # nobody starts inside the junction
            u = direction * s
            cyclist = category == "Cyclist"
            if any(abs(u - m.u_start) < (size[1] + m.length) / 2 + 8.0 for m in platoons[cyclist]):
                continue
            cruise = sample_moving_speed(category, rng, minimum=2.0 if cyclist else 4.0)
            platoons[cyclist].append(LaneMember(len(shapes), u, size[1], cruise, cruise * rng.uniform(0.5, 1.0),
                                                lateral=CYCLIST_LATERAL_M if cyclist else VEHICLE_LATERAL_M))
            shapes.append((category, size))
        for members in platoons.values():
            trajectories = simulate_lane(path, direction, -direction * traffic.lane_width_m / 2, members, red,
                                         n_frames, frame_period_s, config.ego.lateral_accel)
            placed += [(*shapes[m.key], trajectories[m.key]) for m in members]
    return placed


def crosses_junction(layout: StreetLayout, junction: Junction, trajectory: Trajectory) -> bool:
    """Whether a walker on the sidewalk is inside the cross street while it has green."""
    first, last = junction.green_first, min(junction.green_last, len(trajectory))
    if first >= last:
        return False
    s, _ = layout.road.project(trajectory.xy[first:last])
    return bool(np.any(np.abs(s - junction.s_centre) < junction.width / 2 + 1.5))
