"""Exact IoU of yaw-rotated 3D boxes, vectorised over N pairs (numpy, no loop over pairs).

Boxes: ``(x, y, z, w, l, h, yaw)`` in the LiDAR frame, metres and radians. The bird's-eye
intersection of two rectangles is a convex polygon whose vertices are (a) corners of either
rectangle lying inside the other and (b) crossings of their edges. We collect those 24
candidates per pair with a validity mask, order the valid ones by angle about their mean and
take the shoelace area. 3D intersection = that area x the vertical overlap of the two boxes.
"""

from __future__ import annotations

import numpy as np

# Tolerances in metres (inside tests) and edge fractions (crossings). Points on a boundary must
# count as inside so that touching or identical boxes keep their shared corners; a point admitted
# within the tolerance moves the area by at most tolerance x perimeter.
_INSIDE_TOLERANCE = 1e-9
_EDGE_TOLERANCE = 1e-9
# Edges closer to parallel than this (|sin| of the angle between them) have no single crossing;
# any overlap they share is already bounded by corners found inside the other box.
_PARALLEL_SIN = 1e-12

# Footprint corner signs along (l, w): front-left, front-right, rear-right, rear-left.
_FOOTPRINT_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])


def _as_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """Broadcast two (..., 7) box arrays and flatten them to (N, 7) float64 each."""
    boxes_a = np.asarray(boxes_a, dtype=np.float64)
    boxes_b = np.asarray(boxes_b, dtype=np.float64)
    if boxes_a.ndim == 0 or boxes_a.shape[-1] != 7 or boxes_b.ndim == 0 or boxes_b.shape[-1] != 7:
        raise ValueError(f"boxes must be (..., 7), got {boxes_a.shape} and {boxes_b.shape}")
    lead = np.broadcast_shapes(boxes_a.shape[:-1], boxes_b.shape[:-1])
    flat_a = np.broadcast_to(boxes_a, (*lead, 7)).reshape(-1, 7)
    flat_b = np.broadcast_to(boxes_b, (*lead, 7)).reshape(-1, 7)
    return flat_a, flat_b, lead


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z component of the cross product of (..., 2) vectors."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _footprints(boxes: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(N, 7) boxes -> (N, 4, 2) bird's-eye corners relative to (N, 2) ``origin``."""
    local = _FOOTPRINT_SIGNS * (boxes[:, None, [4, 3]] / 2)
    cos, sin = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])
    x = cos * local[..., 0] - sin * local[..., 1]
    y = sin * local[..., 0] + cos * local[..., 1]
    return np.stack([x, y], axis=-1) + (boxes[:, None, :2] - origin[:, None, :])


def _inside(points: np.ndarray, boxes: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(N, K, 2) points (relative to ``origin``) inside the (N, 7) boxes' footprints -> (N, K) bool."""
    offset = points - (boxes[:, None, :2] - origin[:, None, :])
    cos, sin = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])
    along = cos * offset[..., 0] + sin * offset[..., 1]
    across = -sin * offset[..., 0] + cos * offset[..., 1]
    return (np.abs(along) <= boxes[:, None, 4] / 2 + _INSIDE_TOLERANCE) & (
        np.abs(across) <= boxes[:, None, 3] / 2 + _INSIDE_TOLERANCE
    )


