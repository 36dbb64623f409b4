"""How the shipped tracker is scored: OPE on held-out simulated sequences and the one-step error.

``heldout_metrics`` is what ``autolabel pretrain`` records in the checkpoint and what the load
test re-runs: the OPE Success / Precision of tracking every ground-truth track from its first
box (autolabel.train.engine.evaluate, the trainer's own evaluation), per category and overall,
and the median one-step centre error: each labelled frame t predicted from the ground-truth box
at t-1, so one bad frame does not drag the rest of a track with it (it measures the network,
not the tracking loop).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from autolabel.data.types import LabelledSequence
from autolabel.network_tracker import NetworkTracker
from autolabel.search_region import SearchRegionConfig
from autolabel.tracking import ProposalBatch
from autolabel.train.engine import evaluate

_ONE_STEP_BATCH = 64  # proposals per forward: bounds memory, the result does not depend on it


def sequences_fingerprint(sequences: Sequence[LabelledSequence]) -> str:
    """sha256 of every sweep's points and every ground-truth box: the same data, the same hash."""
    digest = hashlib.sha256()
    for labelled in sequences:
        digest.update(labelled.sequence.name.encode())
        for frame in labelled.sequence.frames:
            digest.update(np.ascontiguousarray(frame.points, dtype=np.float32).tobytes())
        for track in labelled.tracks:
            digest.update(f"{track.track_id}:{track.category}".encode())
            digest.update(np.ascontiguousarray(track.frames, dtype=np.int64).tobytes())
            digest.update(np.ascontiguousarray(track.boxes, dtype=np.float64).tobytes())
    return "sha256:" + digest.hexdigest()


def one_step_errors(
    model: nn.Module, search: SearchRegionConfig, sequences: Sequence[LabelledSequence], device: str = "cpu"
) -> np.ndarray:
    """Centre errors (metres) of every labelled frame t predicted from the ground-truth box at t-1."""
    tracker = NetworkTracker(model, search, device)
    errors = [_sequence_errors(tracker, labelled) for labelled in sequences]
    return np.concatenate(errors) if errors else np.zeros(0)


def _sequence_errors(tracker: NetworkTracker, labelled: LabelledSequence) -> np.ndarray:
    frames = labelled.sequence.frames
    sweeps: dict[int, torch.Tensor] = {}

    def sweep(index: int) -> torch.Tensor:
        if index not in sweeps:  # one tensor per sweep, shared by every pair that uses it
            sweeps[index] = torch.from_numpy(np.ascontiguousarray(frames[index].points, dtype=np.float32))
        return sweeps[index]

    pairs = [
        (int(t.frames[i - 1]), t.boxes[i - 1], t.boxes[i])
        for t in labelled.tracks
        for i in range(1, len(t))
        if t.frames[i] == t.frames[i - 1] + 1
    ]
    # Sweeps without points give the network nothing to move the box by; the tracker skips them too.
    pairs = [p for p in pairs if len(frames[p[0]].points) and len(frames[p[0] + 1].points)]
    errors = [np.zeros(0)]
    for start in range(0, len(pairs), _ONE_STEP_BATCH):
        chunk = pairs[start : start + _ONE_STEP_BATCH]
        batch = ProposalBatch(
            ref_points=[sweep(f) for f, _, _ in chunk],
            cur_points=[sweep(f + 1) for f, _, _ in chunk],
            ref_boxes=torch.from_numpy(np.stack([ref for _, ref, _ in chunk]).astype(np.float64)),
        )
        with torch.inference_mode():
            boxes = tracker.propose(batch).boxes.cpu().numpy()
        truth = np.stack([gt for _, _, gt in chunk])
        errors.append(np.linalg.norm(boxes[:, :3] - truth[:, :3], axis=1))
    return np.concatenate(errors)


def heldout_metrics(
    model: nn.Module, search: SearchRegionConfig, sequences: Sequence[LabelledSequence], prefix: str = "heldout"
) -> dict[str, float]:
    """``{prefix}_success``, ``_precision``, per category ``{prefix}_{Category}_success`` / ``_precision``,
    ``_tracks``, ``_frames`` and ``_median_one_step_error_m`` of ``model`` on ``sequences``."""
    report = evaluate(model, sequences, search)
    metrics = {
        f"{prefix}_success": report.mean.success,
        f"{prefix}_precision": report.mean.precision,
        f"{prefix}_tracks": float(report.mean.tracks),
        f"{prefix}_frames": float(report.mean.frames),
    }
    for name, score in report.per_category.items():
        metrics[f"{prefix}_{name}_success"] = score.success
        metrics[f"{prefix}_{name}_precision"] = score.precision
    errors = one_step_errors(model, search, sequences)
    metrics[f"{prefix}_median_one_step_error_m"] = float(np.median(errors)) if len(errors) else float("nan")
    metrics[f"{prefix}_one_step_pairs"] = float(len(errors))
    return {name: float(value) for name, value in metrics.items()}
