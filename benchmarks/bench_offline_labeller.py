"""The offline labeller against the trackers it is built from, on simulated and real LiDAR.

Every labeller follows every object from its first ground-truth box over its labelled span
(the single-object-tracking protocol) and is scored by OPE (Success / Precision) and the
median centre error (m):

- zero motion, yaw ICP (autolabel.baselines, the tracking loop's ensembling off);
- ICP + constant velocity: one forward registration pass from the constant-velocity prior, with
  a template of the first box's and the last frame's points, no backward pass, no smoothing;
- M²-Track: the network alone (the tracking loop, 3x ensembling);
- M²-Track + registration: one forward pass from the network's proposal, no backward, no smoothing;
- offline (no model): autolabel.refine.offline_labeller with the constant-velocity and stop priors;
- offline + M²-Track: the same with the network's proposal as a third prior (the product default).

Data: a simulated test set (seed 202, per category; never used to choose a setting: the
settings were chosen on seed 303), the 10 real KITTI sweeps of ../shared/data/kitti-tracking-mini
(sequence 0000) and the real Argoverse 2 pair of ../shared/data/av2-sensor-sample (81 objects,
one step), the latter also split by the points inside the first box.

    .venv/bin/python benchmarks/bench_offline_labeller.py [--checkpoint CKPT] [--out benchmarks/out/offline]
    .venv/bin/python benchmarks/bench_offline_labeller.py --speed   # wall time on a 154-frame, 15-track sequence

The network is the shipped checkpoint (autolabel/pretrained/m2track_cpu_wide.pt) unless --checkpoint
names another. Prints one table per data set and writes them, with wall times, to OUT/offline.json.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from autolabel.baselines import IcpTracker, ZeroMotionTracker
from autolabel.data.av2 import read_av2_log
from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import LabelledSequence, Track
from autolabel.metrics import OPEReport, aggregate, format_comparison
from autolabel.network_tracker import NetworkTracker
from autolabel.pretrained import shipped_checkpoint
from autolabel.refine.offline_labeller import OfflineLabellerConfig, label_offline
from autolabel.refine.smoothing import SmoothingConfig
from autolabel.sim.simulate import simulate_dataset
from autolabel.tracking import Tracker, TrackingConfig, TrackRequest, track
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.engine import score_predictions, tracking_requests

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
Labeller = Callable[[list[TrackRequest]], list[Track]]


def one_pass(prior: str) -> OfflineLabellerConfig:
    """A forward registration pass from one prior: no backward pass, no smoothing."""
    base = OfflineLabellerConfig()
    passes = replace(base.passes, priors=(prior,))
    if prior == "velocity":
        passes = replace(passes, template_frames=1)
    return replace(base, passes=passes, backward=False, smoothing=SmoothingConfig(half_window=0))


def labellers(network: Tracker) -> dict[str, Labeller]:
    single, ensemble = TrackingConfig(ensemble_frames=2), TrackingConfig()
    return {
        "zero motion": lambda r: track(r, ZeroMotionTracker(), single, progress=False),
        "ICP": lambda r: track(r, IcpTracker(), single, progress=False),
        "ICP + const. velocity": lambda r: label_offline(r, None, one_pass("velocity")),
        "M²-Track": lambda r: track(r, network, ensemble, progress=False),
        "M²-Track + registration": lambda r: label_offline(r, network, one_pass("model")),
        "offline (no model)": lambda r: label_offline(r, None),
        "offline + M²-Track": lambda r: label_offline(r, network),
    }


def median_error(report: OPEReport) -> float:
    """Median centre error (m) over every frame but each track's given first one."""
    errors = np.concatenate([e.center_errors[1:] for e in report.tracks])
    return float(np.median(errors)) if len(errors) else float("nan")


def confidence_rank_correlation(report: OPEReport, predicted: list[Track]) -> float:
    """Spearman's rho between each estimated box's confidence and its IoU (given first boxes left out)."""
    scores, ious = [], []
    for evaluation, track_ in zip(report.tracks, predicted, strict=True):
        if track_.scores is None:
            return float("nan")
        rows = np.searchsorted(track_.frames, evaluation.frames)
        scores.append(track_.scores[rows][1:])
        ious.append(evaluation.ious[1:])
    score, iou = np.concatenate(scores), np.concatenate(ious)
    if len(score) < 3:
        return float("nan")
    ranks = [np.argsort(np.argsort(v, kind="stable"), kind="stable") for v in (score, iou)]
    return float(np.corrcoef(*ranks)[0, 1])


