"""Fit a box to the object a person clicked on in the bird's-eye view: how a new track starts.

``fit_cluster_box(points, click_xy)``: the ground near the click is found (a plane fitted by
RANSAC to the low points of the neighbourhood) and its points removed; what stands above it is
cut into connected clusters on a bird's-eye grid; the largest cluster near the click
gets an oriented rectangle by the search-based L-shape fit (Zhang et al., "Efficient L-Shape
Fitting for Vehicle Detection Using Laser Scanners", IV 2017, closeness criterion), which copes
with the two visible sides a sweep sees of a car; height runs from the ground to the top point.

Everything is in the sweep's LiDAR frame (x forward, y left, z up), metres and radians. The yaw
points along the longer side; a single sweep cannot tell the front from the back, so yaw is only
known modulo pi. Pure numpy: the API calls it, so it loads no model and no open3d.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from autolabel.geometry import wrap_angle


@dataclass(frozen=True)
class ClusterBoxConfig:
    """How a clicked cluster is found and boxed."""

    search_radius_m: float = 6.0
    """Points within this distance (bird's-eye) of the click are looked at."""
    ground_tolerance_m: float = 0.2
    """Points within this height of the fitted ground plane are ground."""
    ground_iterations: int = 100
    """RANSAC tries for the ground plane."""
    max_ground_tilt_deg: float = 15.0
    """Planes steeper than this are not ground."""
    cell_m: float = 0.25
    """Bird's-eye grid cell."""
    link_cells: int = 2
    """Cells up to this many apart (in x and in y) belong to one cluster: gaps over 0.5 m split."""
    min_points: int = 10
    """A cluster with fewer points is too thin to box."""
    max_click_distance_m: float = 1.5
    """The chosen cluster must have a point within this distance of the click (a click on a car's
    middle is up to half its width from the sides a sweep sees)."""
    yaw_step_deg: float = 1.0
    """Resolution of the L-shape search over 0..90 degrees."""
    min_size_m: float = 0.2
    """No side of the box is shorter than this (a one-sided cluster has no width)."""


@dataclass(frozen=True)
class ClusterBox:
    """The fitted box (7,) (x, y, z, w, l, h, yaw), the points it was fitted to and the ground height."""

    box: np.ndarray
    num_points: int
    ground_z: float


class NoClusterError(ValueError):
    """Nothing that stands above the ground lies at the clicked place."""


def fit_cluster_box(
    points: np.ndarray, click_xy: tuple[float, float], config: ClusterBoxConfig | None = None
) -> ClusterBox:
    """The box of the object at ``click_xy`` in a sweep ``points`` (N, >=3) float.

    NoClusterError when no cluster of at least ``min_points`` lies within ``max_click_distance_m``.
    Deterministic: the RANSAC draws come from a fixed seed.
    """
    cfg = config if config is not None else ClusterBoxConfig()
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    click = np.asarray(click_xy, dtype=np.float64)
    near = np.sum((xyz[:, :2] - click) ** 2, axis=1) <= cfg.search_radius_m**2
    local = xyz[near]
    if len(local) < cfg.min_points:
        raise NoClusterError(f"only {len(local)} points within {cfg.search_radius_m} m of the click")
    plane = _ground_plane(local, cfg)
    above = _height_above(plane, local) > cfg.ground_tolerance_m
    standing = local[above]
    cluster = _clicked_cluster(standing, click, cfg)
    ground_z = float(_plane_z(plane, cluster[:, :2].mean(axis=0)))
    return ClusterBox(_oriented_box(cluster, ground_z, cfg), len(cluster), ground_z)


def _ground_plane(local: np.ndarray, cfg: ClusterBoxConfig) -> np.ndarray:
    """(4,) plane (a, b, c, d), c > 0, with most points of the lowest part within the tolerance."""
    # Ground is low: draw candidate planes from the lowest third only, so a car's roof never wins.
    low = local[local[:, 2] <= np.quantile(local[:, 2], 1 / 3)]
    best, best_count = np.array([0.0, 0.0, 1.0, -float(np.min(local[:, 2]))]), -1
    if len(low) < 3:
        return best
    rng = np.random.default_rng(0)
    max_tilt = np.cos(np.radians(cfg.max_ground_tilt_deg))
    for _ in range(cfg.ground_iterations):
        a, b, c = low[rng.choice(len(low), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal)
        if norm < 1e-9:
            continue
        normal = normal / norm * np.sign(normal[2] or 1.0)
        if normal[2] < max_tilt:
            continue
        plane = np.append(normal, -normal @ a)
        count = int(np.sum(np.abs(_height_above(plane, low)) <= cfg.ground_tolerance_m))
        if count > best_count:
            best, best_count = plane, count
    return best


def _height_above(plane: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Signed distance (m) of each point above the plane (its normal points up)."""
    return xyz @ plane[:3] + plane[3]


def _plane_z(plane: np.ndarray, xy: np.ndarray) -> float:
    a, b, c, d = plane
    return float(-(a * xy[0] + b * xy[1] + d) / c)


def _clicked_cluster(standing: np.ndarray, click: np.ndarray, cfg: ClusterBoxConfig) -> np.ndarray:
    """The points of the largest bird's-eye cluster with a point near the click.

    Clusters join cells up to ``link_cells`` apart; the largest near one wins because glass and
    gaps between rings leave a few stray points on a car that are nearer the click than its body.
    """
    if len(standing) == 0:
        raise NoClusterError("nothing stands above the ground near the click")
    distance = np.hypot(*(standing[:, :2] - click).T)
    if distance.min() > cfg.max_click_distance_m:
        raise NoClusterError(
            f"no object within {cfg.max_click_distance_m} m of the click (nearest point {distance.min():.1f} m)"
        )
    cells = np.floor(standing[:, :2] / cfg.cell_m).astype(np.int64)
    unique, cell_of_point = np.unique(cells, axis=0, return_inverse=True)
    label_of_cell = _connected_cells(unique, cfg.link_cells)
    label = label_of_cell[cell_of_point.reshape(-1)]
    candidates = np.unique(label[distance <= cfg.max_click_distance_m])
    sizes = np.array([np.sum(label == candidate) for candidate in candidates])
    chosen = candidates[int(np.argmax(sizes))]
    if sizes.max() < cfg.min_points:
        raise NoClusterError(f"the clicked cluster has {sizes.max()} points, fewer than {cfg.min_points}")
    return standing[label == chosen]


def _connected_cells(cells: np.ndarray, reach: int) -> np.ndarray:
    """(M,) component label of each distinct cell (M, 2); cells up to ``reach`` apart are linked."""
    index = {cell: i for i, cell in enumerate(map(tuple, cells.tolist()))}
    label = np.full(len(cells), -1, dtype=np.int64)
    steps = [(di, dj) for di in range(-reach, reach + 1) for dj in range(-reach, reach + 1) if di or dj]
    for seed, start in enumerate(index):
        if label[index[start]] >= 0:
            continue
        label[index[start]] = seed
        queue = deque([start])
        while queue:
            i, j = queue.popleft()
            for di, dj in steps:
                other = index.get((i + di, j + dj))
                if other is not None and label[other] < 0:
                    label[other] = seed
                    queue.append((i + di, j + dj))
    return label


def _oriented_box(cluster: np.ndarray, ground_z: float, cfg: ClusterBoxConfig) -> np.ndarray:
    """(7,) box: the L-shape rectangle in bird's-eye, from the ground to the top point."""
    xy = cluster[:, :2]
    angles = np.radians(np.arange(0.0, 90.0, cfg.yaw_step_deg))
    best_angle, best_score = 0.0, -np.inf
    for angle in angles:
        along = xy @ np.array([np.cos(angle), np.sin(angle)])
        across = xy @ np.array([-np.sin(angle), np.cos(angle)])
        score = _closeness(along, across)
        if score > best_score:
            best_angle, best_score = float(angle), score
    axis_u = np.array([np.cos(best_angle), np.sin(best_angle)])
    axis_v = np.array([-np.sin(best_angle), np.cos(best_angle)])
    u, v = xy @ axis_u, xy @ axis_v
    size_u = max(float(u.max() - u.min()), cfg.min_size_m)
    size_v = max(float(v.max() - v.min()), cfg.min_size_m)
    centre_xy = axis_u * (u.max() + u.min()) / 2 + axis_v * (v.max() + v.min()) / 2
    yaw, length, width = (best_angle, size_u, size_v) if size_u >= size_v else (best_angle + np.pi / 2, size_v, size_u)
    top = float(cluster[:, 2].max())
    height = max(top - ground_z, cfg.min_size_m)
    return np.array([centre_xy[0], centre_xy[1], ground_z + height / 2, width, length, height, float(wrap_angle(yaw))])


def _closeness(along: np.ndarray, across: np.ndarray, floor_m: float = 0.01) -> float:
    """Zhang et al.'s closeness: points near a rectangle edge score high (each 1 / distance)."""
    d_along = np.minimum(along.max() - along, along - along.min())
    d_across = np.minimum(across.max() - across, across - across.min())
    return float(np.sum(1.0 / np.maximum(np.minimum(d_along, d_across), floor_m)))
