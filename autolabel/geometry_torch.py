"""Box geometry in torch: the same functions as ``autolabel.geometry``, differentiable.

Box: ``(x, y, z, w, l, h, yaw)`` in the LiDAR frame (x forward, y left, z up, metres, radians).
Every function broadcasts over leading dimensions (points (B, P, 3) with boxes (B, 7), ...),
works on any device and dtype, and back-propagates through boxes, points and RTMs (SEMIM's
cycle loss goes through ``apply_rtm`` / ``rtm_between``). ``points_in_box`` returns bool and so
has no gradient. RTM: ``(dx, dy, dz, dtheta)``, translation in the reference box's frame.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "apply_rtm",
    "apply_rtm_to_points",
    "box_aware_features",
    "box_corners",
    "box_to_world",
    "center_distance",
    "compose_rtm",
    "invert_rtm",
    "points_in_box",
    "points_in_boxes",
    "rtm_between",
    "world_to_box",
    "wrap_angle",
]

# Bottom face then top face, each (+l/2, +w/2), (+l/2, -w/2), (-l/2, -w/2), (-l/2, +w/2);
# the same order as autolabel.geometry.CORNER_SIGNS.
_CORNER_SIGNS = (
    (1, 1, -1), (1, -1, -1), (-1, -1, -1), (-1, 1, -1),
    (1, 1, 1), (1, -1, 1), (-1, -1, 1), (-1, 1, 1),
)  # fmt: skip
_LWH = [4, 3, 5]  # box columns in box-axis order (x: length, y: width, z: height)


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Angles (any shape, radians) wrapped into [-pi, pi); the gradient is 1 almost everywhere."""
    wrapped = torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
    # remainder can round up to exactly 2*pi for inputs just below -pi; keep the interval half-open.
    return torch.where(wrapped >= math.pi, wrapped - 2 * math.pi, wrapped)


def _check_last(tensor: torch.Tensor, size: int, name: str) -> None:
    if tensor.dim() == 0 or tensor.shape[-1] != size:
        raise ValueError(f"{name} must have last dimension {size}, got shape {tuple(tensor.shape)}")


