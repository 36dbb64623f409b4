"""A simulated sequence's content, decided from (config, seed) alone: deterministic per seed.

Order of decisions: the ego's behaviour (waiting, cruising, stopping) and the road ahead (with
curves the ego turns through), the street's cross-section and terrain, side streets and stop
lines, then the static world, lane traffic, pedestrians and parked vehicles. Each stage draws
from its own child of ``SeedSequence(seed)``, so changing one stage does not reshuffle the others.

Also here: the ego's sensor poses and the ground-truth boxes in each frame's sensor frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autolabel.geometry import wrap_angle
from autolabel.sim.actors import ActorModel
from autolabel.sim.config import SimConfig
from autolabel.sim.junction import Junction
from autolabel.sim.layout import Path2D, StreetLayout, Terrain
from autolabel.sim.mesh import Mesh, merge_meshes
from autolabel.sim.motion import Trajectory, sample_ego_speed
from autolabel.sim.pedestrians import place_pedestrians
from autolabel.sim.population import EGO_LENGTH_M, Placed, ScenePlan, clear_of, place_lane_traffic, place_parked
from autolabel.sim.traffic import StopLine
from autolabel.sim.world import build_world, random_openings

_BEHIND_M = 200.0  # road behind the ego's start


@dataclass(frozen=True)
class Actor:
    """One object of the scene. base_z: (T,) world z of its box bottom per frame."""

    track_id: int
    category: str
    model: ActorModel
    trajectory: Trajectory
    base_z: np.ndarray
    labelled: bool
    parked: bool

    def box_world(self) -> np.ndarray:
        """(T, 7) world-frame boxes (centre, w, l, h, yaw)."""
        w, length, h = self.model.size_wlh
        n = len(self.trajectory)
        return np.column_stack([self.trajectory.xy, self.base_z + h / 2, np.full(n, w), np.full(n, length),
                                np.full(n, h), self.trajectory.heading])


@dataclass(frozen=True)
class Scenario:
    """Everything a sequence shows. sensor_poses: (T, 4, 4) sensor-to-world; static_mesh: the
    world plus the parked vehicles (never moving, so cast once as one BVH)."""

    config: SimConfig
    seed: int
    layout: StreetLayout
    ego: Trajectory
    sensor_poses: np.ndarray
    actors: tuple[Actor, ...]
    static_mesh: Mesh

    @property
    def frame_period_s(self) -> float:
        return 1.0 / self.config.sensor.frame_rate_hz


def build_scenario(config: SimConfig, seed: int) -> Scenario:
    """The deterministic scenario of ``seed``."""
    plan_rng, street_rng, world_rng, traffic_rng, walker_rng, parked_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(6))
    dt = 1.0 / config.sensor.frame_rate_hz
    n = config.n_frames
    ego_cfg = config.ego
    waiting = plan_rng.random() < ego_cfg.stationary_probability
    cruise = 0.0 if waiting else sample_ego_speed(plan_rng, *ego_cfg.cruise_speed)
    travel = cruise * n * dt
    road = _road(plan_rng, travel, config)
    start = _BEHIND_M
    reach = (start - 90.0, start + travel + 110.0)
    stop_lines, zebras, junction = _stops(plan_rng, start, cruise, travel, waiting, n, dt, config)
    keep_clear = [s for s, _ in zebras] + [start] + ([junction.s_centre] if junction else [])
    world = config.world
    extent = (start - 160.0, start + travel + 13.0 * n * dt + 150.0)
    layout = StreetLayout(
        road=road,
        terrain=Terrain.random(street_rng, world.max_slope, world.undulation_m),
        road_half_width=street_rng.uniform(*world.road_half_width_m),
        sidewalk_width=street_rng.uniform(*world.sidewalk_width_m),
        curb_height=street_rng.uniform(*world.curb_height_m),
        lane_width=config.traffic.lane_width_m,
        openings={side: tuple(sorted(_clear_of(random_openings(extent, street_rng), keep_clear)
                                     + ((junction.opening(),) if junction else ()))) for side in (-1, 1)},
        crossings=tuple(s for s, _ in zebras),
    )
    plan = ScenePlan(n, dt, start, cruise, reach, stop_lines, tuple(zebras), junction)
    world_mesh = build_world(layout, (start - 160.0, start + travel + 200.0), world, world_rng)
    ego, moving = place_lane_traffic(layout, plan, config, traffic_rng)
    # Cyclists and people never share space with a vehicle (the ego included): those who would,
    # for instance where a car turns across the cycle lane into a side street, are left out.
    ego_box = Placed("Car", (1.8, EGO_LENGTH_M, 1.5), 0, ego, parked=False)
    vehicles = [m for m in moving if m.category != "Cyclist"] + place_parked(layout, plan, config, parked_rng)
    cyclists = clear_of([m for m in moving if m.category == "Cyclist"], [*vehicles, ego_box], n, 1.0)
    people = place_pedestrians(layout, plan, config, walker_rng, vehicles=[*vehicles, *cyclists, ego_box])
    placed = vehicles + cyclists + people
    poses = sensor_poses(layout, ego, config.sensor.mount_height_m)
    actors = []
    for p in placed:
        distance = np.hypot(*(p.trajectory.xy - poses[:, :2, 3]).T)
        if distance.min() > config.traffic.label_range_m + 30.0:
            continue  # never near the ego: neither labelled nor worth rendering
        base_z = layout.surface_height(p.trajectory.xy)
        actors.append(Actor(len(actors), p.category, p.model(), p.trajectory, base_z,
                            labelled=p.category in config.traffic.categories, parked=p.parked))
    parked = [a.model.mesh_at(0.0).placed(*a.trajectory.xy[0], a.base_z[0], a.trajectory.heading[0])
              for a in actors if a.parked]
    return Scenario(config, seed, layout, ego, poses, tuple(actors), merge_meshes([world_mesh, *parked]))


def _road(rng: np.random.Generator, travel: float, config: SimConfig) -> Path2D:
    """Straight behind the ego, then straights and curves ahead; a turn may come early enough
    for the ego to drive through it within the sequence."""
    ego_cfg = config.ego
    segments = [(_BEHIND_M, 0.0)]
    ahead = 0.0
    first = True
    while ahead < travel + 13.0 * config.n_frames / config.sensor.frame_rate_hz + 250.0:
        turning = rng.random() < ego_cfg.turn_probability
        straight = rng.uniform(5.0, max(10.0, 0.7 * travel)) if first and turning else rng.uniform(40.0, 150.0)
        segments.append((straight, 0.0))
        ahead += straight
        if turning:
            radius = rng.uniform(*ego_cfg.turn_radius_m)
            angle = np.radians(rng.uniform(*ego_cfg.turn_angle_deg)) * rng.choice([-1.0, 1.0])
            segments.append((radius * abs(angle), np.sign(angle) / radius))
            ahead += radius * abs(angle)
        first = False
    return Path2D.from_segments((0.0, 0.0), 0.0, segments)


def _stops(rng: np.random.Generator, start: float, cruise: float, travel: float, waiting: bool, n: int,
           dt: float, config: SimConfig
           ) -> tuple[dict[int, tuple[StopLine, ...]], list[tuple[float, int]], Junction | None]:
    """Stop lines per lane direction, zebra crossings (arc length, first crossing frame) and the
    signalled junction, if the ego stops (or waits) at one of them."""
    ego_cfg = config.ego
    if waiting:
        # At the head of the queue, or further back behind vehicles that stopped first.
        line = start + EGO_LENGTH_M / 2 + (rng.uniform(1.0, 4.0) if rng.random() < 0.5 else rng.uniform(8.0, 35.0))
        first, release = 15, n + 1
    elif rng.random() < ego_cfg.stop_probability and travel >= 20.0:
        ahead = rng.uniform(12.0, max(15.0, 0.6 * travel))
        line = start + ahead
        arrival = int(ahead / max(cruise, 1.0) / dt)
        first, release = max(15, arrival - 5), arrival + int(rng.uniform(2.0, 8.0) / dt)
    else:
        return {}, [], None
    if rng.random() < ego_cfg.zebra_probability:
        # Traffic waits until the slowest walker (0.9 m/s, starting up to 3 s late) is across.
        crossing_s = (2 * config.world.road_half_width_m[1] + 1.3) / 0.9 + 3.5
        release = max(release, first + int(crossing_s / dt))
        stops = {1: (StopLine(line, 0, release),), -1: (StopLine(-(line + 6.0), first - 15, release),)}
        return stops, [(line + 2.5, first)], None
    # A junction just past the stop line; cross traffic has green while the road waits, and the
    # road gets green again 4 s after the cross street's last green frame.
    width = rng.uniform(12.0, 16.0)
    green_first = 30
    green_last = n + 1 if waiting else max(green_first + 30, release - 40)
    release = n + 1 if waiting else green_last + 40
    junction = Junction(line + 1.5 + width / 2, width, green_first, green_last)
    stops = {1: (StopLine(line, 0, release),), -1: (StopLine(-(line + 3.0 + width), 0, release),)}
    return stops, [], junction


def _clear_of(openings: tuple[tuple[float, float], ...], keep: list[float]) -> tuple[tuple[float, float], ...]:
    """Drop openings within 12 m of the given arc lengths (zebras, the ego's start)."""
    return tuple(o for o in openings if all(s < o[0] - 12.0 or s > o[1] + 12.0 for s in keep))


def sensor_poses(layout: StreetLayout, ego: Trajectory, mount_height_m: float) -> np.ndarray:
    """(T, 4, 4) sensor-to-world poses: the ego's heading, tilted with the terrain's local grade,
    the sensor ``mount_height_m`` above the road along the tilted up axis."""
    poses = np.tile(np.eye(4), (len(ego), 1, 1))
    for i, ((x, y), heading) in enumerate(zip(ego.xy, ego.heading, strict=True)):
        gx, gy = layout.terrain.gradient(x, y)
        up = np.array([-gx, -gy, 1.0])
        up /= np.linalg.norm(up)
        forward = np.array([np.cos(heading), np.sin(heading), gx * np.cos(heading) + gy * np.sin(heading)])
        left = np.cross(up, forward)
        left /= np.linalg.norm(left)
        forward = np.cross(left, up)
        poses[i, :3, :3] = np.column_stack([forward, left, up])
        poses[i, :3, 3] = np.array([x, y, layout.terrain.height(x, y)]) + mount_height_m * up
    return poses


def sensor_frame_boxes(scenario: Scenario, actor: Actor) -> np.ndarray:
    """(T, 7) the actor's box in each frame's sensor frame (centre, w, l, h, yaw about the sensor's z)."""
    world = actor.box_world()
    rotation = scenario.sensor_poses[:, :3, :3]
    offset = world[:, :3] - scenario.sensor_poses[:, :3, 3]
    centre = np.einsum("tji,tj->ti", rotation, offset)  # R^T (p - t)
    heading = np.column_stack([np.cos(world[:, 6]), np.sin(world[:, 6]), np.zeros(len(world))])
    local_heading = np.einsum("tji,tj->ti", rotation, heading)
    yaw = wrap_angle(np.arctan2(local_heading[:, 1], local_heading[:, 0]))
    return np.column_stack([centre, world[:, 3:6], yaw])