def _edge_crossings(corners_a: np.ndarray, corners_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crossings of every edge of A with every edge of B: (N, 16, 2) points and (N, 16) validity."""
    edges_a = np.roll(corners_a, -1, axis=1) - corners_a
    edges_b = np.roll(corners_b, -1, axis=1) - corners_b
    start_a, dir_a = corners_a[:, :, None, :], edges_a[:, :, None, :]  # (N, 4, 1, 2)
    start_b, dir_b = corners_b[:, None, :, :], edges_b[:, None, :, :]  # (N, 1, 4, 2)
    denom = _cross(dir_a, dir_b)  # (N, 4, 4)
    lengths = np.linalg.norm(dir_a, axis=-1) * np.linalg.norm(dir_b, axis=-1)
    crossing = np.abs(denom) > _PARALLEL_SIN * lengths
    safe = np.where(crossing, denom, 1.0)
    gap = start_b - start_a
    t = _cross(gap, dir_b) / safe  # fraction along A's edge
    u = _cross(gap, dir_a) / safe  # fraction along B's edge
    lo, hi = -_EDGE_TOLERANCE, 1 + _EDGE_TOLERANCE
    valid = crossing & (t >= lo) & (t <= hi) & (u >= lo) & (u <= hi)
    points = start_a + t[..., None] * dir_a
    n = corners_a.shape[0]
    return points.reshape(n, 16, 2), valid.reshape(n, 16)


def _convex_area(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Shoelace area of the convex polygon through the valid points: (N, K, 2), (N, K) -> (N,)."""
    count = valid.sum(axis=1)
    centroid = (points * valid[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    rel = points - centroid[:, None, :]
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=1, kind="stable")
    rel = np.take_along_axis(rel, order[..., None], axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    # Invalid slots (sorted last) repeat the first vertex: their edges have zero length, so the
    # shoelace sum closes the polygon exactly once.
    rel = np.where(valid[..., None], rel, rel[:, :1, :])
    area = 0.5 * np.abs(_cross(rel, np.roll(rel, -1, axis=1)).sum(axis=1))
    return np.where(count >= 3, area, 0.0)


def bev_intersection_area(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(..., 7), (..., 7) -> (...,) area (m²) of the bird's-eye intersection of each pair."""
    flat_a, flat_b, lead = _as_pairs(boxes_a, boxes_b)
    origin = flat_a[:, :2]  # work relative to box A: keeps far-from-origin scenes precise
    corners_a = _footprints(flat_a, origin)
    corners_b = _footprints(flat_b, origin)
    crossings, crossing_valid = _edge_crossings(corners_a, corners_b)
    candidates = np.concatenate([corners_a, corners_b, crossings], axis=1)
    valid = np.concatenate(
        [_inside(corners_a, flat_b, origin), _inside(corners_b, flat_a, origin), crossing_valid], axis=1
    )
    return _convex_area(candidates, valid).reshape(lead)


def _ratio(intersection: np.ndarray, size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    union = size_a + size_b - intersection
    iou = np.divide(intersection, union, out=np.zeros_like(intersection), where=union > 0)
    return np.clip(iou, 0.0, 1.0)


def iou_bev(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(N, 7), (N, 7) -> (N,) bird's-eye IoU (leading dims broadcast); 0 where both are empty."""
    flat_a, flat_b, lead = _as_pairs(boxes_a, boxes_b)
    inter = bev_intersection_area(flat_a, flat_b)
    return _ratio(inter, flat_a[:, 3] * flat_a[:, 4], flat_b[:, 3] * flat_b[:, 4]).reshape(lead)


def vertical_overlap(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(..., 7), (..., 7) -> (...,) length (m) of the overlap of the boxes' z extents."""
    boxes_a = np.asarray(boxes_a, dtype=np.float64)
    boxes_b = np.asarray(boxes_b, dtype=np.float64)
    top = np.minimum(boxes_a[..., 2] + boxes_a[..., 5] / 2, boxes_b[..., 2] + boxes_b[..., 5] / 2)
    bottom = np.maximum(boxes_a[..., 2] - boxes_a[..., 5] / 2, boxes_b[..., 2] - boxes_b[..., 5] / 2)
    return np.maximum(top - bottom, 0.0)


def iou_3d(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(N, 7), (N, 7) -> (N,) exact 3D IoU of yaw-rotated boxes (leading dims broadcast)."""
    flat_a, flat_b, lead = _as_pairs(boxes_a, boxes_b)
    inter = bev_intersection_area(flat_a, flat_b) * vertical_overlap(flat_a, flat_b)
    volume_a = flat_a[:, 3] * flat_a[:, 4] * flat_a[:, 5]
    volume_b = flat_b[:, 3] * flat_b[:, 4] * flat_b[:, 5]
    return _ratio(inter, volume_a, volume_b).reshape(lead)


def center_distance(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(N, 7), (N, 7) -> (N,) Euclidean distance (m) between the 3D centres."""
    boxes_a = np.asarray(boxes_a, dtype=np.float64)
    boxes_b = np.asarray(boxes_b, dtype=np.float64)
    return np.linalg.norm(boxes_a[..., :3] - boxes_b[..., :3], axis=-1)