def run_all(name: str, data: list[LabelledSequence], network: Tracker, results: dict) -> dict[str, OPEReport]:
    requests = tracking_requests(data)
    reports: dict[str, OPEReport] = {}
    for label, labeller in labellers(network).items():
        started = time.perf_counter()
        predicted = labeller(requests)
        seconds = time.perf_counter() - started
        reports[label] = score_predictions(data, requests, predicted)
        rho = confidence_rank_correlation(reports[label], predicted)
        results.setdefault(name, {})[label] = {
            "success": reports[label].mean.success, "precision": reports[label].mean.precision,
            "median_centre_error_m": median_error(reports[label]), "seconds": seconds,
            "confidence_iou_spearman": rho,
            "per_category": {c: [g.success, g.precision] for c, g in reports[label].per_category.items()},
        }  # fmt: skip
        print(f"  {name}: {label} {seconds:.1f} s, confidence-IoU Spearman {rho:.2f}", flush=True)
    print(f"\n{name} ({len(requests)} tracks)\n{format_comparison(reports)}")
    print("median centre error (m): " + ", ".join(f"{k} {median_error(r):.3f}" for k, r in reports.items()))
    return reports


def by_point_count(reports: dict[str, OPEReport], counts: dict[int, int]) -> str:
    """Success / Precision of each labeller on the AV2 objects binned by first-box point count."""
    bins = ((0, 0), (1, 9), (10, 99), (100, 10**9))
    lines = ["labeller | " + " | ".join(f"{lo}-{hi if hi < 10**9 else ''} pts" for lo, hi in bins)]
    for label, report in reports.items():
        cells = []
        for lo, hi in bins:
            chosen = [e for e in report.tracks if lo <= counts[e.track_id] <= hi]
            score = aggregate(chosen).mean if chosen else None
            cells.append(f"{score.success:.1f} / {score.precision:.1f} ({len(chosen)})" if score else "-")
        lines.append(f"{label} | " + " | ".join(cells))
    return "\n".join(lines)


def speed(network: Tracker, out: Path, runs: int = 3) -> None:
    """Median wall time (s) of the offline labeller on one simulated 154-frame sequence, 15 tracks
    (the longest), each from its first box to the sequence's end; with and without the network."""
    root = out / "sim-speed"
    if not (root / "label_02").is_dir():
        simulate_dataset(root, 1, 154, seed=404)
    labelled = read_kitti_sequence(root, list_kitti_sequences(root)[0])
    longest = sorted(labelled.tracks, key=len, reverse=True)[:15]
    last = len(labelled.sequence) - 1
    requests = [TrackRequest(labelled.sequence, t.track_id, t.category, int(t.frames[0]), t.boxes[0], last)
                for t in longest]  # fmt: skip
    frames = sum(r.last_frame - r.first_frame + 1 for r in requests)
    for label, motion in (("offline (no model)", None), ("offline + M²-Track", network)):
        times = []
        for _ in range(runs):
            started = time.perf_counter()
            label_offline(requests, motion)
            times.append(time.perf_counter() - started)
        print(f"{label}: {len(requests)} tracks, {frames} boxes, median {np.median(times):.1f} s "
              f"(runs {', '.join(f'{t:.1f}' for t in times)})", flush=True)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/offline"))
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--sim-sequences", type=int, default=2)
    parser.add_argument("--sim-frames", type=int, default=80)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--speed", action="store_true", help="only time the labeller on a 154-frame sequence")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    loaded = load_checkpoint(args.checkpoint or shipped_checkpoint())
    network = NetworkTracker(loaded.model, loaded.search_config)
    if args.speed:
        speed(network, args.out)
        return
    results: dict = {"checkpoint": str(args.checkpoint or shipped_checkpoint())}

    sim_root = args.out / "sim-test"
    if not (sim_root / "label_02").is_dir() or len(list_kitti_sequences(sim_root)) < args.sim_sequences:
        simulate_dataset(sim_root, args.sim_sequences, args.sim_frames, seed=202)
    sim = [read_kitti_sequence(sim_root, n) for n in list_kitti_sequences(sim_root)[: args.sim_sequences]]
    run_all("simulated test", sim, network, results)
    kitti = [read_kitti_sequence(SHARED / "kitti-tracking-mini" / "training", "0000")]
    run_all("real KITTI 0000 (10 frames)", kitti, network, results)
    logs = sorted((SHARED / "av2-sensor-sample" / "val").iterdir())
    av2 = read_av2_log(logs[0])
    reports = run_all("real Argoverse 2 (one step)", [av2], network, results)
    counts = {t.track_id: int(t.extras["num_interior_pts"][0]) for t in av2.tracks}
    table = by_point_count(reports, counts)
    print(f"\nArgoverse 2 by points in the first box (Success / Precision (objects))\n{table}")
    results["av2_by_points"] = table
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "offline.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
