"""Training throughput (samples/s) of the "cpu" and "paper" presets on this machine's CPU.

Run: .venv/bin/python benchmarks/bench_training.py [--threads 2] [--presets cpu paper]
One simulated sequence (default traffic, 20 frames of ~120k points) is trained on with
``autolabel.train.trainer.train`` exactly as `autolabel train` would: each epoch runs ``--steps``
optimiser steps (default: 4 epochs of 4 for "cpu"; 3 of 1 for "paper", whose batch of 256 x 2048
points takes minutes per step on a CPU), data loading included, and reports its samples/s; the
first epoch is a warm-up.
Printed: the median (and min / max) over the other epochs, plus the throughput of the data
pipeline alone (PairDataset + collator), which bounds the training throughput from above.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from autolabel.data.types import LabelledSequence
from autolabel.model.config import model_preset
from autolabel.sim.config import SimConfig
from autolabel.sim.simulate import simulate_sequence
from autolabel.train.config import TrainConfig, train_preset
from autolabel.train.dataset import PairCollator, PairDataset
from autolabel.train.pairs import build_pair_specs
from autolabel.train.trainer import train

DEFAULT_RUNS = {"cpu": (4, 4), "paper": (3, 1)}
"""(epochs, steps per epoch) per preset."""


def _data_only_rate(sequence: LabelledSequence, config: TrainConfig, points: int, batches: int) -> float:
    """Samples/s of PairDataset[i] + the collator alone, in this process (median over batches)."""
    search = replace(config.search, n_prev=points, n_cur=points)
    specs = build_pair_specs([sequence], config.pairs)
    dataset = PairDataset([sequence], specs, config.augment, search, config.seed, config.pairs.min_prev_points)
    collate = PairCollator(search)
    rates = []
    for b in range(batches):
        indices = [(b * config.batch_size + i) % len(dataset) for i in range(config.batch_size)]
        start = time.perf_counter()
        collate([dataset[i] for i in indices])
        rates.append(config.batch_size / (time.perf_counter() - start))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--epochs", type=int, default=None, help="epochs per preset (the first is a warm-up)")
    parser.add_argument("--steps", type=int, default=None, help="optimiser steps per epoch")
    parser.add_argument("--workers", type=int, default=None, help="override the presets' DataLoader workers")
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"], choices=["cpu", "paper"])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device cpu")
    sequence = simulate_sequence(replace(SimConfig(), n_frames=20), seed=0, name="bench")
    print(f"sequence: {len(sequence.sequence)} frames, {len(sequence.tracks)} tracks")
    for name in args.presets:
        model_config = model_preset(name)
        epochs, steps = args.epochs or DEFAULT_RUNS[name][0], args.steps or DEFAULT_RUNS[name][1]
        config = replace(
            train_preset(name), epochs=epochs, max_steps_per_epoch=steps, threads=args.threads,
            device="cpu", **({"num_workers": args.workers} if args.workers is not None else {}),
        )  # fmt: skip
        with tempfile.TemporaryDirectory() as folder:
            result = train([sequence], "all", model_config, config, Path(folder) / "bench.pt", progress=False)
        rates = [stats.samples_per_s for stats in result.epochs[1:]] or [result.epochs[0].samples_per_s]
        data_rate = _data_only_rate(sequence, config, model_config.points_per_frame, batches=3)
        print(
            f"{name:5s} preset: batch {config.batch_size:3d}, {model_config.points_per_frame} points/frame, "
            f"{config.num_workers} workers: median {statistics.median(rates):7.1f} samples/s "
            f"(min {min(rates):.1f}, max {max(rates):.1f}, {len(rates)} epochs of {steps} steps); "
            f"data pipeline alone {data_rate:7.1f} samples/s"
        )


if __name__ == "__main__":
    main()
