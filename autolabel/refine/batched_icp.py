"""Yaw-restricted ICP for many objects at once, and the crops it runs on: torch tensor ops only.

The offline labeller registers each track's template (its points gathered from earlier frames,
in its box's canonical frame) onto the current sweep around a prior box. Every track of a
sequence, and every prior of each track, is one row of the batch: the nearest neighbours of all
rows come from one batched distance matrix and the 4-DOF fit (yaw about z, x, y, z) of every row
from one closed-form weighted Procrustes solve, so a step costs a few tensor ops whatever the
number of tracks. ``autolabel.baselines.register_yaw_icp`` does the same fit one pair at a time
with open3d's correspondences (the ICP baseline).

Frames: a box's canonical frame has its centre at the origin, heading +x, z up, metres. The
fitted transform maps template points onto target points, both in the prior box's canonical
frame, so it is the RTM that moves the prior box onto the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from autolabel.errors import ConfigError
from autolabel.geometry_torch import world_to_box


@dataclass(frozen=True)
class BatchedIcpConfig:
    """Correspondence thresholds (m), coarse to fine, and the fixed iterations spent at each.

    A fixed count (no early stop) keeps every row of the batch in step; the coarse thresholds
    pull a prior that is off by up to about a metre onto the object, the fine ones fit it.
    max_yaw_step_rad: the largest yaw change a registration may make (a car turns at most a few
    degrees between 10 Hz sweeps; a larger fitted turn is a symmetric surface sliding round).
    turn_below_m: stages with thresholds above this fit the translation only.
    spacing_factor: no threshold of a row is below this times its target's median point spacing.
    normal_neighbours: target points around each one whose plane gives its normal.
    point_weight: weight of the point-to-point term beside the point-to-plane one (``_plane_step``).
    """

    thresholds: tuple[float, ...] = (2.0, 1.0, 0.5, 0.25, 0.12)
    iterations: int = 3
    max_yaw_step_rad: float = 0.2
    turn_below_m: float = 0.5
    spacing_factor: float = 1.5
    normal_neighbours: int = 6
    point_weight: float = 0.1

    def __post_init__(self) -> None:
        if not self.thresholds or any(t <= 0 for t in self.thresholds) or self.iterations < 1:
            raise ConfigError(f"BatchedIcpConfig needs positive thresholds and iterations >= 1, got {self}")


@dataclass(frozen=True)
class IcpFit:
    """Per row: rtm (B, 4) (dx, dy, dz, dyaw) in the prior box's frame; fitness (B,) the weighted
    share of template points matched within the finest threshold; matched (B,) their count."""

    rtm: torch.Tensor
    fitness: torch.Tensor
    matched: torch.Tensor


def crop_around_boxes(
    points: torch.Tensor,
    boxes: torch.Tensor,
    margin: float | torch.Tensor,
    ground_clearance: float,
    capacity: int,
    seed: int = 0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Points of one sweep near each box, in that box's canonical frame, ground cut.

    points: (N, C >= 3) float32 sweep (LiDAR frame); boxes: (B, 7) float64 (LiDAR frame).
    margin: metres the box grows on every side but the bottom, one for all or (B,) per box;
    points lower than ``ground_clearance`` above the box's bottom are the ground and dropped.
    Returns (B, capacity, 3) float32 canonical coordinates (0 where padded) and (B, capacity)
    bool valid; a box with more points than ``capacity`` keeps a random subset (seeded by ``seed``;
    the same points and order whatever the other boxes of the batch).
    """
    batch = boxes.shape[0]
    out = torch.zeros(batch, capacity, 3, dtype=torch.float32, device=boxes.device)
    valid = torch.zeros(batch, capacity, dtype=torch.bool, device=boxes.device)
    if batch == 0 or len(points) == 0:
        return out, valid
    xyz = points[:, :3].to(boxes.device)
    half = boxes[:, [4, 3, 5]] / 2  # l, w, h halves along the box's x, y, z
    grow = torch.as_tensor(margin, dtype=torch.float64, device=boxes.device).expand(batch)[:, None]  # (B, 1)
    # The slabs run in the sweep's own float32 (the 1 mm of slack covers its rounding): only the few
    # thousand (point, box) candidates they keep are taken to float64 for the exact test.
    reach = (torch.linalg.vector_norm(half[:, :2] + grow, dim=1) + 1e-3).to(xyz.dtype)
    centre = boxes[:, :2].to(xyz.dtype)
    point_index, box_index = ((xyz[:, 0:1] - centre[:, 0]).abs() <= reach).nonzero(as_tuple=True)
    near_y = (xyz[point_index, 1] - centre[box_index, 1]).abs() <= reach[box_index]
    point_index, box_index = point_index[near_y], box_index[near_y]
    candidates = xyz[point_index].to(torch.float64).unsqueeze(1)
    local = world_to_box(candidates, boxes[box_index]).squeeze(1)  # (K, 3)
    grown = half[box_index] + grow[box_index]
    keep = (local[:, 0].abs() <= grown[:, 0]) & (local[:, 1].abs() <= grown[:, 1])
    keep &= (local[:, 2] <= grown[:, 2]) & (local[:, 2] > -half[box_index, 2] + ground_clearance)
    local, point_index, box_index = local[keep], point_index[keep], box_index[keep]
    if len(box_index) == 0:
        return out, valid
    # Random subset per box: sort by (box, random key) and keep the first ``capacity`` of each. The
    # key is the point's rank in one seeded permutation of the whole sweep, not a draw per candidate:
    # a box's subset then depends on its own points alone, never on which other boxes share the batch
    # (a track's labels must not change with the tracks labelled beside it); distinct keys, no ties.
    generator = torch.Generator().manual_seed(seed)
    key = torch.randperm(len(xyz), generator=generator).to(box_index.device)[point_index]
    order = torch.argsort(box_index * len(xyz) + key)
    box_sorted = box_index[order]
    counts = torch.bincount(box_sorted, minlength=batch)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(len(order), device=boxes.device) - starts[box_sorted]
    take = rank < capacity
    out[box_sorted[take], rank[take]] = local[order[take]].to(torch.float32)
    valid[box_sorted[take], rank[take]] = True
    return out, valid


