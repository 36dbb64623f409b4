"""Scenarios and simulated sequences: deterministic per seed, busy, collision-free, consistent GT."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from autolabel.data.types import CATEGORIES, LabelledSequence
from autolabel.geometry import iou_bev, points_in_box
from autolabel.sim.config import SimConfig, TrafficConfig
from autolabel.sim.motion import APPARENT_DISPLACEMENT_QUANTILES, MOVING_SPEED_QUANTILES
from autolabel.sim.scenario import Scenario, build_scenario
from autolabel.sim.simulate import ground_truth_tracks, simulate_sequence

SEEDS = range(8)


@pytest.fixture(scope="module")
def scenarios() -> list[Scenario]:
    """Eight 100-frame scenarios (no sweeps rendered: the content is decided without them)."""
    return [build_scenario(SimConfig(n_frames=100), seed) for seed in SEEDS]


def test_same_seed_same_sequence_other_seed_other_sequence() -> None:
    config = SimConfig(n_frames=3)
    first, again, other = (simulate_sequence(config, seed) for seed in (5, 5, 6))
    for a, b in zip(first.sequence, again.sequence, strict=True):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.pose, b.pose)
    assert [t.track_id for t in first.tracks] == [t.track_id for t in again.tracks]
    for a, b in zip(first.tracks, again.tracks, strict=True):
        assert a.category == b.category
        np.testing.assert_array_equal(a.frames, b.frames)
        np.testing.assert_array_equal(a.boxes, b.boxes)
    assert len(other.sequence.frames[0].points) != len(first.sequence.frames[0].points)


def test_sweeps_are_kitti_frames(short_sequence: LabelledSequence) -> None:
    frames = list(short_sequence.sequence)
    assert [f.index for f in frames] == list(range(20))
    np.testing.assert_allclose([f.timestamp for f in frames], np.arange(20) * 0.1)
    np.testing.assert_allclose(frames[0].pose, np.eye(4), atol=1e-12)
    for frame in frames:
        assert frame.points.dtype == np.float32 and frame.points.shape[1] == 4
        assert 60_000 < len(frame.points) < 160_000
        assert np.all((frame.points[:, 3] >= 0) & (frame.points[:, 3] <= 1))


def test_scenes_hold_every_category_crowds_and_objects_entering_and_leaving(scenarios: list[Scenario]) -> None:
    within_40m = []
    for scenario in scenarios:
        tracks = ground_truth_tracks(scenario)
        assert {t.category for t in tracks} >= {"Car", "Pedestrian", "Cyclist"}
        assert all(t.category in CATEGORIES for t in tracks)
        # Objects enter and leave: many tracks span a part of the sequence only.
        assert sum(1 for t in tracks if t.frames[0] > 0 or t.frames[-1] < 99) >= 5
        counts = np.zeros(100)
        for t in tracks:
            counts[t.frames[np.hypot(t.boxes[:, 0], t.boxes[:, 1]) < 40.0]] += 1
        within_40m.append(counts.mean())
        # Distractors: a pedestrian walks within 2 m of another one.
        people = [t for t in tracks if t.category == "Pedestrian"]
        assert any(_closest_approach(a, b) < 2.0 for a, b in itertools.combinations(people, 2))
    assert 8 <= np.median(within_40m) <= 30
    assert any(t.category == "Van" for s in scenarios for t in ground_truth_tracks(s))


def _closest_approach(a, b) -> float:
    common, ia, ib = np.intersect1d(a.frames, b.frames, return_indices=True)
    if len(common) == 0:
        return np.inf
    return float(np.min(np.hypot(*(a.boxes[ia, :2] - b.boxes[ib, :2]).T)))


def test_no_two_objects_ever_overlap(scenarios: list[Scenario]) -> None:
    for scenario in scenarios:
        boxes = np.stack([a.box_world() for a in scenario.actors])  # (A, T, 7)
        for frame in range(0, 100, 5):
            b = boxes[:, frame]
            for i, j in itertools.combinations(range(len(b)), 2):
                if np.hypot(*(b[i, :2] - b[j, :2])) < 6.0:
                    assert iou_bev(b[i : i + 1], b[j : j + 1])[0] < 1e-3, (scenario.seed, frame, i, j)


def test_the_ego_drives_turns_stops_and_waits(scenarios: list[Scenario]) -> None:
    speeds = [np.hypot(*np.diff(s.ego.xy, axis=0).T) / 0.1 for s in scenarios]
    turns = [abs(np.degrees(s.ego.heading[-1] - s.ego.heading[0])) for s in scenarios]
    assert any(v.max() > 6.0 for v in speeds)  # cruising
    assert any(v.min() < 0.5 < v.max() for v in speeds)  # stopping at a light or a crossing (and going)
    assert any(t > 15.0 for t in turns)  # driving through a curve


def test_boxes_are_in_the_sensor_frame_of_each_sweep(short_sequence: LabelledSequence) -> None:
    """A parked car's box, taken back to the world with each frame's pose, does not move; its
    sensor-frame box does (ego motion, as in KITTI). Objects' points lie inside their boxes."""
    frames = list(short_sequence.sequence)
    moved_in_sensor_frame = False
    for track in short_sequence.tracks:
        if len(track) < 10:
            continue
        world = np.array([frames[f].pose[:3, :3] @ b[:3] + frames[f].pose[:3, 3]
                          for f, b in zip(track.frames, track.boxes, strict=True)])
        if np.ptp(world[:, :2], axis=0).max() < 1e-6 and track.category == "Car":
            moved_in_sensor_frame |= np.ptp(track.boxes[:, 0]) > 0.5
    ego_moves = np.linalg.norm(frames[-1].pose[:3, 3]) > 1.0
    assert moved_in_sensor_frame or not ego_moves
    inside = grown = 0
    for track in short_sequence.tracks:
        box = track.box_at(10)
        if box is None or np.hypot(box[0], box[1]) > 25:
            continue
        xyz = frames[10].xyz.astype(np.float64)
        above_ground = xyz[:, 2] > box[2] - box[5] / 2 + 0.2
        inside += int(points_in_box(xyz[above_ground], box).sum())
        grown += int(points_in_box(xyz[above_ground], box, margin=0.25).sum())
    assert inside > 500 and inside / grown > 0.9  # the boxes are tight around their objects


