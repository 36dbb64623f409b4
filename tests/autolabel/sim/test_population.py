"""autolabel.sim.population: who is on the street, where, how many, and that nobody overlaps.

A straight flat road along +x (arc length s = x, lateral offset y, left positive) makes each
object's place relative to the street read straight off its trajectory.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from autolabel.errors import ConfigError
from autolabel.geometry import iou_bev
from autolabel.sim.config import SimConfig, TrafficConfig, WorldConfig
from autolabel.sim.layout import Path2D, StreetLayout, Terrain
from autolabel.sim.motion import Trajectory, stationary
from autolabel.sim.population import Placed, ScenePlan, clear_of, place_lane_traffic, place_parked

HALF_WIDTH = 6.5
FLAT = Terrain((0.0, 0.0), 0.0, np.zeros((0, 2)), np.zeros(0))
ROAD = Path2D.from_segments((0.0, 0.0), 0.0, [(12_000.0, 0.0)])
PLAN = ScenePlan(n_frames=30, frame_period_s=0.1, ego_start_s=200.0, ego_cruise=8.0, reach=(110.0, 350.0),
                 stop_lines={}, zebra_starts=())


def _layout(openings: dict | None = None, crossings: tuple[float, ...] = (), road: Path2D = ROAD) -> StreetLayout:
    return StreetLayout(road, FLAT, HALF_WIDTH, 3.0, 0.12, 3.3, openings or {}, crossings)


def _traffic(**fields: object) -> SimConfig:
    return SimConfig(n_frames=PLAN.n_frames, traffic=replace(TrafficConfig(), **fields))


def _boxes(placed: list[Placed], frame: int) -> np.ndarray:
    """(N, 7) BEV boxes (x, y, z=0, w, l, h, yaw) of ``placed`` at ``frame``."""
    return np.array([[*p.trajectory.xy[frame], 0.0, *p.size_wlh, p.trajectory.heading[frame]] for p in placed])


def _interval(p: Placed) -> tuple[float, float]:
    x, length = p.trajectory.xy[0, 0], p.size_wlh[1]
    return x - length / 2, x + length / 2


def test_same_seed_same_street_other_seed_other_street() -> None:
    layout, config = _layout(), SimConfig(n_frames=PLAN.n_frames)
    runs = [place_lane_traffic(layout, PLAN, config, np.random.default_rng(s)) for s in (4, 4, 5)]
    (ego_a, a), (ego_b, b), (_, other) = runs
    np.testing.assert_array_equal(ego_a.xy, ego_b.xy)
    assert [(p.category, p.size_wlh, p.shape_seed) for p in a] == [(p.category, p.size_wlh, p.shape_seed) for p in b]
    assert all(np.array_equal(p.trajectory.xy, q.trajectory.xy) for p, q in zip(a, b, strict=True))
    assert [p.size_wlh for p in a] != [p.size_wlh for p in other]
    parked = [place_parked(layout, PLAN, config, np.random.default_rng(s)) for s in (4, 4, 5)]
    assert [_interval(p) for p in parked[0]] == [_interval(p) for p in parked[1]] != [_interval(p) for p in parked[2]]


def test_lane_traffic_keeps_its_lanes_and_platoons_never_overlap() -> None:
    layout, config = _layout(), SimConfig(n_frames=PLAN.n_frames)
    for seed in range(12):
        ego, moving = place_lane_traffic(layout, PLAN, config, np.random.default_rng(seed))
        assert len(ego) == PLAN.n_frames and ego.xy[0, 0] == pytest.approx(PLAN.ego_start_s)
        assert ego.xy[0, 1] == pytest.approx(-3.3 / 2 + 0.3)  # right lane, 0.3 m left of its centre
        assert moving and all(not p.parked and len(p.trajectory) == PLAN.n_frames for p in moving)
        ego_box = Placed("Car", (1.8, 4.8, 1.5), 0, ego, parked=False)
        everyone = [ego_box, *moving]
        for p in moving:
            # Oncoming traffic (heading pi) keeps left of the centreline, the ego's direction right.
            oncoming = np.cos(p.trajectory.heading[0]) < 0
            lane_y = np.abs(p.trajectory.xy[:, 1] - (3.3 / 2 if oncoming else -3.3 / 2))
            assert np.all(lane_y <= 1.25 + 0.05 + 1e-9) if p.category == "Cyclist" else np.all(lane_y <= 0.35 + 1e-9)
        for frame in range(0, PLAN.n_frames, 3):
            boxes = _boxes(everyone, frame)
            iou = iou_bev(boxes[:, None], boxes[None, :])
            np.fill_diagonal(iou, 0.0)
            assert iou.max() == 0.0, (seed, frame)


def test_moving_counts_and_van_share_follow_the_configured_rates_over_many_seeds() -> None:
    # Sparse traffic on a 10 km reach: the 8 m spacing rule rejects almost nobody, so the counts
    # are the Poisson draws: 0.05 vehicles and 0.03 cyclists per 100 m in each of the two lanes.
    plan = replace(PLAN, n_frames=3, reach=(0.0, 10_000.0))
    config = replace(_traffic(vehicles_per_100m=0.05, cyclists_per_100m=0.03, van_fraction=0.35), n_frames=3)
    seeds = 150
    counts = {"Car": 0, "Van": 0, "Cyclist": 0}
    for seed in range(seeds):
        _, moving = place_lane_traffic(_layout(), plan, config, np.random.default_rng(seed))
        for p in moving:
            counts[p.category] += 1
    lane_m = 10_000.0 + (10_000.0 + 13.0 * 3 * 0.1)  # the oncoming lane starts further ahead
    vehicles = counts["Car"] + counts["Van"]
    assert vehicles / seeds == pytest.approx(0.05 * lane_m / 100, rel=0.08)  # ~3 standard errors
    assert counts["Cyclist"] / seeds == pytest.approx(0.03 * lane_m / 100, rel=0.12)
    assert counts["Van"] / vehicles == pytest.approx(0.35, abs=0.05)


def test_categories_left_out_are_never_placed_and_unknown_ones_are_config_errors() -> None:
    config = _traffic(categories=("Car", "Pedestrian"), vehicles_per_100m=4.0, cyclists_per_100m=4.0)
    _, moving = place_lane_traffic(_layout(), PLAN, config, np.random.default_rng(0))
    assert len(moving) > 5 and {p.category for p in moving} == {"Car"}
    vans_only = _traffic(categories=("Van",), vehicles_per_100m=4.0, van_fraction=0.0)
    assert {p.category for p in place_lane_traffic(_layout(), PLAN, vans_only, np.random.default_rng(0))[1]} == {"Van"}
    cars_only = _traffic(categories=("Car",), vehicles_per_100m=4.0, van_fraction=1.0)
    assert {p.category for p in place_lane_traffic(_layout(), PLAN, cars_only, np.random.default_rng(0))[1]} == {"Car"}
    _, nobody = place_lane_traffic(_layout(), PLAN, _traffic(categories=("Pedestrian",)), np.random.default_rng(0))
    assert nobody == []
    with pytest.raises(ConfigError, match=r"unknown categories \['Truck'\]"):
        _traffic(categories=("Car", "Truck"))
    with pytest.raises(ConfigError, match="n_frames must be >= 1"):
        SimConfig(n_frames=0)


def test_parked_rows_fill_the_curbs_bumper_to_bumper_with_gaps_facing_their_traffic() -> None:
    config = replace(SimConfig(n_frames=PLAN.n_frames), world=replace(WorldConfig(), parking_occupancy=1.0))
    low, high = WorldConfig().parked_spacing_m
    flipped = total = 0
    for seed in range(10):
        parked = place_parked(_layout(), PLAN, config, np.random.default_rng(seed))
        for side in (-1, 1):
            row = sorted((p for p in parked if np.sign(p.trajectory.xy[0, 1]) == side), key=_interval)
            assert len(row) > (PLAN.reach[1] - PLAN.reach[0] + 40.0) / 8.0
            ends = np.array([_interval(p) for p in row])
            gaps = ends[1:, 0] - ends[:-1, 1]
            assert gaps.min() >= low - 1e-6 and gaps.max() <= 2 * high + 1e-6, (seed, side, gaps.min(), gaps.max())
            assert ends[0, 0] < PLAN.reach[0] - 20.0 + 2 * high and ends[-1, 1] > PLAN.reach[1] + 20.0 - 12.0
            for p in row:
                assert p.parked and p.category == "Car"  # vans park only when parked_van_fraction says so
                assert np.all(p.trajectory.xy == p.trajectory.xy[0]) and np.all(p.trajectory.distance == 0)
                assert side * p.trajectory.xy[0, 1] == pytest.approx(HALF_WIDTH - 1.1, abs=0.2 + 1e-9)
                facing = 0.0 if side < 0 else np.pi  # the direction of that side's traffic
                off = abs(np.angle(np.exp(1j * (p.trajectory.heading[0] - facing))))
                assert off < 0.15 or abs(off - np.pi) < 0.15
                flipped += off > np.pi / 2
                total += 1
    assert 0.04 < flipped / total < 0.16  # "a few the other way": 10 %


def test_parked_vehicles_keep_clear_of_openings_zebras_and_corners_and_vans_park_at_their_share() -> None:
    openings = {-1: ((150.0, 160.0), (260.0, 272.0)), 1: ((200.0, 207.0),)}
    road = Path2D.from_segments((0.0, 0.0), 0.0, [(300.0, 0.0), (60.0, 0.01), (2000.0, 0.0)])
    layout = _layout(openings, crossings=(230.0,), road=road)
    world = replace(WorldConfig(), parking_occupancy=1.0, parked_van_fraction=0.3)
    config = replace(SimConfig(n_frames=PLAN.n_frames), world=world)
    vans = total = 0
    for seed in range(20):
        for p in place_parked(layout, PLAN, config, np.random.default_rng(seed)):
            s, lateral = road.project(p.trajectory.xy[:1])
            side = 1 if lateral[0] > 0 else -1
            lo, hi = s[0] - p.size_wlh[1] / 2, s[0] + p.size_wlh[1] / 2
            assert not any(a - 2.0 < hi and b + 2.0 > lo for a, b in openings.get(side, ())), (seed, side, lo, hi)
            assert min(abs(230.0 - lo), abs(230.0 - hi)) >= 10.0
            assert not 300.0 < s[0] < 360.0  # the bend
            vans += p.category == "Van"
            total += 1
    assert total > 400 and vans / total == pytest.approx(0.3, abs=0.05)
    nobody = replace(SimConfig(n_frames=PLAN.n_frames), world=replace(WorldConfig(), parking_occupancy=0.0))
    assert place_parked(_layout(), PLAN, nobody, np.random.default_rng(0)) == []


def _still(x: float, y: float, heading: float = 0.0, size: tuple[float, float, float] = (2.0, 4.0, 1.5)) -> Placed:
    return Placed("Car", size, 0, stationary(np.array([x, y]), heading, 10), parked=True)


def test_clear_of_drops_candidates_entering_a_grown_turned_box_at_a_checked_frame() -> None:
    car = _still(0.0, 0.0, heading=np.pi / 2)  # 4 m long along y, 2 m wide along x
    inside_turned = _still(0.0, 2.5)  # outside the unturned box (half length 2 along x), inside this one grown 1 m
    beside = _still(2.1, 0.0)  # 1.1 m past the 1 m half width: clear of a 1 m margin
    assert clear_of([inside_turned, beside], [car], 10, margin_m=1.0) == [beside]
    assert clear_of([inside_turned, beside], [car], 10, margin_m=0.0) == [inside_turned, beside]
    assert clear_of([inside_turned], [], 10, margin_m=5.0) == [inside_turned]
    # A walker who crosses the car only at frame 3 is kept when only even frames are checked.
    xy = np.tile([10.0, 0.0], (10, 1))
    xy[3] = [0.0, 0.0]
    passing = Placed("Pedestrian", (0.6, 0.8, 1.7), 0, Trajectory(xy, np.zeros(10), np.zeros(10)), parked=False)
    assert clear_of([passing], [car], 10, margin_m=0.5, every=2) == [passing]
    assert clear_of([passing], [car], 10, margin_m=0.5, every=1) == []


@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-np.pi, np.pi), st.floats(0.5, 3.0), st.floats(1.0, 6.0),
       st.floats(0.0, 2.0))
def test_clear_of_keeps_a_point_iff_it_is_outside_the_grown_box(x: float, y: float, yaw: float, w: float,
                                                                 length: float, margin: float) -> None:
    obstacle = _still(0.0, 0.0, heading=yaw, size=(w, length, 1.5))
    along, across = x * np.cos(yaw) + y * np.sin(yaw), -x * np.sin(yaw) + y * np.cos(yaw)
    slack = 1e-6
    inside = abs(along) < length / 2 + margin - slack and abs(across) < w / 2 + margin - slack
    outside = abs(along) > length / 2 + margin + slack or abs(across) > w / 2 + margin + slack
    kept = clear_of([_still(x, y)], [obstacle], 10, margin)
    if inside:
        assert kept == []
    elif outside:
        assert len(kept) == 1
