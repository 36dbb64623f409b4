"""SEMIM's self-supervised cycle-consistent loss (M²-Track eq. loss_cycle).

Track a box B_t from frame t to frame t' and back again; the box that comes back, B^_t,
should be B_t:

    L_cycle = L_box(B_t, B^_t),  B^_t = F(P_t, P_t', F(P_t', P_t, B_t)),
    L_box = huber([x, y, z, sin yaw], [x^, y^, z^, sin yaw^]).

The size is not penalised (the tracker keeps it). The loss is differentiable end to end: the
backward search region is selected around the (detached) forward box with a hard,
non-differentiable mask, but its points are then re-expressed in the canonical frame of the
forward box *with* its gradient (geometry_torch transforms), so the tracker's parameters get
gradient through both passes, also through where the forward pass put the box.

In training, the backward pass runs with BatchNorm on its running statistics
(``batch_norm_frozen``): the cycle samples of a batch are few, and BatchNorm over two or three
of them makes the cycle's gradient explode (measured: a global norm of 1.6e7 with 2 samples,
1.2e4 with 4, 51 with 32; 30-60 with frozen statistics at any count). The forward half can be
the training pass's own prediction for those samples (``forward_pose``), made on the whole batch.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

from autolabel.geometry_torch import apply_rtm, box_aware_features, box_to_world, world_to_box
from autolabel.model.inputs import ModelInputs, TrackerOutput
from autolabel.search_region import SearchRegionConfig, build_model_inputs

Network = Callable[[ModelInputs], TrackerOutput]


def cycle_box_loss(
    start_boxes: torch.Tensor,
    back_tracked: torch.Tensor,
    delta: float = 1.0,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """(B, 7) boxes (or (B, 4) poses, yaw last), same frame -> scalar L_box, differentiable.

    Huber (``delta`` in metres / unit sine) of (x, y, z, sin yaw), averaged over the 4 terms,
    then ``sum_i w_i L_i / B`` with ``weight`` (B,) (1 when None), like TrackingCriterion.
    """
    if start_boxes.shape != back_tracked.shape or start_boxes.shape[-1] not in (4, 7):
        raise ValueError(
            f"start_boxes and back_tracked must both be (B, 7) or (B, 4), got "
            f"{tuple(start_boxes.shape)} and {tuple(back_tracked.shape)}"
        )

    def terms(boxes: torch.Tensor) -> torch.Tensor:
        return torch.cat([boxes[..., :3], torch.sin(boxes[..., -1:])], dim=-1)

    per_sample = F.huber_loss(terms(back_tracked), terms(start_boxes), reduction="none", delta=delta).mean(-1)
    if weight is None:
        return per_sample.mean()
    return (per_sample * weight.to(per_sample.dtype)).sum() / per_sample.numel()


@dataclass
class CycleResult:
    """One forward-backward cycle, boxes in the sweeps' frame.

    loss: scalar L_cycle; forward_boxes: (B, 7) float64 B_t' (with gradient); back_tracked: (B, 7) B^_t.
    """

    loss: torch.Tensor
    forward_boxes: torch.Tensor
    back_tracked: torch.Tensor


def reexpress_inputs(inputs: ModelInputs, region_boxes: torch.Tensor, boxes: torch.Tensor) -> ModelInputs:
    """Inputs cut around ``region_boxes`` (B, 7), moved into the frame of ``boxes`` (B, 7) with gradient.

    The two are equal in value (region_boxes is boxes detached), so the points keep their
    values; only their gradient w.r.t. ``boxes`` is new. The frame t-1 box-aware features
    follow the moved points; the prior (a membership test) has no gradient and is kept.
    """
    world = box_to_world(inputs.points.to(torch.float64), region_boxes.to(torch.float64))
    points = world_to_box(world, boxes.to(torch.float64)).to(inputs.points.dtype)
    points = torch.where(inputs.valid.unsqueeze(-1), points, torch.zeros_like(points))
    n_prev = inputs.n_prev
    canonical_ref = torch.cat(
        [torch.zeros_like(boxes[:, :3]), boxes[:, 3:6], torch.zeros_like(boxes[:, 6:])], dim=1
    ).to(points.dtype)
    valid_prev = inputs.valid[:, :n_prev].unsqueeze(-1).to(points.dtype)
    box_aware_prev = box_aware_features(points[:, :n_prev], canonical_ref) * valid_prev
    box_aware = torch.cat([box_aware_prev, inputs.box_aware[:, n_prev:]], dim=1)
    return replace(inputs, points=points, box_aware=box_aware)


@contextmanager
def batch_norm_frozen(network: nn.Module) -> Iterator[None]:
    """Within the block every BatchNorm of ``network`` normalises with (and keeps) its running statistics.

    Gradients still flow through it (a fixed affine map); the rest of the network keeps its mode.
    """
    norms = [m for m in network.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.training]
    for module in norms:
        module.train(False)
    try:
        yield
    finally:
        for module in norms:
            module.train(True)


def cycle_consistency(
    network: Network,
    start_points: Sequence[torch.Tensor],
    other_points: Sequence[torch.Tensor],
    start_boxes: torch.Tensor,
    search: SearchRegionConfig | None = None,
    generator: torch.Generator | None = None,
    delta: float = 1.0,
    weight: torch.Tensor | None = None,
    forward_pose: torch.Tensor | None = None,
) -> CycleResult:
    """Forward-then-backward tracking of B start boxes and the cycle loss between start and return.

    start_points / other_points: B sweeps (N_i, C >= 3) of frames t and t' (LiDAR frame, one
    frame for both, metres); start_boxes: (B, 7) B_t in that frame, not differentiated.
    network: ModelInputs -> TrackerOutput; ``output.box`` is the (x, y, z, yaw) pose in the
    reference box's canonical frame. Runs on start_boxes' device.
    forward_pose: (B, 4) the network's forward prediction from start_boxes, with its gradient,
    when the caller already has it (the training pass); None: this function runs that pass.
    """
    start = start_boxes.detach().to(torch.float64)
    if forward_pose is None:
        forward_inputs = build_model_inputs(start_points, other_points, start, search, generator)
        forward_pose = network(forward_inputs).box
    elif forward_pose.shape != (start.shape[0], 4):
        raise ValueError(f"forward_pose must be ({start.shape[0]}, 4), got {tuple(forward_pose.shape)}")
    forward_boxes = apply_rtm(start, forward_pose.to(torch.float64))

    region = forward_boxes.detach()
    backward_inputs = build_model_inputs(other_points, start_points, region, search, generator)
    backward_inputs = reexpress_inputs(backward_inputs, region, forward_boxes)
    backward_pose = network(backward_inputs).box
    back_tracked = apply_rtm(forward_boxes, backward_pose.to(torch.float64))
    loss = cycle_box_loss(start, back_tracked, delta=delta, weight=weight)
    return CycleResult(loss=loss, forward_boxes=forward_boxes, back_tracked=back_tracked)
