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
