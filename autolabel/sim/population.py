"""Who is on the street: lane traffic (with the ego) and parked vehicles (pedestrians: pedestrians.py).

Positions are chosen so that nobody overlaps anybody: vehicles and cyclists are spaced by the
lane model (autolabel.sim.traffic), cyclists ride in their own platoon at the lane's right edge,
and parked vehicles fill the parking lanes bumper to bumper with gaps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autolabel.sim.actors import ActorModel, make_actor, sample_size
from autolabel.sim.config import SimConfig
from autolabel.sim.junction import Junction, place_cross_traffic
from autolabel.sim.layout import StreetLayout
from autolabel.sim.motion import Trajectory, sample_moving_speed, stationary
from autolabel.sim.traffic import CYCLIST_LATERAL_M, VEHICLE_LATERAL_M, LaneMember, StopLine, simulate_lane

EGO_KEY = -1
EGO_LENGTH_M = 4.8  # KITTI's VW Passat estate


@dataclass(frozen=True)
class ScenePlan:
    """Decisions taken before anyone is placed.

    reach: arc-length stretch the ego can see during the sequence; stop_lines: per lane direction
    (+1 with the ego, -1 oncoming); zebra_starts: (arc length of the crossing, first frame people
    step onto it); junction: the signalled cross street, if any.
    """

    n_frames: int
    frame_period_s: float
    ego_start_s: float
    ego_cruise: float
    reach: tuple[float, float]
    stop_lines: dict[int, tuple[StopLine, ...]]
    zebra_starts: tuple[tuple[float, int], ...]
    junction: Junction | None = None


@dataclass(frozen=True)
class Placed:
    """A road user: its box size (w, l, h), the seed of its shape, its world trajectory, and
    whether it never moves (parked). The mesh is built only for those the ego comes near."""

    category: str
    size_wlh: tuple[float, float, float]
    shape_seed: int
    trajectory: Trajectory
    parked: bool

    def model(self) -> ActorModel:
        """The object's mesh(es), the same for the same shape seed."""
        return make_actor(self.category, self.size_wlh, np.random.default_rng(self.shape_seed))


def shape_seed(rng: np.random.Generator) -> int:
    """A seed for an object's shape draws (its mesh is built later, only if the ego comes near)."""
    return int(rng.integers(0, 2**62))


def place_lane_traffic(layout: StreetLayout, plan: ScenePlan, config: SimConfig,
                       rng: np.random.Generator) -> tuple[Trajectory, list[Placed]]:
    """The ego's trajectory and the moving vehicles and cyclists of both lanes."""
    ego_cfg = config.ego
    # KITTI's ego keeps its distance: the nearest car ahead in its lane is 17 m away at the 10th
    # percentile and 29 m at the median (labels of sequences 0001-0020), hence a 2.5-4 s headway.
    ego = LaneMember(EGO_KEY, plan.ego_start_s, EGO_LENGTH_M, plan.ego_cruise, plan.ego_cruise * rng.uniform(0.6, 1.0),
                     lateral=VEHICLE_LATERAL_M, max_accel=ego_cfg.acceleration,
                     comfortable_decel=ego_cfg.deceleration, time_gap_s=rng.uniform(2.5, 4.0))
    placed: list[Placed] = []
    ego_trajectory = None
    for direction in (1, -1):
        vehicles, cyclists, shapes = _lane_members(layout, plan, config, direction, rng, ego if direction > 0 else None)
        # Cyclists keep to the lane's right edge and vehicles pass them: two platoons per lane.
        for members in (vehicles, cyclists):
            trajectories = simulate_lane(layout.road, direction, layout.lane_offset(-direction), members,
                                         plan.stop_lines.get(direction, ()), plan.n_frames, plan.frame_period_s,
                                         ego_cfg.lateral_accel)
            ego_trajectory = trajectories.get(EGO_KEY, ego_trajectory)
            placed += [Placed(*shapes[m.key], trajectories[m.key], parked=False) for m in members if m.key != EGO_KEY]
    if ego_trajectory is None:
        raise RuntimeError("the ego lane lost the ego")  # unreachable: the ego is always a member
    if plan.junction is not None:
        crossing = place_cross_traffic(layout, plan.junction, config, plan.n_frames, plan.frame_period_s, rng)
        placed += [Placed(category, size, shape_seed(rng), trajectory, parked=False)
                   for category, size, trajectory in crossing]
    return ego_trajectory, placed


