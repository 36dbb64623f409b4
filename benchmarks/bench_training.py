"""Training throughput (samples/s) of the "cpu" and "paper" presets on this machine's CPU.

Run: .venv/bin/python benchmarks/bench_training.py [--threads 2] [--presets cpu paper]
One simulated sequence (default traffic, 20 frames of ~120k points) is trained on with
``autolabel.train.trainer.train`` exactly as `autolabel train` would: each epoch runs ``--steps``
optimiser steps (default: 4 epochs of 4 for "cpu"; 3 of 1 for "paper", whose batch of 256 x 2048
points takes minutes per step on a CPU), data loading included, and reports its samples/s; the
first epoch is a warm-up.
Printed: the median (and min / max) over the other epochs, plus the throughput of the data
pipeline alone (PairDataset + collator), which bounds the training throughput from above.

``--bf16-steps``: instead, time one optimiser step (forward, loss, backward, Adam) of the "cpu"
preset at batch 32 on one fixed batch, fp32 and under ``torch.autocast("cpu", torch.bfloat16)``,
at 1 and 2 threads: the median of 7 steps after 3 warm-up steps, and the ratio.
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


def _step_seconds(sequence: LabelledSequence, threads: int, bf16: bool, steps: int = 7) -> float:
    """Median wall time (s) of a cpu-preset training step at batch 32, fp32 or bf16 autocast."""
    from autolabel.model.build import build_criterion, build_model
    from autolabel.train.objective import float32_output

    torch.set_num_threads(threads)
    model_config, config = model_preset("cpu"), train_preset("cpu")
    search = replace(config.search, n_prev=model_config.points_per_frame, n_cur=model_config.points_per_frame)
    specs = build_pair_specs([sequence], config.pairs)
    dataset = PairDataset([sequence], specs, config.augment, search, config.seed)
    inputs, targets = PairCollator(search)([dataset[i % len(dataset)] for i in range(0, 32 * 7, 7)])
    torch.manual_seed(0)
    model, criterion = build_model(model_config).train(), build_criterion(model_config)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    times = []
    for step in range(3 + steps):
        start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            output = model(inputs)
        loss = criterion(float32_output(output), targets, inputs.valid)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if step >= 3:
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--epochs", type=int, default=None, help="epochs per preset (the first is a warm-up)")
    parser.add_argument("--steps", type=int, default=None, help="optimiser steps per epoch")
    parser.add_argument("--workers", type=int, default=None, help="override the presets' DataLoader workers")
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"], choices=["cpu", "paper"])
    parser.add_argument("--bf16-steps", action="store_true", help="time fp32 vs bf16 autocast steps instead")
    args = parser.parse_args()
    if args.bf16_steps:
        sequence = simulate_sequence(replace(SimConfig(), n_frames=6), seed=0, name="bench")
        for threads in (1, 2):
            fp32, bf16 = (_step_seconds(sequence, threads, flag) for flag in (False, True))
            print(f"{threads} thread(s): fp32 {fp32 * 1000:.0f} ms, bf16 {bf16 * 1000:.0f} ms per step "
                  f"(batch 32, cpu preset); bf16 / fp32 = {bf16 / fp32:.2f}", flush=True)
        return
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
