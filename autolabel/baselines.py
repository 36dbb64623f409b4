"""Model-free trackers for ``autolabel.tracking.track``: zero motion and yaw-restricted ICP.

Both implement the Tracker protocol (``device`` and ``propose(batch) -> Proposals``), so the
CLI's ``--baseline zero|icp`` runs the very loop that the networks run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d
import torch

from autolabel.geometry_torch import apply_rtm, world_to_box
from autolabel.tracking import ProposalBatch, Proposals


class ZeroMotionTracker:
    """Every reference box stays where it is (score 1; the loop's point count sets the confidence)."""

    def __init__(self) -> None:
        self.device = torch.device("cpu")

    def propose(self, batch: ProposalBatch) -> Proposals:
        boxes = batch.ref_boxes.to(torch.float64)
        return Proposals(boxes=boxes.clone(), scores=torch.ones(len(boxes), dtype=torch.float64))


@dataclass
class IcpConfig:
    """Yaw-restricted point-to-point ICP of the reference box's points onto the current sweep.

    reference_margin: metres the reference box grows on each side (but the bottom) to gather the
        target's points, so a slightly wrong previous box does not cut a face off.
    search_margin: metres added to the reference box's length and width on each side to crop the
        current sweep (cars move up to ~3 m between 10 Hz sweeps).
    vertical_margin: metres added above and below the box when cropping the current sweep.
    ground_clearance: points lower than this above the box's bottom are ignored (the ground).
    thresholds: correspondence distances (m), coarse to fine; ``iterations`` per threshold at most.
    min_points: fewer reference or current points than this: keep the reference box (score 0).
    """

    reference_margin: float = 0.1
    search_margin: float = 2.0
    vertical_margin: float = 0.3
    ground_clearance: float = 0.15
    thresholds: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1)
    iterations: int = 15
    min_points: int = 10
    tolerance: float = 1e-5


def yaw_rigid_fit(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray]:
    """Least-squares yaw and translation taking (M, 3) ``source`` onto matched (M, 3) ``target``.

    Returns (yaw, (3,) translation) with target ~= R_z(yaw) @ source + translation.
    """
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    p, q = source - source_mean, target - target_mean
    # The 2D Procrustes solution: the angle of sum(p_xy * conj(q_xy)) in complex form.
    yaw = math.atan2(
        float(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0])),
        float(np.sum(p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1])),
    )
    translation = target_mean - _rotation_z(yaw) @ source_mean
    return yaw, translation


def _rotation_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def register_yaw_icp(source: np.ndarray, target: np.ndarray, config: IcpConfig) -> tuple[np.ndarray, float]:
    """Align (S, 3) ``source`` onto (T, 3) ``target`` (float64, same frame) by yaw + translation.

    open3d finds the nearest-neighbour correspondences; every step re-solves the 4-DOF fit from
    the original source points. Returns ((4,) dx, dy, dz, dyaw with
    target ~= R_z(dyaw) source + d, fitness: the fraction of source points matched within the
    finest threshold). Falls back to the identity, fitness 0, when too few points match.
    """
    source_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    target_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target))
    yaw, translation = 0.0, np.zeros(3)
    fitness = 0.0
    for threshold in config.thresholds:
        for _ in range(config.iterations):
            transform = np.eye(4)
            transform[:3, :3], transform[:3, 3] = _rotation_z(yaw), translation
            result = o3d.pipelines.registration.evaluate_registration(
                source_cloud, target_cloud, threshold, transform
            )
            pairs = np.asarray(result.correspondence_set)
            fitness = float(result.fitness)
            if len(pairs) < config.min_points:
                return np.zeros(4), 0.0
            new_yaw, new_translation = yaw_rigid_fit(source[pairs[:, 0]], target[pairs[:, 1]])
            step = max(abs(new_yaw - yaw), float(np.abs(new_translation - translation).max()))
            yaw, translation = new_yaw, new_translation
            if step < config.tolerance:
                break
    return np.array([*translation, yaw]), fitness


class IcpTracker:
    """Moves each reference box by the yaw-restricted ICP of its points onto the current sweep.

    Score: the ICP fitness in [0, 1]; 0 where it fell back to the reference box.
    """

    def __init__(self, config: IcpConfig | None = None) -> None:
        self.config = config or IcpConfig()
        self.device = torch.device("cpu")

    def propose(self, batch: ProposalBatch) -> Proposals:
        ref_boxes = batch.ref_boxes.to(torch.float64).cpu()
        rtms = torch.zeros(len(batch), 4, dtype=torch.float64)
        scores = torch.zeros(len(batch), dtype=torch.float64)
        for k in range(len(batch)):
            source, target = self._crop(batch.ref_points[k], batch.cur_points[k], ref_boxes[k])
            if len(source) < self.config.min_points or len(target) < self.config.min_points:
                continue
            rtm, fitness = register_yaw_icp(source, target, self.config)
            rtms[k] = torch.from_numpy(rtm)
            scores[k] = fitness
        return Proposals(boxes=apply_rtm(ref_boxes, rtms), scores=scores)

    def _crop(
        self, ref_points: torch.Tensor, cur_points: torch.Tensor, box: torch.Tensor
    ) -> tuple[np.ndarray, np.ndarray]:
        """Reference points inside ``box`` and current points around it, in the box's canonical frame."""
        half = box[[4, 3, 5]].to(torch.float32) / 2  # l, w, h halves along the box's x, y, z
        floor = -half[2] + self.config.ground_clearance
        grown = half + self.config.reference_margin
        reference = world_to_box(ref_points[:, :3], box.to(ref_points.dtype))
        inside = (reference[:, 0].abs() <= grown[0]) & (reference[:, 1].abs() <= grown[1])
        inside &= (reference[:, 2] <= grown[2]) & (reference[:, 2] > floor)
        current = world_to_box(cur_points[:, :3], box.to(cur_points.dtype))
        margin = self.config.search_margin
        near = (current[:, 0].abs() <= half[0] + margin) & (current[:, 1].abs() <= half[1] + margin)
        near &= (current[:, 2] <= half[2] + self.config.vertical_margin) & (current[:, 2] > floor)
        return reference[inside].double().numpy(), current[near].double().numpy()
