"""Box geometry in numpy: corners, point membership, canonical frames and relative target motion.

Box: ``(x, y, z, w, l, h, yaw)`` in the LiDAR frame (x forward, y left, z up, metres): centre,
width (across, the box's y axis), length (along the heading, the box's x axis), height (box z),
yaw about z in radians (0 = +x). Every function broadcasts over leading dimensions.

RTM (relative target motion): ``(dx, dy, dz, dtheta)`` with the translation expressed in the
*reference* box's frame, so it does not depend on where the box sits in the scene (M²-Track).

The exact IoU lives in ``autolabel.iou``; ``iou_3d``, ``iou_bev`` and ``center_distance`` are
re-exported here so callers need one import.
"""

from __future__ import annotations

import numpy as np

from autolabel.iou import center_distance, iou_3d, iou_bev

__all__ = [
    "apply_rtm",
    "apply_rtm_to_points",
    "box_aware_features",
    "box_corners",
    "box_to_world",
    "center_distance",
    "compose_rtm",
    "invert_rtm",
    "iou_3d",
    "iou_bev",
    "points_in_box",
    "points_in_boxes",
    "rtm_between",
    "world_to_box",
    "wrap_angle",
]

# Corner signs in box coordinates (x along l, y along w, z along h): bottom face then top face,
# each (+l/2, +w/2), (+l/2, -w/2), (-l/2, -w/2), (-l/2, +w/2).
CORNER_SIGNS = np.array(
    [
        [1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1],
        [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1],
    ],
    dtype=np.float64,
)  # fmt: skip


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angles (any shape, radians) wrapped into [-pi, pi)."""
    wrapped = np.remainder(np.asarray(angle, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi
    # remainder can round up to exactly 2*pi for inputs just below -pi; keep the interval half-open.
    return np.where(wrapped >= np.pi, wrapped - 2 * np.pi, wrapped)


def _check_last(array: np.ndarray, size: int, name: str) -> np.ndarray:
    array = np.asarray(array)
    if array.ndim == 0 or array.shape[-1] != size:
        raise ValueError(f"{name} must have last dimension {size}, got shape {array.shape}")
    return array


def _rotate_z(xyz: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Rotate (..., 3) vectors by yaw (broadcastable to xyz[..., 0]) about z."""
    cos, sin = np.cos(yaw), np.sin(yaw)
    x, y = xyz[..., 0], xyz[..., 1]
    rotated_x, rotated_y = cos * x - sin * y, sin * x + cos * y
    return np.stack([rotated_x, rotated_y, np.broadcast_to(xyz[..., 2], rotated_x.shape)], axis=-1)


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(..., 7) boxes -> (..., 8, 3) corners in the boxes' frame; order in CORNER_SIGNS."""
    boxes = _check_last(boxes, 7, "boxes").astype(np.float64, copy=False)
    half_lwh = boxes[..., [4, 3, 5]] / 2
    local = CORNER_SIGNS * half_lwh[..., None, :]
    return _rotate_z(local, boxes[..., None, 6]) + boxes[..., None, :3]


