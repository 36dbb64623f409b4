"""A car driving a known path, and a stand-in tracker that recovers its box exactly from the points.

The car's points are a grid symmetric about the box centre, so their centroid is the centre and
their principal axis the heading: ``PoseFitTracker`` reproduces the true box from any reference
box within reach, forward or backward in time.
"""

from __future__ import annotations

import numpy as np
import torch

from autolabel.data.types import Frame, Sequence, Track
from autolabel.geometry import box_to_world, wrap_angle
from autolabel.tracking import ProposalBatch, Proposals

SIZE = (1.8, 4.2, 1.5)  # w, l, h


def turning_boxes(n_frames: int, radius: float = 15.0, speed: float = 1.0) -> np.ndarray:
    """(n_frames, 7) boxes driving anticlockwise on a circle (speed m/frame), heading tangent.

    The path crosses yaw = +-pi, so wrapping is exercised too.
    """
    angle = np.pi / 3 + speed / radius * np.arange(n_frames)
    boxes = np.zeros((n_frames, 7))
    boxes[:, 0] = 5.0 + radius * np.cos(angle)
    boxes[:, 1] = radius * np.sin(angle)
    boxes[:, 2] = -0.9
    boxes[:, 3:6] = SIZE
    boxes[:, 6] = wrap_angle(angle + np.pi / 2)
    return boxes


def car_grid(box: np.ndarray) -> np.ndarray:
    """(63, 3) points on a 7 x 3 x 3 grid filling ``box``, symmetric about its centre."""
    xs, ys, zs = np.linspace(-0.45, 0.45, 7), np.linspace(-0.4, 0.4, 3), np.linspace(-0.4, 0.4, 3)
    local = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3) * box[[4, 3, 5]]
    return box_to_world(local, box)


def car_sequence(boxes: np.ndarray, name: str = "turning") -> Sequence:
    """One frame per box: the car's grid points only (float32, one reflectance channel)."""
    frames = []
    for index, box in enumerate(boxes):
        xyz = car_grid(box)
        points = np.column_stack([xyz, np.ones(len(xyz))]).astype(np.float32)
        frames.append(Frame(index, points, 0.1 * index))
    return Sequence(name, frames)


def truth_track(boxes: np.ndarray, track_id: int = 0) -> Track:
    return Track(track_id, "Car", np.arange(len(boxes)), boxes.copy(), scores=np.ones(len(boxes)))


class PoseFitTracker:
    """Centroid and principal axis of the current points within ``reach`` metres of each reference box.

    The heading is the principal axis direction closest to the reference yaw. Score 1.
    """

    def __init__(self, reach: float = 6.0) -> None:
        self.device = torch.device("cpu")
        self.reach = reach

    def propose(self, batch: ProposalBatch) -> Proposals:
        boxes = batch.ref_boxes.to(torch.float64).clone()
        for k in range(len(batch)):
            points = batch.cur_points[k][:, :3].to(torch.float64)
            near = points[torch.linalg.vector_norm(points[:, :2] - boxes[k, :2], dim=1) <= self.reach]
            if len(near) < 3:
                continue
            centre = near.mean(dim=0)
            offsets = (near - centre)[:, :2]
            _, vectors = torch.linalg.eigh(offsets.T @ offsets)
            axis = vectors[:, -1]
            yaw = torch.atan2(axis[1], axis[0])
            if torch.cos(yaw - boxes[k, 6]) < 0:  # the axis has two directions: keep the reference's
                yaw = yaw + torch.pi
            boxes[k, :3] = centre
            boxes[k, 6] = torch.remainder(yaw + torch.pi, 2 * torch.pi) - torch.pi
        return Proposals(boxes=boxes, scores=torch.ones(len(batch), dtype=torch.float64))


def turn_then_brake(n_turn: int = 16, n_brake: int = 12, speed: float = 1.2, radius: float = 14.0) -> np.ndarray:
    """(n_turn + n_brake, 7) boxes of a car turning left at ``speed`` m/frame, then braking to 80 % a frame."""
    boxes, x, y, yaw, v = [], 6.0, -8.0, np.pi / 2, speed
    for i in range(n_turn + n_brake):
        boxes.append([x, y, -0.95, *SIZE, wrap_angle(yaw)])
        if i < n_turn:
            yaw += v / radius
        else:
            v *= 0.8
        x, y = x + v * np.cos(yaw), y + v * np.sin(yaw)
    return np.array(boxes)


def visible_surface(box: np.ndarray, n: int, rng: np.random.Generator, noise: float = 0.03) -> np.ndarray:
    """(n, 3) random points on the faces of ``box`` that a sensor at the origin sees, and its roof."""
    local = rng.uniform(-0.5, 0.5, (n, 3))
    cos, sin = np.cos(-box[6]), np.sin(-box[6])
    towards = np.array([-cos * box[0] + sin * box[1], -sin * box[0] - cos * box[1]])  # sensor, box frame
    face = rng.integers(0, 3, n)
    local[face == 0, 0] = 0.5 * np.sign(towards[0])
    local[face == 1, 1] = 0.5 * np.sign(towards[1])
    local[face == 2, 2] = 0.5
    return box_to_world(local * box[[4, 3, 5]], box) + rng.normal(0.0, noise, (n, 3))


def street_sequence(boxes: np.ndarray, object_points: int, seed: int = 0) -> Sequence:
    """A fresh sweep per box: ground (z = -1.7 m), a parked car and ``object_points`` on the moving car."""
    rng = np.random.default_rng(seed)
    parked = np.array([4.0, 4.0, -0.95, *SIZE, 0.3])
    frames = []
    for index, box in enumerate(boxes):
        ground = np.column_stack([rng.uniform(-5, 30, 6000), rng.uniform(-20, 20, 6000),
                                  rng.normal(-1.7, 0.03, 6000)])  # fmt: skip
        xyz = np.vstack([ground, visible_surface(box, object_points, rng), visible_surface(parked, 150, rng)])
        frames.append(Frame(index, np.column_stack([xyz, np.ones(len(xyz))]).astype(np.float32), 0.1 * index))
    return Sequence("street", frames)