def yaw_icp(
    source: torch.Tensor,
    source_weight: torch.Tensor,
    target: torch.Tensor,
    target_valid: torch.Tensor,
    config: BatchedIcpConfig,
) -> IcpFit:
    """Fit target ~= R_z(yaw) source + t for every row, starting from the identity.

    source: (B, S, 3) template points, source_weight: (B, S) >= 0 (0: padding);
    target: (B, T, 3) sweep points, target_valid: (B, T) bool; both in the prior box's frame.
    A row with no valid target keeps the identity and fitness 0.
    """
    batch, dtype = source.shape[0], torch.float64
    src = source.to(dtype)
    tgt = target.to(dtype)
    weight = source_weight.to(dtype)
    yaw = torch.zeros(batch, dtype=dtype, device=source.device)
    shift = torch.zeros(batch, 3, dtype=dtype, device=source.device)
    # Squared distances as |a|^2 + |b|^2 - 2 a.b in float32 (one batched matmul, the hot spot);
    # padded targets get a huge |b|^2 so they are never the nearest.
    tgt32 = target.to(torch.float32)
    tgt_sq = tgt32.square().sum(dim=-1) + torch.where(target_valid, 0.0, 1e12)  # (B, T)
    total = weight.sum(dim=1).clamp_min(1e-9)
    inlier = torch.zeros_like(weight, dtype=torch.bool)
    # A sparse object's points lie farther apart than the finest threshold: no threshold goes
    # below ``spacing_factor`` times the target's own point spacing, so a far car that is
    # perfectly aligned still matches most of its template.
    spacing, normals = surface_geometry(tgt32, target_valid, config.normal_neighbours)
    floor = config.spacing_factor * spacing  # (B,)
    for stage in config.thresholds:
        threshold = torch.clamp(floor, min=stage)
        for _ in range(config.iterations):
            moved = _transform(src, yaw, shift)
            square = torch.baddbmm(tgt_sq[:, None, :], moved.to(torch.float32), tgt32.transpose(1, 2), alpha=-2.0)
            nearest, index = square.min(dim=2)  # (B, S): the nearest target of each template point
            nearest = nearest + moved.to(torch.float32).square().sum(dim=-1)
            inlier = (nearest <= threshold[:, None] ** 2) & (weight > 0)
            gather = index.unsqueeze(-1).expand(-1, -1, 3)
            matched = torch.gather(tgt, 1, gather)
            normal = torch.gather(normals, 1, gather).to(dtype)
            # Coarse stages move the template only: a far-off prior would otherwise turn it the wrong way.
            free_yaw = stage <= config.turn_below_m
            turn, step = _plane_step(moved, matched, normal, weight * inlier, config.point_weight, free_yaw)
            yaw = (yaw + turn).clamp(-config.max_yaw_step_rad, config.max_yaw_step_rad)
            shift = _transform(shift[:, None], turn, step)[:, 0]
    fitness = (weight * inlier).sum(dim=1) / total
    rtm = torch.cat([shift, yaw[:, None]], dim=1)
    return IcpFit(rtm=rtm, fitness=fitness, matched=inlier.sum(dim=1))


