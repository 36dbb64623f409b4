"""The one tracking loop, shared by evaluation and pseudo-labelling.

Online and frame by frame, but batched: every track of every sequence given to ``track``
advances one frame per step, and all of a step's proposals go through the tracker in one call
(one network forward). Each sweep is read once per sequence and converted to a torch tensor
once; a sequence keeps only the sweeps its active tracks still refer to (the current frame and
the previous ``ensemble_frames - 1`` present ones).

Per track and frame t (boxes in the LiDAR frame of that frame, metres, radians):

- the sweep at t is missing or empty: the previous box is carried over, confidence 0;
- otherwise one proposal per remembered reference (t-1, t-2, ...: multi-frame ensembling,
  M²-Track section 3.5) whose box holds at least ``min_reference_points`` points; the proposal
  holding the most points of sweep t wins (ties go to the most recent reference);
- no reference holds points (a first box with no points, an occluded target): the box stays
  put, confidence 0, until points appear in it.

Confidence = the tracker's own score (for a network: how well its segmentation agrees with its
box) times ``1 - exp(-n / count_scale)``, n the points of sweep t inside the box, so later steps
can rank frames for review. The first box of a track is given, so its confidence is 1.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from autolabel.data.types import Sequence, Track
from autolabel.geometry_torch import points_in_box

# Points x boxes evaluated at once when counting points in boxes (bounds the temporary memory).
_COUNT_CHUNK = 20_000_000


@dataclass
class TrackingConfig:
    """How the loop runs.

    ensemble_frames: consecutive frames per ensemble (the paper's 3x = 3: proposals from t-1 and
        t-2); 2 turns ensembling off.
    min_reference_points: a reference box holding fewer points than this gives no proposal.
    count_scale: points (n) at which the count factor of the confidence reaches 1 - 1/e.
    """

    ensemble_frames: int = 3
    min_reference_points: int = 1
    count_scale: float = 10.0

    def __post_init__(self) -> None:
        if self.ensemble_frames < 2:
            raise ValueError(f"ensemble_frames must be >= 2, got {self.ensemble_frames}")
        if self.count_scale <= 0:
            raise ValueError(f"count_scale must be > 0, got {self.count_scale}")


@dataclass(frozen=True)
class TrackRequest:
    """Follow one object of ``sequence`` from ``first_frame`` (box given) to ``last_frame`` inclusive.

    first_box: (7,) box in the LiDAR frame of ``first_frame``.
    """

    sequence: Sequence
    track_id: int
    category: str
    first_frame: int
    first_box: np.ndarray
    last_frame: int


def request_from_first_box(sequence: Sequence, init: Track, to_end: bool) -> TrackRequest:
    """Follow ``init``'s object from its first box over its labelled span, or to the sequence's last
    frame when ``to_end`` or when ``init`` holds one box (a "first boxes" file has no span: followed
    over it, the object would be labelled nowhere). ``init`` must hold at least one box."""
    last = len(sequence) - 1 if to_end or len(init) == 1 else int(init.frames[-1])
    return TrackRequest(sequence, init.track_id, init.category, int(init.frames[0]), init.boxes[0], last)


@dataclass
class ProposalBatch:
    """K (reference sweep, reference box, current sweep) triples, tracks of several sequences mixed.

    ref_points / cur_points: K tensors (N_k, C >= 3) float32, x, y, z first, LiDAR frame; tracks
        of one sequence share the same tensor objects, nothing is copied.
    ref_boxes: (K, 7) float64 reference boxes in the reference sweep's LiDAR frame.
    The two sweeps are taken to share one frame (no ego-motion compensation, as M²-Track does on
    KITTI), so a proposal is the box in the current sweep's LiDAR frame.
    """

    ref_points: list[torch.Tensor]
    cur_points: list[torch.Tensor]
    ref_boxes: torch.Tensor

    def __len__(self) -> int:
        return len(self.ref_points)


@dataclass
class Proposals:
    """boxes: (K, 7) float64 boxes at the current frame; scores: (K,) float in [0, 1]."""

    boxes: torch.Tensor
    scores: torch.Tensor


class Tracker(Protocol):
    """Anything that moves reference boxes onto the current sweep: a network or a baseline."""

    device: torch.device

    def propose(self, batch: ProposalBatch) -> Proposals: ...


@dataclass
class _Reference:
    frame: int
    box: torch.Tensor  # (7,) float64
    n_points: int


@dataclass
class _TrackState:
    request: TrackRequest
    references: deque[_Reference]
    boxes: list[torch.Tensor] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)


class _SweepCache:
    """The sweeps of one sequence still needed, as (N, C) float32 tensors (None: no points).

    On the CPU a tensor shares the Frame's memory (no copy; frames are not written to).
    """

    def __init__(self, sequence: Sequence, device: torch.device) -> None:
        self.sequence = sequence
        self.device = device
        self.sweeps: dict[int, torch.Tensor | None] = {}

    def get(self, index: int) -> torch.Tensor | None:
        if index not in self.sweeps:
            frame = self.sequence.frames[index]
            if frame.missing or len(frame.points) == 0:
                self.sweeps[index] = None
            else:
                points = frame.points if frame.points.flags.writeable else frame.points.copy()
                self.sweeps[index] = torch.from_numpy(points).to(self.device)
        return self.sweeps[index]

    def keep_only(self, frames: set[int]) -> None:
        for index in [i for i in self.sweeps if i not in frames]:
            del self.sweeps[index]


def count_points_in_boxes(points: torch.Tensor | None, boxes: torch.Tensor) -> torch.Tensor:
    """(P, C >= 3) points (or None), (K, 7) boxes -> (K,) int64 number of points inside each box."""
    if points is None or len(points) == 0 or len(boxes) == 0:
        return torch.zeros(len(boxes), dtype=torch.int64, device=boxes.device)
    xyz = points[:, :3]
    boxes = boxes.to(xyz.dtype)
    chunk = max(1, _COUNT_CHUNK // len(xyz))
    counts = [_count_chunk(xyz, boxes[i : i + chunk]) for i in range(0, len(boxes), chunk)]
    return torch.cat(counts).to(torch.int64)


def _count_chunk(xyz: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    # A slab test on x first (no point of a box lies farther from its centre than half its
    # diagonal), so the exact rotated test runs on a few thousand candidates, not P x K points.
    reach = 0.5 * torch.hypot(boxes[:, 3], boxes[:, 4])
    point_index, box_index = ((xyz[:, 0:1] - boxes[:, 0]).abs() <= reach).nonzero(as_tuple=True)
    inside = points_in_box(xyz[point_index].unsqueeze(-2), boxes[box_index]).squeeze(-1)
    return torch.bincount(box_index[inside], minlength=len(boxes))


def _check(request: TrackRequest) -> None:
    n = len(request.sequence)
    box = np.asarray(request.first_box)
    if box.shape != (7,) or not np.all(np.isfinite(box)):
        raise ValueError(f"track {request.track_id}: first_box must be 7 finite numbers, got {box}")
    if not 0 <= request.first_frame <= request.last_frame < n:
        raise ValueError(
            f"track {request.track_id}: frames {request.first_frame}..{request.last_frame} "
            f"outside sequence {request.sequence.name!r} of {n} frames"
        )


def track(
    requests: list[TrackRequest], tracker: Tracker, config: TrackingConfig, progress: bool = True
) -> list[Track]:
    """Follow every request; one Track per request, in order, with a box and a score on every frame.

    Requests may come from several sequences (distinct Sequence objects); all advance in lockstep.
    """
    for request in requests:
        _check(request)
    groups: dict[int, list[int]] = {}  # id(sequence) -> indices of its requests
    for i, request in enumerate(requests):
        groups.setdefault(id(request.sequence), []).append(i)
    schedules = {
        key: sorted({f for i in idx for f in range(requests[i].first_frame, requests[i].last_frame + 1)})
        for key, idx in groups.items()
    }
    caches = {key: _SweepCache(requests[idx[0]].sequence, tracker.device) for key, idx in groups.items()}
    states = [_TrackState(r, deque(maxlen=config.ensemble_frames - 1)) for r in requests]
    n_steps = max((len(s) for s in schedules.values()), default=0)
    with torch.inference_mode():
        for step in tqdm(range(n_steps), disable=not progress, unit="frame", desc="tracking"):
            work = {key: schedules[key][step] for key in groups if step < len(schedules[key])}
            _advance(work, groups, caches, states, tracker, config)
    return [_to_track(state) for state in states]


def _advance(
    work: dict[int, int],
    groups: dict[int, list[int]],
    caches: dict[int, _SweepCache],
    states: list[_TrackState],
    tracker: Tracker,
    config: TrackingConfig,
) -> None:
    """One step: every sequence in ``work`` (id -> frame) moves its active tracks onto that frame."""
    ref_points: list[torch.Tensor] = []
    cur_points: list[torch.Tensor] = []
    ref_boxes: list[torch.Tensor] = []
    proposal_owner: list[int] = []  # state index of each proposal
    held: list[int] = []  # states that keep their previous box this frame
    for key, frame in work.items():
        cache = caches[key]
        current = cache.get(frame)
        starting = [i for i in groups[key] if states[i].request.first_frame == frame]
        if starting:
            boxes = torch.stack(
                [torch.as_tensor(states[i].request.first_box, dtype=torch.float64) for i in starting]
            )
            counts = count_points_in_boxes(current, boxes.to(tracker.device)).tolist()
            for i, box, n in zip(starting, boxes, counts, strict=True):
                states[i].boxes.append(box)
                states[i].scores.append(1.0)
                if current is not None:
                    states[i].references.append(_Reference(frame, box, n))
        for i in groups[key]:
            request = states[i].request
            if not request.first_frame < frame <= request.last_frame:
                continue
            if current is None:
                states[i].boxes.append(states[i].boxes[-1])
                states[i].scores.append(0.0)
                continue
            usable = [r for r in reversed(states[i].references) if r.n_points >= config.min_reference_points]
            if not usable:
                held.append(i)
            for reference in usable:
                swept = cache.get(reference.frame)
                if swept is None:  # references only hold present frames; guard a changed source
                    continue
                ref_points.append(swept)
                cur_points.append(current)
                ref_boxes.append(reference.box)
                proposal_owner.append(i)

    device = tracker.device
    if proposal_owner:
        batch = ProposalBatch(ref_points, cur_points, torch.stack(ref_boxes).to(device))
        proposals = tracker.propose(batch)
        boxes = proposals.boxes.to(device, torch.float64)
        scores = proposals.scores.to(device, torch.float64)
    else:
        boxes = torch.zeros(0, 7, dtype=torch.float64, device=device)
        scores = torch.zeros(0, dtype=torch.float64, device=device)
    owners = proposal_owner + held
    boxes = torch.cat([boxes, torch.stack([states[i].boxes[-1] for i in held]).to(device)]) if held else boxes
    scores = torch.cat([scores, scores.new_zeros(len(held))])
    counts = torch.zeros(len(owners), dtype=torch.int64, device=device)
    owner_key = [id(states[i].request.sequence) for i in owners]
    for key, frame in work.items():
        rows = [k for k, owner in enumerate(owner_key) if owner == key]
        if rows:
            counts[rows] = count_points_in_boxes(caches[key].get(frame), boxes[rows])
    _select(owners, boxes.cpu(), scores.cpu(), counts.cpu(), states, work, config)
    for key, frame in work.items():
        needed = {frame} | {r.frame for i in groups[key] for r in states[i].references}
        caches[key].keep_only(needed)


def _select(
    owners: list[int],
    boxes: torch.Tensor,
    scores: torch.Tensor,
    counts: torch.Tensor,
    states: list[_TrackState],
    work: dict[int, int],
    config: TrackingConfig,
) -> None:
    """Per track, keep the candidate holding the most current points (the first one on ties)."""
    n_inside, score = counts.tolist(), scores.clamp(0.0, 1.0).tolist()
    best: dict[int, int] = {}
    for k, owner in enumerate(owners):
        if owner not in best or n_inside[k] > n_inside[best[owner]]:
            best[owner] = k
    for owner, k in best.items():
        n = n_inside[k]
        confidence = score[k] * (1.0 - math.exp(-n / config.count_scale))
        state = states[owner]
        state.boxes.append(boxes[k].clone())
        state.scores.append(confidence)
        state.references.append(_Reference(work[id(state.request.sequence)], boxes[k].clone(), n))


def _to_track(state: _TrackState) -> Track:
    request = state.request
    return Track(
        track_id=request.track_id,
        category=request.category,
        frames=np.arange(request.first_frame, request.last_frame + 1, dtype=np.int64),
        boxes=torch.stack(state.boxes).cpu().numpy().astype(np.float64),
        scores=np.asarray(state.scores, dtype=np.float64),
        source="auto",
    )
