"""Motion models: paths, speeds drawn from KITTI's tables, car following, walking groups."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.sim.layout import Path2D
from autolabel.sim.motion import (
    MOVING_SPEED_QUANTILES,
    QUANTILE_LEVELS,
    follow,
    group_offsets,
    sample_from_quantiles,
    walking_speeds,
)
from autolabel.sim.traffic import LaneMember, StopLine, simulate_lane

DT = 0.1


def test_path_from_segments_turns_through_a_quarter_circle() -> None:
    path = Path2D.from_segments((0.0, 0.0), 0.0, [(10.0, 0.0), (np.pi / 2 * 20.0, 1 / 20.0), (5.0, 0.0)])
    assert path.length == pytest.approx(10 + np.pi * 10 + 5, abs=0.3)
    xy, heading = path.pose_at(path.length)
    np.testing.assert_allclose(xy, [30.0, 25.0], atol=0.1)
    assert heading == pytest.approx(np.pi / 2, abs=1e-3)
    assert path.curvature_at(10 + np.pi * 5) == pytest.approx(1 / 20.0, rel=0.02)


@settings(max_examples=50, deadline=None)
@given(s=st.floats(0.0, 120.0), lateral=st.floats(-8.0, 8.0))
def test_project_inverts_pose_at(s: float, lateral: float) -> None:
    path = Path2D.from_segments((5.0, -3.0), 0.4, [(60.0, 0.0), (60.0, 1 / 60.0)])
    xy, _ = path.pose_at(s, lateral)
    s_back, lateral_back = path.project(xy[None], spacing_m=0.25)
    assert s_back[0] == pytest.approx(s, abs=0.2)
    assert lateral_back[0] == pytest.approx(lateral, abs=0.05)


@pytest.mark.parametrize("category", sorted(MOVING_SPEED_QUANTILES))
def test_speeds_reproduce_the_kitti_quantiles(category: str) -> None:
    quantiles = MOVING_SPEED_QUANTILES[category]
    rng = np.random.default_rng(0)
    draws = [sample_from_quantiles(quantiles, rng, 0.5, quantiles[-1] * 1.25) for _ in range(20000)]
    np.testing.assert_allclose(np.quantile(draws, QUANTILE_LEVELS), quantiles, rtol=0.05)


def test_walking_speeds_ramp_up_and_stop() -> None:
    speeds = walking_speeds(100, 1.4, DT, np.random.default_rng(1), start_frame=20, stop_frame=80)
    assert np.all(speeds[:21] == 0) and np.all(speeds[80:] == 0)
    assert speeds[40:60].mean() == pytest.approx(1.4, rel=0.12)
    trajectory = follow(Path2D.from_segments((0, 0), 0.0, [(100.0, 0.0)]), 10.0, speeds, DT)
    assert trajectory.distance[-1] == pytest.approx(speeds[:-1].sum() * DT)


@given(size=st.integers(1, 6), single_file=st.booleans(), seed=st.integers(0, 1000))
def test_group_members_keep_apart(size: int, single_file: bool, seed: int) -> None:
    slots = np.array(group_offsets(size, np.random.default_rng(seed), single_file))
    for i in range(size):
        for j in range(i + 1, size):
            along, lateral = np.abs(slots[i] - slots[j])
            # KITTI pedestrian boxes are about 0.9 m long and 0.75 m wide.
            assert along >= 0.95 or lateral >= 0.8


def test_lane_traffic_queues_at_a_red_light_without_collisions() -> None:
    road = Path2D.from_segments((0.0, 0.0), 0.0, [(600.0, 0.0)])
    members = [LaneMember(k, u, 4.5, cruise, cruise) for k, (u, cruise) in
               enumerate([(0.0, 12.0), (30.0, 9.0), (60.0, 10.0), (100.0, 13.0)])]
    red = StopLine(u=200.0, first=0, last=300)
    trajectories = simulate_lane(road, 1, -1.65, members, [red], 400, DT, lateral_accel=2.0)
    front = np.stack([trajectories[m.key].xy[:, 0] for m in members]) + 2.25  # (4, T) front bumpers
    rear = front - 4.5
    assert np.all(rear[1:] - front[:-1] > 0.5)  # nobody drives into the vehicle ahead
    assert np.all(front[:, :300] <= 200.0 + 0.05)  # all stop before the line while it is red
    speed = np.diff(front, axis=1) / DT
    assert np.all(speed[:, 250:298] < 0.2)  # a queue, standing
    assert np.all(np.diff(front[:, 280]) < 12.0)  # bumper to bumper
    assert speed[-1, -20:].mean() > 5.0  # and it moves off at green


def test_lane_follows_curves_slowly_and_turns_off() -> None:
    road = Path2D.from_segments((0.0, 0.0), 0.0, [(50.0, 0.0), (np.pi / 2 * 15.0, 1 / 15.0), (200.0, 0.0)])
    turning = LaneMember(0, 0.0, 4.5, 12.0, 12.0, turn=(30.0, 7.0, -np.pi / 2))
    through = LaneMember(1, -40.0, 4.5, 12.0, 12.0)
    trajectories = simulate_lane(road, 1, -1.65, [turning, through], [], 150, DT, lateral_accel=2.0)
    in_curve = trajectories[1].speed(DT)[(trajectories[1].xy[:, 0] > 52) & (trajectories[1].xy[:, 1] < 10)]
    assert in_curve.max() < np.sqrt(2.0 * 15.0) * 1.15  # v^2 / r stays near the comfort limit
    heading = trajectories[0].heading[-1]
    assert np.cos(heading) == pytest.approx(0.0, abs=0.05) and np.sin(heading) < 0  # now heading -y