def surface_geometry(points: torch.Tensor, valid: torch.Tensor, neighbours: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, T, 3) points, (B, T) valid -> ((B,) median spacing (m), (B, T, 3) unit normals).

    Spacing: the median distance from a valid point to its nearest other one (0 for rows with
    fewer than two). Normal: the direction of least spread of a point and its ``neighbours``
    nearest others (a local plane fit); where too few neighbours exist it is still a unit vector.
    """
    count = points.shape[1]
    k = min(neighbours, count - 1)
    square = torch.cdist(points, points).square()
    blocked = ~valid[:, None, :] | torch.eye(count, dtype=torch.bool, device=points.device)
    square = square.masked_fill(blocked, float("inf"))
    if k < 1:
        up = torch.zeros_like(points)
        up[..., 2] = 1.0
        return torch.zeros(points.shape[0], dtype=points.dtype, device=points.device), up
    distance, index = square.topk(k, dim=2, largest=False)  # (B, T, k)
    nearest = torch.where(valid & torch.isfinite(distance[..., 0]), distance[..., 0].sqrt(), torch.nan)
    spacing = torch.nan_to_num(torch.nanmedian(nearest, dim=1).values, nan=0.0)
    near = torch.gather(points[:, None].expand(-1, count, -1, -1), 2, index[..., None].expand(-1, -1, -1, 3))
    member = torch.isfinite(distance).to(points.dtype)[..., None]  # (B, T, k, 1)
    group = torch.cat([points[:, :, None], near], dim=2)  # (B, T, k + 1, 3): the point and its neighbours
    mass = torch.cat([torch.ones_like(member[:, :, :1]), member], dim=2)
    centre = (mass * group).sum(dim=2, keepdim=True) / mass.sum(dim=2, keepdim=True)
    spread = mass * (group - centre)
    covariance = spread.transpose(-1, -2) @ (group - centre) + 1e-9 * torch.eye(3, device=points.device)
    _, vectors = torch.linalg.eigh(covariance)
    return spacing, vectors[..., 0]


def _transform(points: torch.Tensor, yaw: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """(B, S, 3) rotated by (B,) yaw about z, then shifted by (B, 3)."""
    cos, sin = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    x = cos * points[..., 0] - sin * points[..., 1]
    y = sin * points[..., 0] + cos * points[..., 1]
    return torch.stack([x, y, points[..., 2]], dim=-1) + shift[:, None, :]


def _plane_step(
    moved: torch.Tensor,
    matched: torch.Tensor,
    normal: torch.Tensor,
    weight: torch.Tensor,
    point_weight: float,
    free_yaw: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One Gauss-Newton step of the 4-DOF fit -> ((B,) yaw increment, (B, 3) translation increment).

    Minimises sum w [((p + dθ J p + dt - q) . n)^2 + point_weight |p + dθ J p + dt - q|^2] over the
    matched pairs, J p = (-p_y, p_x, 0) (a small turn about z): the point-to-plane term slides a
    template along a flat side in one step where point-to-point ICP creeps, and the small
    point-to-point term pins the directions that no visible plane constrains. Rows with under
    3 matches do not move. free_yaw False: the yaw increment is held at 0 (translation only).
    """
    spin = torch.stack([-moved[..., 1], moved[..., 0], torch.zeros_like(moved[..., 0])], dim=-1)  # J p
    if not free_yaw:
        spin = torch.zeros_like(spin)  # no gradient in dθ: the damping alone holds it at 0
    offset = moved - matched  # (B, S, 3)
    plane = torch.cat([(normal * spin).sum(-1, keepdim=True), normal], dim=-1)  # (B, S, 4)
    plane_residual = (offset * normal).sum(-1)  # (B, S)
    hessian = torch.einsum("bs,bsi,bsj->bij", weight, plane, plane)
    gradient = torch.einsum("bs,bsi,bs->bi", weight, plane, plane_residual)
    # The point-to-point rows: d/d(dθ, dx, dy, dz) of the x, y, z residuals are (J p_x, 1, 0, 0), ...
    eye = torch.eye(3, dtype=moved.dtype, device=moved.device)
    point = torch.cat([spin[..., None], eye.expand(*spin.shape[:2], 3, 3)], dim=-1)  # (B, S, 3, 4)
    hessian = hessian + point_weight * torch.einsum("bs,bski,bskj->bij", weight, point, point)
    gradient = gradient + point_weight * torch.einsum("bs,bski,bsk->bi", weight, point, offset)
    mass = weight.sum(dim=1)
    damping = 1e-6 + 1e-4 * mass  # keeps the solve defined where nothing matched
    hessian = hessian + damping[:, None, None] * torch.eye(4, dtype=moved.dtype, device=moved.device)
    delta = -torch.linalg.solve(hessian, gradient)  # (B, 4)
    delta = torch.where(((weight > 0).sum(dim=1) >= 3)[:, None], delta, 0.0)
    return delta[:, 0], delta[:, 1:]