def world_to_box(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(..., P, 3) points -> the box's canonical frame (centre at origin, heading +x, z up)."""
    points = _check_last(points, 3, "points")
    box = _check_last(box, 7, "box")
    return _rotate_z(points - box[..., None, :3], -box[..., None, 6])


def box_to_world(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(..., P, 3) points in the box's canonical frame -> the frame the box is given in."""
    points = _check_last(points, 3, "points")
    box = _check_last(box, 7, "box")
    return _rotate_z(points, box[..., None, 6]) + box[..., None, :3]


def points_in_box(points: np.ndarray, box: np.ndarray, scale: float = 1.0, margin: float = 0.0) -> np.ndarray:
    """(..., P, 3) points, (..., 7) box -> (..., P) bool, True inside or on the box.

    The box's w, l, h are multiplied by ``scale``, then grown by ``margin`` metres on every side.
    Leading dimensions broadcast: points (P, 3) with boxes (N, 7) gives (N, P).
    """
    local = world_to_box(points, box)
    half_lwh = np.asarray(box)[..., None, [4, 3, 5]] * (scale / 2) + margin
    return np.all(np.abs(local) <= half_lwh, axis=-1)


def in_square(points: np.ndarray, centre_xy: np.ndarray, half_side: float) -> np.ndarray:
    """(N, C) points -> indices (ascending) of those with |x - cx| <= half_side and |y - cy| <= half_side.

    Compared in the points' own dtype. The x test runs on every point, the y test only on the strip
    it keeps: several times faster on a whole sweep than testing both columns of every point.
    """
    dtype = points.dtype.type
    half, cx, cy = dtype(half_side), dtype(centre_xy[0]), dtype(centre_xy[1])
    strip = np.flatnonzero(np.abs(points[:, 0] - cx) <= half)
    return strip[np.abs(points[strip, 1] - cy) <= half]


def count_in_box(points: np.ndarray, box: np.ndarray) -> int:
    """How many of (N, C) ``points`` (x, y, z first) lie inside (7,) ``box``; a square around the box
    (``in_square``) keeps the exact test off most of a sweep."""
    near = points[in_square(points, box[:2], float(np.hypot(box[3], box[4])) / 2 + 1e-3), :3]
    return int(points_in_box(near, np.asarray(box, np.float64)).sum())


def points_in_boxes(
    points: np.ndarray, boxes: np.ndarray, scale: float = 1.0, margin: float = 0.0
) -> np.ndarray:
    """(P, 3) points, (N, 7) boxes -> (N, P) bool; see ``points_in_box`` (same broadcasting)."""
    return points_in_box(points, boxes, scale=scale, margin=margin)


def rtm_between(box_a: np.ndarray, box_b: np.ndarray) -> np.ndarray:
    """(..., 7), (..., 7) -> (..., 4) RTM taking box_a to box_b (translation in box_a's frame)."""
    box_a = _check_last(box_a, 7, "box_a").astype(np.float64, copy=False)
    box_b = _check_last(box_b, 7, "box_b").astype(np.float64, copy=False)
    offset = _rotate_z(box_b[..., :3] - box_a[..., :3], -box_a[..., 6])
    return np.concatenate([offset, wrap_angle(box_b[..., 6] - box_a[..., 6])[..., None]], axis=-1)


def apply_rtm(box: np.ndarray, rtm: np.ndarray) -> np.ndarray:
    """(..., 7) box moved by (..., 4) RTM: centre += R(yaw) (dx, dy, dz); yaw += dtheta (wrapped)."""
    box = _check_last(box, 7, "box").astype(np.float64, copy=False)
    rtm = _check_last(rtm, 4, "rtm").astype(np.float64, copy=False)
    lead = np.broadcast_shapes(box.shape[:-1], rtm.shape[:-1])
    box, rtm = np.broadcast_to(box, (*lead, 7)), np.broadcast_to(rtm, (*lead, 4))
    centre = box[..., :3] + _rotate_z(rtm[..., :3], box[..., 6])
    yaw = wrap_angle(box[..., 6] + rtm[..., 3])
    return np.concatenate([centre, box[..., 3:6], yaw[..., None]], axis=-1)


def invert_rtm(rtm: np.ndarray) -> np.ndarray:
    """(..., 4) -> (..., 4) inverse: apply_rtm(apply_rtm(b, r), invert_rtm(r)) == b for every box b."""
    rtm = _check_last(rtm, 4, "rtm").astype(np.float64, copy=False)
    # Undoing r from the moved box means moving by -d expressed in the moved box's frame.
    offset = -_rotate_z(rtm[..., :3], -rtm[..., 3])
    return np.concatenate([offset, -rtm[..., 3:4]], axis=-1)


def compose_rtm(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """(..., 4), (..., 4) -> (..., 4) RTM equal to applying ``first`` then ``second``."""
    first = _check_last(first, 4, "first").astype(np.float64, copy=False)
    second = _check_last(second, 4, "second").astype(np.float64, copy=False)
    offset = first[..., :3] + _rotate_z(second[..., :3], first[..., 3])
    return np.concatenate([offset, wrap_angle(first[..., 3] + second[..., 3])[..., None]], axis=-1)


def apply_rtm_to_points(points: np.ndarray, box: np.ndarray, rtm: np.ndarray) -> np.ndarray:
    """(..., P, 3) points moved rigidly with the box: T(box) T(rtm) T(box)^-1 p (M²-Track, App. A)."""
    return box_to_world(world_to_box(points, box), apply_rtm(box, rtm))


def box_aware_features(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(..., P, 3) points, (..., 7) box -> (..., P, 9) distances to the 8 corners then the centre."""
    points = _check_last(points, 3, "points")
    box = _check_last(box, 7, "box")
    anchors = np.concatenate([box_corners(box), box[..., None, :3]], axis=-2)  # (..., 9, 3)
    return np.linalg.norm(points[..., :, None, :] - anchors[..., None, :, :], axis=-1)