def _rotate_z(xyz: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Rotate (..., 3) vectors by yaw (broadcastable to xyz[..., 0]) about z."""
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    x, y = xyz[..., 0], xyz[..., 1]
    rotated_x, rotated_y = cos * x - sin * y, sin * x + cos * y
    return torch.stack([rotated_x, rotated_y, xyz[..., 2].expand_as(rotated_x)], dim=-1)


def box_corners(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 7) boxes -> (..., 8, 3) corners in the boxes' frame (order: see module constants)."""
    _check_last(boxes, 7, "boxes")
    signs = torch.tensor(_CORNER_SIGNS, dtype=boxes.dtype, device=boxes.device)
    local = signs * (boxes[..., None, _LWH] / 2)
    return _rotate_z(local, boxes[..., None, 6]) + boxes[..., None, :3]


def world_to_box(points: torch.Tensor, box: torch.Tensor) -> torch.Tensor:
    """(..., P, 3) points -> the box's canonical frame (centre at origin, heading +x, z up)."""
    _check_last(points, 3, "points")
    _check_last(box, 7, "box")
    return _rotate_z(points - box[..., None, :3], -box[..., None, 6])


def box_to_world(points: torch.Tensor, box: torch.Tensor) -> torch.Tensor:
    """(..., P, 3) points in the box's canonical frame -> the frame the box is given in."""
    _check_last(points, 3, "points")
    _check_last(box, 7, "box")
    return _rotate_z(points, box[..., None, 6]) + box[..., None, :3]


def points_in_box(
    points: torch.Tensor, box: torch.Tensor, scale: float = 1.0, margin: float = 0.0
) -> torch.Tensor:
    """(..., P, 3) points, (..., 7) box -> (..., P) bool, True inside or on the box.

    The box's w, l, h are multiplied by ``scale``, then grown by ``margin`` metres on every side.
    Leading dimensions broadcast: (B, P, 3) with (B, 7) gives (B, P); (P, 3) with (N, 7) gives (N, P).
    """
    local = world_to_box(points, box)
    half_lwh = box[..., None, _LWH] * (scale / 2) + margin
    return torch.all(local.abs() <= half_lwh, dim=-1)


def points_in_boxes(
    points: torch.Tensor, boxes: torch.Tensor, scale: float = 1.0, margin: float = 0.0
) -> torch.Tensor:
    """(B, P, 3) points, (B, 7) boxes -> (B, P) bool (or (P, 3), (N, 7) -> (N, P)); see points_in_box."""
    return points_in_box(points, boxes, scale=scale, margin=margin)


def rtm_between(box_a: torch.Tensor, box_b: torch.Tensor) -> torch.Tensor:
    """(..., 7), (..., 7) -> (..., 4) RTM taking box_a to box_b (translation in box_a's frame)."""
    _check_last(box_a, 7, "box_a")
    _check_last(box_b, 7, "box_b")
    offset = _rotate_z(box_b[..., :3] - box_a[..., :3], -box_a[..., 6])
    return torch.cat([offset, wrap_angle(box_b[..., 6] - box_a[..., 6])[..., None]], dim=-1)


def apply_rtm(box: torch.Tensor, rtm: torch.Tensor) -> torch.Tensor:
    """(..., 7) box moved by (..., 4) RTM: centre += R(yaw) (dx, dy, dz); yaw += dtheta (wrapped)."""
    _check_last(box, 7, "box")
    _check_last(rtm, 4, "rtm")
    lead = torch.broadcast_shapes(box.shape[:-1], rtm.shape[:-1])
    box, rtm = box.expand(*lead, 7), rtm.expand(*lead, 4)
    centre = box[..., :3] + _rotate_z(rtm[..., :3], box[..., 6])
    yaw = wrap_angle(box[..., 6] + rtm[..., 3])
    return torch.cat([centre, box[..., 3:6], yaw[..., None]], dim=-1)


def invert_rtm(rtm: torch.Tensor) -> torch.Tensor:
    """(..., 4) -> (..., 4) inverse: apply_rtm(apply_rtm(b, r), invert_rtm(r)) == b for every box b."""
    _check_last(rtm, 4, "rtm")
    # Undoing r from the moved box means moving by -d expressed in the moved box's frame.
    offset = -_rotate_z(rtm[..., :3], -rtm[..., 3])
    return torch.cat([offset, -rtm[..., 3:4]], dim=-1)


def compose_rtm(first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
    """(..., 4), (..., 4) -> (..., 4) RTM equal to applying ``first`` then ``second``."""
    _check_last(first, 4, "first")
    _check_last(second, 4, "second")
    offset = first[..., :3] + _rotate_z(second[..., :3], first[..., 3])
    return torch.cat([offset, wrap_angle(first[..., 3] + second[..., 3])[..., None]], dim=-1)


def apply_rtm_to_points(points: torch.Tensor, box: torch.Tensor, rtm: torch.Tensor) -> torch.Tensor:
    """(..., P, 3) points moved rigidly with the box: T(box) T(rtm) T(box)^-1 p (M²-Track, App. A)."""
    return box_to_world(world_to_box(points, box), apply_rtm(box, rtm))


def box_aware_features(points: torch.Tensor, box: torch.Tensor) -> torch.Tensor:
    """(..., P, 3) points, (..., 7) box -> (..., P, 9) distances to the 8 corners then the centre."""
    _check_last(points, 3, "points")
    _check_last(box, 7, "box")
    anchors = torch.cat([box_corners(box), box[..., None, :3]], dim=-2)  # (..., 9, 3)
    offsets = points[..., :, None, :] - anchors[..., None, :, :]
    # sqrt of a clamped square sum: torch.norm's gradient is NaN where a point sits on a corner.
    return torch.sqrt(offsets.square().sum(dim=-1).clamp_min(1e-12))


def center_distance(boxes_a: torch.Tensor, boxes_b: torch.Tensor) -> torch.Tensor:
    """(..., 7), (..., 7) -> (...,) Euclidean distance (m) between the 3D centres."""
    return torch.linalg.vector_norm(boxes_a[..., :3] - boxes_b[..., :3], dim=-1)