def _lane_members(layout: StreetLayout, plan: ScenePlan, config: SimConfig, direction: int,
                  rng: np.random.Generator, ego: LaneMember | None
                  ) -> tuple[list[LaneMember], list[LaneMember], list[tuple[str, tuple[float, float, float], int]]]:
    """Vehicles and cyclists spread over one lane (Poisson counts), each 8 m clear of the others
    of its platoon: (vehicle members, cyclist members, (category, size, shape seed) per key)."""
    traffic = config.traffic
    vehicle_kinds = [c for c in ("Car", "Van") if c in traffic.categories]
    lo, hi = plan.reach
    if direction < 0:  # oncoming traffic must start far enough ahead to meet the ego
        hi += 13.0 * plan.n_frames * plan.frame_period_s
    n_vehicles = rng.poisson(traffic.vehicles_per_100m * (hi - lo) / 100) if vehicle_kinds else 0
    n_cyclists = rng.poisson(traffic.cyclists_per_100m * (hi - lo) / 100) if "Cyclist" in traffic.categories else 0
    kinds = ["vehicle"] * n_vehicles + ["Cyclist"] * n_cyclists
    vehicles: list[LaneMember] = [] if ego is None else [ego]
    cyclists: list[LaneMember] = []
    shapes: list[tuple[str, tuple[float, float, float], int]] = []
    for kind in [kinds[i] for i in rng.permutation(len(kinds))]:
        category = kind
        if kind == "vehicle":
            weights = np.array([traffic.van_fraction if c == "Van" else 1 - traffic.van_fraction
                                for c in vehicle_kinds])
            if weights.sum() == 0:  # van_fraction splits Car from Van; the one kind listed takes all
                weights = np.ones(len(vehicle_kinds))
            category = vehicle_kinds[int(rng.choice(len(vehicle_kinds), p=weights / weights.sum()))]
        size = sample_size(category, rng)
        u = direction * rng.uniform(lo, hi)
        cyclist = category == "Cyclist"
        platoon = cyclists if cyclist else vehicles
        if any(abs(u - m.u_start) < (size[1] + m.length) / 2 + 8.0 for m in platoon):
            continue
        cruise = sample_moving_speed(category, rng, minimum=2.0 if cyclist else 4.0)
        turn = None
        if not cyclist and rng.random() < traffic.turning_fraction:
            turn = _turn_into_opening(layout, direction, u, rng, plan.junction)
        platoon.append(LaneMember(key=len(shapes), u_start=u, length=size[1], cruise=cruise,
                                  start_speed=cruise * rng.uniform(0.7, 1.0),
                                  lateral=CYCLIST_LATERAL_M if cyclist
                                  else VEHICLE_LATERAL_M + rng.uniform(-0.05, 0.05),
                                  turn=turn, time_gap_s=rng.uniform(1.2, 2.2)))
        shapes.append((category, size, shape_seed(rng)))
    return vehicles, cyclists, shapes


def _turn_into_opening(layout: StreetLayout, direction: int, u: float, rng: np.random.Generator,
                       junction: Junction | None) -> tuple[float, float, float] | None:
    """(u where the turn starts, radius, angle) for a right turn into the next opening ahead, if
    any; never into the signalled junction (its cross traffic has the way)."""
    side = -direction  # a right turn: the right-hand side of the direction of travel
    radius = rng.uniform(5.5, 8.0)
    skip = junction.opening() if junction is not None else None
    ahead = sorted(direction * (a + b) / 2 - radius for a, b in layout.openings.get(side, ()) if (a, b) != skip)
    for u_turn in ahead:
        if u_turn > u + 15.0:
            return (u_turn, radius, -np.pi / 2)
    return None


def place_parked(layout: StreetLayout, plan: ScenePlan, config: SimConfig, rng: np.random.Generator) -> list[Placed]:
    """Rows of parked cars and vans along both curbs, except at openings, zebras and corners."""
    world = config.world
    lo, hi = plan.reach[0] - 20.0, plan.reach[1] + 20.0
    placed = []
    for side in (-1, 1):
        s, free_from = lo, lo  # free_from: where the last parked vehicle's bumper ends
        while s < hi:
            stretch = rng.uniform(20.0, 80.0)
            if rng.random() < world.parking_occupancy:
                t = max(s, free_from) + rng.uniform(*world.parked_spacing_m)
                while t < min(s + stretch, hi):
                    category = "Van" if rng.random() < world.parked_van_fraction else "Car"
                    size = sample_size(category, rng)
                    if _parking_allowed(layout, side, t, t + size[1]):
                        mid = t + size[1] / 2
                        lateral = layout.parking_offset(side) + side * rng.uniform(-0.2, 0.15)
                        xy, heading = layout.road.pose_at(mid, lateral)
                        # Parked cars face the direction of their side's traffic, a few the other way.
                        facing = (np.pi if side > 0 else 0.0) + (np.pi if rng.random() < 0.1 else 0.0)
                        trajectory = stationary(xy, float(heading + facing + rng.normal(0, 0.03)), plan.n_frames)
                        placed.append(Placed(category, size, shape_seed(rng), trajectory, parked=True))
                    free_from = t + size[1]
                    t = free_from + rng.uniform(*world.parked_spacing_m)
            s += stretch
    return placed


def _parking_allowed(layout: StreetLayout, side: int, s0: float, s1: float) -> bool:
    span = np.linspace(s0 - 2.0, s1 + 2.0, 6)
    if layout.in_opening(side, span).any():
        return False
    if any(abs(c - s) < 10.0 for c in layout.crossings for s in (s0, s1)):
        return False
    return bool(np.abs(layout.road.curvature_at(span)).max() < 1 / 150.0)


def clear_of(candidates: Sequence[Placed], obstacles: Sequence[Placed], n_frames: int, margin_m: float,
             every: int = 2) -> list[Placed]:
    """The candidates whose centre never enters an obstacle's box grown by ``margin_m`` (checked
    every ``every`` frames): cyclists a turning car would sweep over, people in its way."""
    if not obstacles:
        return list(candidates)
    frames = np.arange(0, n_frames, every)
    xy = np.stack([o.trajectory.xy[frames] for o in obstacles])  # (O, F, 2)
    heading = np.stack([o.trajectory.heading[frames] for o in obstacles])
    half = np.array([(o.size_wlh[1] / 2, o.size_wlh[0] / 2) for o in obstacles]) + margin_m  # (O, 2)
    cos, sin = np.cos(heading), np.sin(heading)
    kept = []
    for candidate in candidates:
        d = candidate.trajectory.xy[frames][None] - xy
        along, across = d[..., 0] * cos + d[..., 1] * sin, -d[..., 0] * sin + d[..., 1] * cos
        if not np.any((np.abs(along) < half[:, 0:1]) & (np.abs(across) < half[:, 1:2])):
            kept.append(candidate)
    return kept
