"""The tensors that go into and come out of the trackers, shared by training and tracking.

Every coordinate is in the canonical frame of the *reference box* (the previous box fed
to the network, perturbed at training time): its centre is the origin, its heading is +x,
z up, metres. The reference box in that frame is therefore (0, 0, 0, w, l, h, 0), and a
pose (x, y, z, yaw) predicted by a network is a box of the reference box's size.

Points: the first ``n_prev`` of the P points come from frame t-1 (time channel 0),
the remaining ``n_cur`` from frame t (time channel ``TIME_CURRENT``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

TIME_PREVIOUS = 0.0
TIME_CURRENT = 0.1  # seconds between sweeps at 10 Hz; the value only sets the channel's scale


@dataclass
class ModelInputs:
    """A batch of B frame pairs.

    points: (B, P, 3) float32 x, y, z in the reference box's canonical frame.
    time: (B, P) float32, TIME_PREVIOUS for frame t-1 points, TIME_CURRENT for frame t points.
    prior: (B, P) float32 prior targetness: 1 inside the reference box (frame t-1), 0 outside, 0.5 for frame t.
    box_aware: (B, P, 9) float32 distances to the reference box's 8 corners and centre (frame t-1), 0 for frame t.
    box_size: (B, 3) float32 (w, l, h) of the reference box, metres.
    valid: (B, P) bool, False where the search region held no point and the slot is padding.
    n_prev: number of frame t-1 points per sample (the same for the whole batch).
    """

    points: torch.Tensor
    time: torch.Tensor
    prior: torch.Tensor
    box_aware: torch.Tensor
    box_size: torch.Tensor
    valid: torch.Tensor
    n_prev: int

    def features(self) -> torch.Tensor:
        """(B, P, 14) per-point input channels: x, y, z, t, prior, 9 box-aware distances."""
        return torch.cat(
            [self.points, self.time.unsqueeze(-1), self.prior.unsqueeze(-1), self.box_aware], dim=-1
        )

    def to(self, device: torch.device | str) -> ModelInputs:
        moved = {f.name: getattr(self, f.name) for f in fields(self)}
        for name, value in moved.items():
            if isinstance(value, torch.Tensor):
                moved[name] = value.to(device, non_blocking=True)
        return ModelInputs(**moved)


@dataclass
class TrainingTargets:
    """Supervision for a batch, from ground-truth (or pseudo) boxes, in the reference box's frame.

    seg_label: (B, P) int64, 1 for points inside the ground-truth box of their own frame.
    box_aware: (B, P, 9) float32 distances to the corners and centre of that ground-truth box.
    prev_pose: (B, 4) float32 ground-truth (x, y, z, yaw) of the target at t-1 (the refinement target).
    cur_pose: (B, 4) float32 ground-truth (x, y, z, yaw) at t (the stage I / II box target).
    motion_rtm: (B, 4) float32 RTM from the t-1 ground truth to the t ground truth.
    dynamic: (B,) int64, 1 when the centre moved more than the dynamic threshold (0.15 m).
    weight: (B,) float32 per-sample loss weight (1 for labelled, lambda for pseudo-labelled pairs).
    """

    seg_label: torch.Tensor
    box_aware: torch.Tensor
    prev_pose: torch.Tensor
    cur_pose: torch.Tensor
    motion_rtm: torch.Tensor
    dynamic: torch.Tensor
    weight: torch.Tensor

    def to(self, device: torch.device | str) -> TrainingTargets:
        return TrainingTargets(
            **{f.name: getattr(self, f.name).to(device, non_blocking=True) for f in fields(self)}
        )


@dataclass
class TrackerOutput:
    """What a tracker network predicts for a batch, poses in the reference box's frame.

    box: (B, 4) final (x, y, z, yaw) at frame t (stage II for M²-Track, the RTM-moved box for M-Vanilla).
    seg_logits: (B, P, 2) or None (M-Vanilla has no segmentation).
    box_aware: (B, P, 9) predicted box-aware features or None.
    motion_rtm: (B, 4) RTM between t-1 and t.
    motion_logits: (B, 2) static/dynamic logits or None.
    prev_pose: (B, 4) refined t-1 pose or None.
    coarse_pose: (B, 4) stage I pose at t or None.
    """

    box: torch.Tensor
    motion_rtm: torch.Tensor
    seg_logits: torch.Tensor | None = None
    box_aware: torch.Tensor | None = None
    motion_logits: torch.Tensor | None = None
    prev_pose: torch.Tensor | None = None
    coarse_pose: torch.Tensor | None = None
