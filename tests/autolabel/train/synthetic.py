"""Small synthetic LabelledSequences: boxes moving along x, points on their surfaces plus ground."""

from __future__ import annotations

import numpy as np

from autolabel import geometry
from autolabel.data.types import Frame, LabelledSequence, Sequence, Track

CAR_SIZE = (1.8, 4.2, 1.6)  # w, l, h


def surface_points(box: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points on the faces of ``box`` (uniform per face, in the box's frame)."""
    half = np.array([box[4], box[3], box[5]]) / 2  # x, y, z half extents
    local = rng.uniform(-half, half, size=(n, 3))
    axis = rng.integers(0, 3, size=n)
    side = rng.choice([-1.0, 1.0], size=n)
    local[np.arange(n), axis] = side * half[axis] * 0.98  # just inside, clear of float rounding
    return geometry.box_to_world(local, box)


class LazyFrames:
    """A FrameSource that builds each sweep on access and counts how many it built."""

    def __init__(self, boxes_per_frame: list[list[np.ndarray]], seed: int, missing: set[int]) -> None:
        self.boxes_per_frame = boxes_per_frame
        self.seed = seed
        self.missing = missing
        self.loads = 0

    def __len__(self) -> int:
        return len(self.boxes_per_frame)

    def __getitem__(self, index: int) -> Frame:
        self.loads += 1
        if index in self.missing:
            return Frame(index, np.zeros((0, 4), np.float32), 0.1 * index, missing=True)
        rng = np.random.default_rng([self.seed, index])
        ground = np.column_stack(
            [rng.uniform(-10, 40, 3000), rng.uniform(-15, 15, 3000), rng.uniform(-1.75, -1.65, 3000)]
        )
        parts = [ground] + [surface_points(box, 150, rng) for box in self.boxes_per_frame[index]]
        xyz = np.vstack(parts)
        points = np.hstack([xyz, rng.uniform(size=(len(xyz), 1))]).astype(np.float32)
        return Frame(index, points, 0.1 * index)


def moving_box(frame: int, start_x: float, speed: float, y: float, yaw: float = 0.0) -> np.ndarray:
    return np.array([start_x + speed * frame, y, -0.8, *CAR_SIZE, yaw])  # bottom above the ground


def synthetic_sequence(
    n_frames: int = 6, name: str = "seq", missing: tuple[int, ...] = (), hidden: tuple[int, ...] = ()
) -> LabelledSequence:
    """A lazily built sequence with two Car tracks labelled in every frame.

    Track 1 moves along x at 1 m/frame from x=5 (yaw 0.1); track 2 is static at (15, 4).
    ``missing``: frames whose sweep is missing (no points). ``hidden``: frames where track 1
    keeps its label but has no surface points (occluded).
    """
    moving = [moving_box(f, 5.0, 1.0, -2.0, yaw=0.1) for f in range(n_frames)]
    static = [moving_box(f, 15.0, 0.0, 4.0) for f in range(n_frames)]
    visible = [[static[f]] + ([] if f in hidden else [moving[f]]) for f in range(n_frames)]
    frames = LazyFrames(visible, seed=len(name), missing=set(missing))
    indices = np.arange(n_frames)
    tracks = (
        Track(1, "Car", indices, np.stack(moving)),
        Track(2, "Car", indices, np.stack(static)),
    )
    return LabelledSequence(Sequence(name, frames), tracks)
