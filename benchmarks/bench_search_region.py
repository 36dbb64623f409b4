"""Median wall time of build_model_inputs on KITTI-sized sweeps (120k points), 2 torch threads.

Run: .venv/bin/python benchmarks/bench_search_region.py [--threads 2]
Two cases per batch size: distinct sweeps per sample (training-like) and one shared sweep for
every sample (the tracker: several tracks in the same frame).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from autolabel.search_region import SearchRegionConfig, build_model_inputs

SWEEP_POINTS = 120_000
REPEATS = 15


def _sweep(generator: torch.Generator) -> torch.Tensor:
    """(120000, 4) points spread like a LiDAR sweep: x, y within 70 m, z near the ground."""
    xy = (torch.rand(SWEEP_POINTS, 2, generator=generator) - 0.5) * 140.0
    z = torch.rand(SWEEP_POINTS, 1, generator=generator) * 3.0 - 1.7
    reflectance = torch.rand(SWEEP_POINTS, 1, generator=generator)
    return torch.cat([xy, z, reflectance], dim=1)


def _boxes(batch: int, generator: torch.Generator) -> torch.Tensor:
    centres = (torch.rand(batch, 3, generator=generator) - 0.5) * torch.tensor([60.0, 60.0, 0.5])
    sizes = torch.tensor([1.8, 4.2, 1.6]).expand(batch, 3)
    yaw = (torch.rand(batch, 1, generator=generator) - 0.5) * 6.28
    return torch.cat([centres, sizes, yaw], dim=1).to(torch.float64)


def _timings_ms(
    prev: list[torch.Tensor], cur: list[torch.Tensor], boxes: torch.Tensor
) -> tuple[float, float]:
    """(median, min) wall milliseconds; the min shows how much of the median is machine noise."""
    config = SearchRegionConfig()
    build_model_inputs(prev, cur, boxes, config, torch.Generator().manual_seed(0))  # warm-up
    times = []
    for repeat in range(REPEATS):
        start = time.perf_counter()
        build_model_inputs(prev, cur, boxes, config, torch.Generator().manual_seed(repeat))
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    torch.set_num_threads(parser.parse_args().threads)
    print(f"torch threads: {torch.get_num_threads()}")
    generator = torch.Generator().manual_seed(0)
    for batch in (1, 32):
        prev = [_sweep(generator) for _ in range(batch)]
        cur = [_sweep(generator) for _ in range(batch)]
        boxes = _boxes(batch, generator)
        for label, clouds in (
            ("distinct sweeps", (prev, cur)),
            ("one shared sweep", ([prev[0]] * batch, [cur[0]] * batch)),
        ):
            median, fastest = _timings_ms(*clouds, boxes)
            print(
                f"B={batch:3d}, {SWEEP_POINTS} points per sweep, {label:16s}: "
                f"median {median:8.2f} ms  (min {fastest:7.2f} ms, {REPEATS} runs)"
            )


if __name__ == "__main__":
    main()
