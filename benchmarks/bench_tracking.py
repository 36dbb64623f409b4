"""Benchmark: frames tracked per second by ``autolabel.tracking.track``, end to end.

End to end = reading each sweep from disk (KITTI .bin) or memory (simulated), search-region
cropping and sampling, the forward pass, converting poses back to the LiDAR frame, ensembling,
confidences and assembling the Tracks. Networks have randomly initialised weights (throughput
does not depend on them).

Rows: the paper-size M²-Track (``ModelConfig()``), the "cpu" preset, and a no-op network that
returns zeros, which measures everything but the forward (the loop's own cost). Batch B = B
tracks of one sequence advancing together (with ensembling, 2B samples per forward). Frames/s
counts tracked boxes (B per frame, the given first box excluded): the median of ``--runs`` runs
after one warm-up, and the best run (on a shared machine, the closer to an idle one). Torch
uses ``--threads`` threads (2 by default, as the CLI does); no environment variable is set.

Data: the real KITTI sweeps of sequence 0000 (``--kitti``, default ../shared/data beside the repo;
the 10 sweeps are cycled to ``--frames`` frames and re-read from disk on every access), else
simulated 120k-point sweeps held in memory.

Run: ``.venv/bin/python benchmarks/bench_tracking.py [--frames 40] [--runs 5] [--batch 1 8] [--threads 2]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from autolabel.data.kitti import KittiFrames
from autolabel.data.types import Frame, Sequence
from autolabel.model.build import build_model
from autolabel.model.config import ModelConfig, model_preset
from autolabel.model.inputs import ModelInputs, TrackerOutput
from autolabel.network_tracker import NetworkTracker
from autolabel.search_region import SearchRegionConfig
from autolabel.tracking import TrackingConfig, TrackRequest, track

KITTI_DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti-tracking-mini" / "training"
# First boxes of the objects of KITTI 0000 frame 0 (LiDAR frame), and of the simulated car.
START_BOX = np.array([10.0, 3.0, -0.9, 1.8, 4.2, 1.6, 0.2])


class CycledFrames:
    """The frames of ``source`` repeated to ``n`` frames; every access reads the sweep again."""

    def __init__(self, source: KittiFrames, n: int) -> None:
        self.source, self.n = source, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> Frame:
        frame = self.source[index % len(self.source)]
        return Frame(index, frame.points, 0.1 * index)


def simulated_frames(n_frames: int, n_points: int = 120_000, seed: int = 0) -> list[Frame]:
    """Spinning-LiDAR-like sweeps (ground ring + clutter) with a car driving along x."""
    rng = np.random.default_rng(seed)
    frames = []
    for index in range(n_frames):
        azimuth = rng.uniform(-np.pi, np.pi, n_points)
        distance = rng.gamma(2.0, 8.0, n_points) + 2.0
        z = rng.uniform(-1.75, 1.0, n_points)
        cloud = np.column_stack([distance * np.cos(azimuth), distance * np.sin(azimuth), z])
        car = (
            START_BOX[:3]
            + np.array([0.8 * index, 0.0, 0.0])
            + rng.uniform(-0.5, 0.5, (500, 3)) * START_BOX[[4, 3, 5]]
        )
        cloud[:500] = car
        points = np.column_stack([cloud, rng.uniform(0, 1, n_points)]).astype(np.float32)
        frames.append(Frame(index, points, 0.1 * index))
    return frames


class NoOpNet(torch.nn.Module):
    """Zero pose for every sample: the loop, preprocessing and bookkeeping without a forward."""

    def forward(self, inputs: ModelInputs) -> TrackerOutput:
        pose = torch.zeros(inputs.points.shape[0], 4, device=inputs.points.device)
        return TrackerOutput(box=pose, motion_rtm=pose)


def requests_for(sequence: Sequence, batch: int) -> list[TrackRequest]:
    """``batch`` tracks over the whole sequence, starting from boxes spread around START_BOX."""
    offsets = np.linspace(-6.0, 6.0, batch) if batch > 1 else np.zeros(1)
    return [
        TrackRequest(sequence, i, "Car", 0, START_BOX + np.array([0.0, o, 0, 0, 0, 0, 0]), len(sequence) - 1)
        for i, o in enumerate(offsets)
    ]


def frames_per_second(
    sequence: Sequence, tracker: NetworkTracker, batch: int, ensemble: bool, runs: int
) -> tuple[float, float]:
    """(median, best) tracked frames per second over ``runs`` runs."""
    config = TrackingConfig(ensemble_frames=3 if ensemble else 2)
    tracked = batch * (len(sequence) - 1)
    track(requests_for(sequence, batch), tracker, config, progress=False)  # warm-up
    rates = []
    for _ in range(runs):
        start = time.perf_counter()
        track(requests_for(sequence, batch), tracker, config, progress=False)
        rates.append(tracked / (time.perf_counter() - start))
    return statistics.median(rates), max(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--kitti", type=Path, default=KITTI_DEFAULT, help="KITTI training root (seq 0000)")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--models", nargs="+", default=["paper", "cpu", "noop"], choices=["paper", "mvanilla", "cpu", "noop"]
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    if (args.kitti / "velodyne" / "0000").is_dir():
        sequence = Sequence("0000", CycledFrames(KittiFrames(args.kitti, "0000"), args.frames))
        source = f"KITTI 0000 from disk ({len(sequence.frames.source)} sweeps cycled to {args.frames} frames)"
    else:
        sequence = Sequence("simulated", simulated_frames(args.frames))
        source = f"simulated 120k-point sweeps in memory ({args.frames} frames)"
    print(f"data: {source}; torch {torch.__version__}, {torch.get_num_threads()} threads, fp32, CPU")
    print(f"{'model':<8} {'batch':>5} {'ensemble':>8} {'frames/s':>9} {'ms/frame':>9} {'best f/s':>9}")
    for name in args.models:
        configs = {"paper": ModelConfig(), "mvanilla": ModelConfig(kind="mvanilla"), "cpu": model_preset("cpu")}
        config = configs.get(name)
        model = NoOpNet() if config is None else build_model(config)
        points = 1024 if config is None else config.points_per_frame
        tracker = NetworkTracker(model, SearchRegionConfig(n_prev=points, n_cur=points), "cpu")
        for batch in args.batch:
            for ensemble in (False, True):
                rate, best = frames_per_second(sequence, tracker, batch, ensemble, args.runs)
                print(
                    f"{name:<8} {batch:>5} {str(ensemble):>8} {rate:>9.1f} {1000 / rate:>9.1f} {best:>9.1f}"
                )


if __name__ == "__main__":
    main()
