"""Keyframe gap-filling against linear interpolation, keyframes every 5 and every 10 frames.

A person labels every K-th frame of each track (and its last one); the frames between are
filled by one of three fillers:
- linear interpolation of centre, size and yaw (what CVAT, Segments.ai and SUSTechPOINTS do);
- M²-Track fill: the learned tracker forward from one keyframe and backward from the next, fused
  by confidence (autolabel.refine.keyframes.fill_gaps_many, every track in one batched pass);
- registration fill: each keyframe's object points registered onto the frames of its gaps from
  the interpolated pose, forward and backward, fused by fitness and blended with the
  interpolation by its expected error (autolabel.refine.registration_fill, the product default).
Scored on the frames between keyframes only, against the ground truth: mean 3D IoU, OPE-style
Success (AUC of IoU) and Precision (AUC of centre error, 0-2 m), mean centre error.

Uses the simulated test sequences and the cpu M²-Track of benchmarks/bench_tracker_table.py
(run that first; it trains the model), all four categories.

    .venv/bin/python benchmarks/bench_keyframes.py --out benchmarks/out/keyframes
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import LabelledSequence, Track
from autolabel.iou import iou_3d
from autolabel.metrics import precision, success
from autolabel.network_tracker import NetworkTracker
from autolabel.refine.keyframes import fill_gaps_many, interpolate_between_keyframes, keyframe_track
from autolabel.refine.registration_fill import fill_by_registration
from autolabel.tracking import TrackingConfig
from autolabel.train.checkpoint import load_checkpoint


def between_frame_errors(truth: Track, keys: Track, boxes: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, ...]:
    """IoU and centre error of ``boxes`` on ``frames`` at the ground-truth frames that are not keyframes."""
    wanted = np.isin(frames, truth.frames) & ~np.isin(frames, keys.frames)
    gt = np.stack([truth.box_at(int(f)) for f in frames[wanted]]) if wanted.any() else np.zeros((0, 7))
    predicted = boxes[wanted]
    return iou_3d(predicted, gt), np.linalg.norm(predicted[:, :3] - gt[:, :3], axis=1)


def score(ious: list[np.ndarray], errors: list[np.ndarray]) -> dict[str, float]:
    iou, error = np.concatenate(ious), np.concatenate(errors)
    return {
        "frames": int(len(iou)),
        "mean_iou": float(iou.mean()),
        "success": success(iou),
        "precision": precision(error),
        "mean_centre_error_m": float(error.mean()),
    }


def compare(sequences: list[LabelledSequence], tracker: NetworkTracker, every: int) -> dict[str, dict]:
    """Both fillers on every track with at least two keyframes and a frame between them."""
    results: dict[str, dict[str, list]] = {"linear interpolation": {}, "M²-Track fill": {}, "registration fill": {}}
    seconds = {"M²-Track fill": 0.0, "registration fill": 0.0}
    for labelled in sequences:
        truths = [t for t in labelled.tracks if len(t) > every]
        keys = [keyframe_track(t, every) for t in truths]
        started = time.perf_counter()
        filled = fill_gaps_many(labelled.sequence, keys, tracker, TrackingConfig())
        seconds["M²-Track fill"] += time.perf_counter() - started
        started = time.perf_counter()
        registered = [fill_by_registration(labelled.sequence, key) for key in keys]
        seconds["registration fill"] += time.perf_counter() - started
        for truth, key, fill, reg in zip(truths, keys, filled, registered, strict=True):
            linear = interpolate_between_keyframes(key.frames, key.boxes, fill.frames)
            fillers = {"linear interpolation": linear, "M²-Track fill": fill.boxes, "registration fill": reg.boxes}
            for name, boxes in fillers.items():
                for group in ("all", truth.category):
                    bucket = results[name].setdefault(group, [])
                    bucket.append(between_frame_errors(truth, key, boxes, fill.frames))
    summary = {
        name: {group: score([p[0] for p in pairs], [p[1] for p in pairs]) for group, pairs in groups.items()}
        for name, groups in results.items()
    }
    for name, spent in seconds.items():
        summary[name]["all"]["seconds"] = spent
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/keyframes"))
    parser.add_argument("--checkpoint", type=Path, default=Path("benchmarks/out/table/m2track-cpu.ckpt"))
    parser.add_argument("--data", type=Path, default=Path("benchmarks/out/table/test"), help="KITTI-layout root")
    parser.add_argument("--every", type=int, nargs="+", default=[5, 10])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if not args.checkpoint.is_file() or not (args.data / "label_02").is_dir():
        raise SystemExit(f"{args.checkpoint} or {args.data} missing: run benchmarks/bench_tracker_table.py first")
    torch.set_num_threads(args.threads)
    loaded = load_checkpoint(args.checkpoint)
    tracker = NetworkTracker(loaded.model, loaded.search_config)
    sequences = [read_kitti_sequence(args.data, name) for name in list_kitti_sequences(args.data)]

    report = {f"every {k}": compare(sequences, tracker, k) for k in args.every}
    lines = ["| keyframes | filler | frames | mean IoU | Success | Precision | centre error (m) |", "|---" * 7 + "|"]
    for setting, by_filler in report.items():
        for filler, groups in by_filler.items():
            s = groups["all"]
            lines.append(f"| {setting} | {filler} | {s['frames']} | {s['mean_iou']:.3f} | {s['success']:.1f} | "
                         f"{s['precision']:.1f} | {s['mean_centre_error_m']:.3f} |")  # fmt: skip
    categories = sorted({g for by in report.values() for groups in by.values() for g in groups} - {"all"})
    lines += ["", "Success per category (linear / M²-Track fill / registration fill):"]
    for setting, by_filler in report.items():
        names = ("linear interpolation", "M²-Track fill", "registration fill")
        linear, tracked, registered = (by_filler[name] for name in names)
        cells = [f"{c} {linear[c]['success']:.1f} / {tracked[c]['success']:.1f} / {registered[c]['success']:.1f}"
                 for c in categories if c in registered]  # fmt: skip
        lines.append(f"- {setting}: " + ", ".join(cells))
    table = "\n".join(lines)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    settings = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    (args.out / "keyframes.json").write_text(json.dumps({"settings": settings, "report": report}, indent=2))
    (args.out / "keyframes.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
