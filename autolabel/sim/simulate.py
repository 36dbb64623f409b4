"""Top level of the simulator: sequences of LiDAR sweeps with ground-truth tracks.

``simulate_sequence(config, seed)`` gives a LabelledSequence in memory; ``simulate_dataset``
writes sequences in the KITTI tracking layout (through autolabel.data.kitti) so every later
stage reads simulated and real data through the same reader. Both are deterministic per seed.

Frames: points (N, 4) float32 x y z reflectance in the sensor (LiDAR) frame; pose: sensor-to-world
with the world frame = the first sweep's sensor frame; timestamps at 10 Hz. Tracks: the amodal
box (constant size) of every labelled object in each frame where it lies within the label range
and field of view, in that frame's sensor frame, whether or not the sweep happens to see it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np

from autolabel.data.kitti import write_kitti_sequence
from autolabel.data.kitti_calib import default_calib
from autolabel.data.types import Frame, LabelledSequence, Sequence, Track
from autolabel.sim.config import SimConfig
from autolabel.sim.mesh import merge_meshes
from autolabel.sim.scenario import Scenario, build_scenario, sensor_frame_boxes
from autolabel.sim.sensor import Lidar, MeshScene


class SweepRenderer:
    """Renders the sweeps of one scenario; sweep i depends only on (scenario, i)."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.static = MeshScene(scenario.static_mesh)
        self.lidar = Lidar(scenario.config.sensor, calibration_seed=scenario.seed)
        self.moving = [a for a in scenario.actors if not a.parked]
        self.world_from_first = np.linalg.inv(scenario.sensor_poses[0])

    def points(self, index: int) -> np.ndarray:
        """(N, 4) float32 sweep ``index`` in its sensor frame."""
        pose = self.scenario.sensor_poses[index]
        reach = self.scenario.config.sensor.max_range_m + 10.0
        meshes, spheres = [], []
        for actor in self.moving:
            x, y = actor.trajectory.xy[index]
            if np.hypot(x - pose[0, 3], y - pose[1, 3]) < reach:
                w, length, h = actor.model.size_wlh
                z = float(actor.base_z[index])
                mesh = actor.model.mesh_at(float(actor.trajectory.distance[index]))
                meshes.append(mesh.placed(x, y, z, float(actor.trajectory.heading[index])))
                spheres.append((x, y, z + h / 2, 0.5 * np.sqrt(w * w + length * length + h * h) + 0.1))
        rng = np.random.default_rng([self.scenario.seed, index, 7])
        return self.lidar.sweep(self.static, MeshScene(merge_meshes(meshes)), pose, rng,
                                moving_spheres=np.array(spheres, np.float64).reshape(-1, 4))

    def frame(self, index: int) -> Frame:
        """Frame ``index`` with its timestamp and its pose relative to the first sweep."""
        pose = self.world_from_first @ self.scenario.sensor_poses[index]
        return Frame(index, self.points(index), index * self.scenario.frame_period_s, pose=pose)

    def frames(self) -> Iterator[Frame]:
        for index in range(self.scenario.config.n_frames):
            yield self.frame(index)


class SimulatedFrames:
    """A lazy FrameSource: frame i is rendered when asked for, identically every time."""

    def __init__(self, renderer: SweepRenderer) -> None:
        self.renderer = renderer

    def __len__(self) -> int:
        return self.renderer.scenario.config.n_frames

    def __getitem__(self, index: int) -> Frame:
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"frame {index} out of range for {n} frames")
        return self.renderer.frame(index % n)


def ground_truth_tracks(scenario: Scenario) -> tuple[Track, ...]:
    """One Track per labelled object seen within label range and field of view, ids 0, 1, ...

    Tracks span the frames where the object is within range (objects enter and leave).
    """
    traffic = scenario.config.traffic
    tracks = []
    for actor in scenario.actors:
        if not actor.labelled:
            continue
        boxes = sensor_frame_boxes(scenario, actor)
        distance = np.hypot(boxes[:, 0], boxes[:, 1])
        azimuth = np.degrees(np.abs(np.arctan2(boxes[:, 1], boxes[:, 0])))
        inside = np.flatnonzero((distance <= traffic.label_range_m) & (azimuth <= traffic.label_fov_deg / 2))
        if len(inside) == 0:
            continue
        tracks.append(Track(track_id=len(tracks), category=actor.category, frames=inside.astype(np.int64),
                            boxes=boxes[inside]))
    return tuple(tracks)


def simulate_sequence(config: SimConfig, seed: int, name: str = "sim", lazy: bool = False) -> LabelledSequence:
    """A simulated sequence of ``config.n_frames`` sweeps with its ground truth.

    lazy: render each sweep when it is read (SimulatedFrames) instead of all of them now.
    """
    scenario = build_scenario(config, seed)
    renderer = SweepRenderer(scenario)
    frames = SimulatedFrames(renderer) if lazy else tuple(renderer.frames())
    return LabelledSequence(Sequence(name, frames), ground_truth_tracks(scenario))


def sequence_seed(seed: int, index: int) -> int:
    """The seed of sequence ``index`` of a dataset: independent of how many sequences there are."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def simulate_dataset(out: str | Path, n_sequences: int, n_frames: int, seed: int,
                     config: SimConfig | None = None,
                     on_frame: Callable[[int, int], None] | None = None) -> list[str]:
    """Write ``n_sequences`` sequences "0000", "0001", ... in the KITTI tracking layout under ``out``.

    out: the layout's root (velodyne/, label_02/, calib/, times/ are created inside it).
    on_frame(sequence_index, frame_index): called after each sweep (progress bars).
    Returns the sequence names. Sweeps are streamed to disk, so memory stays at one sweep.
    """
    if n_sequences < 1:
        raise ValueError(f"n_sequences must be >= 1, got {n_sequences}")
    config = replace(config or SimConfig(), n_frames=n_frames)
    names = []
    for i in range(n_sequences):
        scenario = build_scenario(config, sequence_seed(seed, i))
        renderer = SweepRenderer(scenario)

        def frames(renderer: SweepRenderer = renderer, i: int = i) -> Iterator[Frame]:
            for frame in renderer.frames():
                yield frame
                if on_frame is not None:
                    on_frame(i, frame.index)

        name = f"{i:04d}"
        write_kitti_sequence(out, name, frames(), ground_truth_tracks(scenario), default_calib())
        names.append(name)
    return names