def test_motion_matches_kitti(scenarios: list[Scenario]) -> None:
    """What a tracker sees: the per-frame centre displacement in the sensor frame (ego motion
    included), median per category; and the pedestrians' own walking speed."""
    steps: dict[str, list[float]] = {c: [] for c in CATEGORIES}
    walking = []
    for scenario in scenarios:
        for track in ground_truth_tracks(scenario):
            consecutive = np.diff(track.frames) == 1
            steps[track.category] += list(np.hypot(*np.diff(track.boxes[:, :2], axis=0).T)[consecutive])
        for actor in scenario.actors:
            if actor.category == "Pedestrian":
                speed = actor.trajectory.speed(0.1)
                walking += list(speed[speed >= 0.5])
    for category, factor in (("Car", 1.5), ("Van", 1.5), ("Cyclist", 2.0)):
        real = APPARENT_DISPLACEMENT_QUANTILES[category][2]
        simulated = float(np.median(steps[category]))
        assert real / factor <= simulated <= real * factor, (category, simulated, real)
    # KITTI's pedestrians are mostly seen from a slow or waiting ego, so their apparent motion
    # says little about walking; their world speed (ego motion removed) is the check.
    assert np.median(walking) == pytest.approx(MOVING_SPEED_QUANTILES["Pedestrian"][2], rel=0.25)


def test_categories_option_places_only_those() -> None:
    config = SimConfig(n_frames=30, traffic=replace(TrafficConfig(), categories=("Pedestrian",)))
    scenario = build_scenario(config, 3)
    tracks = ground_truth_tracks(scenario)
    assert tracks and {t.category for t in tracks} == {"Pedestrian"}
    # Parked cars stay as scenery, unlabelled.
    assert any(a.category == "Car" and a.parked and not a.labelled for a in scenario.actors)
