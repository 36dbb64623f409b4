"""One pass of the offline labeller through a sequence, every track advancing together.

Per frame t and track (boxes in the LiDAR frame, metres, radians):

1. priors: the previous box moved at the track's constant velocity, the previous box itself
   (a stop), and, when a motion model is given, the learned tracker's proposal from frame t-1;
2. each prior is refined by registering the track's template onto frame t's points around it
   (``batched_icp.yaw_icp``; every prior of every track is one row of one batch);
3. the refinement matching the most of the template wins; when none matches at least
   ``min_fitness`` of it, the constant-velocity prior is kept with a low confidence;
4. the template is a ring of the object's points from its first box and its last
   ``template_frames`` confident frames, in the box's canonical frame, each weighted by the
   confidence of the frame it came from.

The velocity (per frame, in the LiDAR frame) is an exponential average of accepted moves. The
same pass runs backward over the time-reversed sequence (``offline_labeller``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch
from tqdm import tqdm

from autolabel.errors import ConfigError
from autolabel.geometry_torch import apply_rtm, wrap_angle
from autolabel.refine.batched_icp import BatchedIcpConfig, crop_around_boxes, yaw_icp
from autolabel.tracking import ProposalBatch, Tracker

PriorName = Literal["velocity", "stop", "model"]
PRIORS: tuple[str, ...] = ("velocity", "stop", "model")


@dataclass(frozen=True)
class PassConfig:
    """How one pass registers and remembers.

    template_margin / search_margin: metres a box grows to gather the template / a prior grows to
        gather frame t's points. first_search_margin: the same for a track whose velocity is not
        known yet (its first step): an oncoming car moves 2 m a sweep relative to a moving sensor.
    ground_clearance: points lower than this above a box's bottom are the ground.
    template_points / target_points: points per template / per crop.
    template_frames: recent confident frames the template keeps besides the first box (3 beat 8 on
        a third of the simulated validation tracks, 34.7 against 32.5 Success: the visible side turns).
    min_fitness: the share of the template a registration must match to be accepted.
    template_fitness: the share a frame needs to join the template (a stricter bar: a wrong
        frame in the template drags every later registration). Chosen on the simulated
        validation set (seed 303, 97 tracks, never the test set): search margin 0.7 m and
        fitness bars 0.2 / 0.4 gave 39.9 / 49.0 Success / Precision, 1.0 m and 0.3 / 0.5 36.9 / 44.0.
    velocity_smoothing: weight of the newest accepted move in the velocity average.
    count_scale: points at which the confidence's point-count factor reaches 1 - 1/e.
    priors: the motion priors registered from: "velocity" (constant velocity), "stop" (the
        previous box) and "model" (the motion model's proposal, when one is given). "stop" adds
        nothing to constant velocity on the simulated validation set (seed 303: 31.0 / 38.6
        with it, 32.5 / 39.2 without) at 1.5 times the cost.
    """

    icp: BatchedIcpConfig = field(default_factory=BatchedIcpConfig)
    template_margin: float = 0.15
    search_margin: float = 0.7
    first_search_margin: float = 2.5
    ground_clearance: float = 0.2
    template_points: int = 198
    target_points: int = 256
    template_frames: int = 3
    min_fitness: float = 0.2
    template_fitness: float = 0.4
    velocity_smoothing: float = 0.5
    count_scale: float = 10.0
    priors: tuple[PriorName, ...] = ("velocity", "model")

    def __post_init__(self) -> None:
        if not self.priors or any(p not in PRIORS for p in self.priors):
            raise ConfigError(f"PassConfig.priors: expected a non-empty subset of {PRIORS}, got {self.priors}")
        if self.template_frames < 1 or self.template_points < self.template_frames + 1:
            raise ConfigError(f"PassConfig needs template_frames >= 1 and enough template_points, got {self}")
        if not 0 < self.velocity_smoothing <= 1 or not 0 <= self.min_fitness <= 1:
            raise ConfigError(f"PassConfig: velocity_smoothing in (0, 1], min_fitness in [0, 1], got {self}")


@dataclass
class PassStart:
    """Where a pass starts, per track (B tracks of one sequence, frames of that sequence).

    first_frame / last_frame: (B,) int frames, first <= last. first_box: (B, 7) float64.
    velocity: (B, 4) (dx, dy, dz, dyaw) per frame, or None for zero.
    template / template_weight: (B, K + 1, S, 3) float32 and (B, K + 1, S) ring buffers to start
        from (a backward pass takes the forward pass's), or None to gather them from first_box.
    """

    first_frame: np.ndarray
    last_frame: np.ndarray
    first_box: torch.Tensor
    velocity: torch.Tensor | None = None
    template: torch.Tensor | None = None
    template_weight: torch.Tensor | None = None


@dataclass
class PassResult:
    """Per track, over frames first..last: boxes (T_i, 7), confidence (T_i,), fitness (T_i,);
    and the final state (velocity (B, 4), template ring) for a pass that continues from it."""

    boxes: list[np.ndarray]
    confidence: list[np.ndarray]
    fitness: list[np.ndarray]
    velocity: torch.Tensor
    template: torch.Tensor
    template_weight: torch.Tensor


SweepAt = Callable[[int], "torch.Tensor | None"]
"""Frame number -> its sweep (N, C) float32 tensor (LiDAR frame), None when missing or empty."""


def run_pass(frames: SweepAt, start: PassStart, motion: Tracker | None, config: PassConfig,
             progress: str | None = None) -> PassResult:  # fmt: skip
    """Follow B tracks from their first to their last frame; ``frames`` gives each sweep (cache it).

    progress: a progress bar's label on stderr, or None for no bar.
    """
    batch = len(start.first_frame)
    slots = config.template_frames + 1
    per_slot = config.template_points // slots
    boxes = start.first_box.to(torch.float64).clone()
    velocity = torch.zeros(batch, 4, dtype=torch.float64) if start.velocity is None else start.velocity.clone()
    if start.template is None or start.template_weight is None:
        template = torch.zeros(batch, slots, per_slot, 3)
        template_weight = torch.zeros(batch, slots, per_slot)
        for frame in np.unique(start.first_frame):
            rows = torch.from_numpy(np.flatnonzero(start.first_frame == frame))
            sweep = frames(int(frame))
            if sweep is not None:
                crop, valid = crop_around_boxes(sweep, boxes[rows], config.template_margin,
                                                config.ground_clearance, per_slot, seed=int(frame))  # fmt: skip
                template[rows, 0], template_weight[rows, 0] = crop, valid.float()
    else:
        template, template_weight = start.template.clone(), start.template_weight.clone()
    filled = torch.ones(batch, dtype=torch.int64)  # next ring slot to write (slot 0: the first box)
    moving = torch.zeros(batch, dtype=torch.bool) if start.velocity is None else torch.ones(batch, dtype=torch.bool)
    history: list[list[tuple[np.ndarray, float, float]]] = [
        [(boxes[i].numpy().copy(), 1.0, 1.0)] for i in range(batch)
    ]
    steps = range(int(start.first_frame.min()) + 1, int(start.last_frame.max()) + 1)
    for t in tqdm(steps, desc=progress, unit="frame", disable=progress is None, leave=False):
        active = torch.from_numpy(np.flatnonzero((start.first_frame < t) & (start.last_frame >= t)))
        if len(active) == 0:
            continue
        previous = boxes[active]
        constant_velocity = _moved(previous, velocity[active])
        sweep, last_sweep = frames(t), frames(t - 1)
        if sweep is None:
            boxes[active] = constant_velocity
            for i, box in zip(active.tolist(), constant_velocity, strict=True):
                history[i].append((box.numpy().copy(), 0.0, 0.0))
            continue
        priors = _priors(motion, last_sweep, sweep, previous, constant_velocity, config.priors)
        margin = torch.where(moving[active], config.search_margin, config.first_search_margin)
        chosen, fitness, matched = _register(sweep, priors, template[active], template_weight[active], margin, config)
        accept = fitness >= config.min_fitness
        moving[active] |= accept
        new_boxes = torch.where(accept[:, None], chosen, constant_velocity)
        confidence = fitness * (1 - torch.exp(-matched.double() / config.count_scale)) * accept
        move = torch.cat([new_boxes[:, :3] - previous[:, :3], wrap_angle(new_boxes[:, 6:] - previous[:, 6:])], 1)
        alpha = config.velocity_smoothing
        velocity[active] = torch.where(accept[:, None], alpha * move + (1 - alpha) * velocity[active],
                                       velocity[active])  # fmt: skip
        boxes[active] = new_boxes
        joins = active[fitness >= config.template_fitness]
        if len(joins):
            crop, valid = crop_around_boxes(sweep, boxes[joins], config.template_margin,
                                            config.ground_clearance, per_slot, seed=t)  # fmt: skip
            slot = filled[joins]
            template[joins, slot] = crop
            template_weight[joins, slot] = valid.float() * confidence[fitness >= config.template_fitness, None].float()
            filled[joins] = 1 + slot % config.template_frames
        for k, i in enumerate(active.tolist()):
            history[i].append((new_boxes[k].numpy().copy(), float(confidence[k]), float(fitness[k])))
    return PassResult(
        boxes=[np.stack([h[0] for h in rows]) for rows in history],
        confidence=[np.array([h[1] for h in rows]) for rows in history],
        fitness=[np.array([h[2] for h in rows]) for rows in history],
        velocity=velocity,
        template=template,
        template_weight=template_weight,
    )


def _priors(motion: Tracker | None, last_sweep: torch.Tensor | None, sweep: torch.Tensor, previous: torch.Tensor,
            constant_velocity: torch.Tensor, names: tuple[str, ...]) -> list[torch.Tensor]:  # fmt: skip
    """The (B, 7) prior boxes of ``names``, in order; "model" is skipped without a motion model or a
    previous sweep, and constant velocity stands in when nothing else is left."""
    priors = []
    for name in names:
        if name == "velocity":
            priors.append(constant_velocity)
        elif name == "stop":
            priors.append(previous)
        elif motion is not None and last_sweep is not None:
            batch = ProposalBatch([last_sweep] * len(previous), [sweep] * len(previous), previous)
            priors.append(motion.propose(batch).boxes.to(torch.float64).cpu())
    return priors or [constant_velocity]


def _moved(boxes: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """(B, 7) boxes moved by (B, 4) per-frame velocity (LiDAR-frame translation, yaw rate)."""
    moved = boxes.clone()
    moved[:, :3] += velocity[:, :3]
    moved[:, 6] = wrap_angle(boxes[:, 6] + velocity[:, 3])
    return moved


def _register(
    sweep: torch.Tensor,
    priors: list[torch.Tensor],
    template: torch.Tensor,
    template_weight: torch.Tensor,
    margin: torch.Tensor,
    config: PassConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Register every track's template around each of its H priors (crops grown by (B,) ``margin``
    metres) -> the best (B, 7) boxes,
    (B,) fitness and (B,) matched template points; ties go to the earlier prior."""
    batch, hypotheses = len(template), len(priors)
    stacked = torch.cat(priors)  # (H * B, 7): prior-major rows
    target, valid = crop_around_boxes(sweep, stacked, margin.repeat(hypotheses), config.ground_clearance,
                                      config.target_points)  # fmt: skip
    source = template.flatten(1, 2).repeat(hypotheses, 1, 1)
    weight = template_weight.flatten(1, 2).repeat(hypotheses, 1)
    fit = yaw_icp(source, weight, target, valid, config.icp)
    refined = apply_rtm(stacked, fit.rtm)
    fitness = fit.fitness.view(hypotheses, batch)
    best = fitness.argmax(dim=0)  # the first maximum: earlier priors win ties
    rows = best * batch + torch.arange(batch)
    return refined[rows], fitness[best, torch.arange(batch)], fit.matched[rows]

