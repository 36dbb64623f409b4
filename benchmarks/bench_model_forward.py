"""Forward time, parameters and FLOPs of the tracker networks, 2 torch threads, fp32 CPU.

Run: .venv/bin/python benchmarks/bench_model_forward.py [--repeats 9]
For both presets and both model kinds: parameter count, GFLOPs per frame pair (matmuls,
counted by torch's FlopCounterMode; multiply-add = 2 FLOPs), eval-mode forward time at batch 1
and 8 (as is, and with BatchNorm folded), and one training step (forward, loss, backward, Adam)
at batch 32. For M²-Track it also times the segmentation layer's plain concatenation, which
computes the global feature's share of the first layer once per point instead of once per sample.

On a machine shared with other jobs, wall times swing with the load (printed); ``--cpu-time``
runs on 1 thread and reports that thread's CPU time instead, which other jobs hardly change.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from autolabel.model.build import build_criterion, build_model
from autolabel.model.config import ModelConfig, model_preset
from autolabel.model.inputs import TIME_CURRENT, ModelInputs, TrainingTargets
from autolabel.model.pointnet import LocalGlobalLinear, fold_batchnorm


class ConcatLinear(nn.Module):
    """The plain PointNet layer (global feature copied to every point), with a fused layer's weights."""

    def __init__(self, fused: LocalGlobalLinear) -> None:
        super().__init__()
        weight = torch.cat([fused.local_linear.weight, fused.global_linear.weight], dim=1)
        self.linear = nn.Linear(weight.shape[1], weight.shape[0])
        with torch.no_grad():
            self.linear.weight.copy_(weight)
            self.linear.bias.copy_(fused.local_linear.bias)
        self.norm = fused.norm

    def forward(self, local: torch.Tensor, global_feature: torch.Tensor) -> torch.Tensor:
        batch, points, _ = local.shape
        joined = torch.cat([local, global_feature.unsqueeze(1).expand(-1, points, -1)], dim=-1)
        return torch.relu(self.norm(self.linear(joined).reshape(batch * points, -1))).reshape(
            batch, points, -1
        )


def random_inputs(batch: int, points_per_frame: int, generator: torch.Generator) -> ModelInputs:
    n = points_per_frame
    points = torch.randn(batch, 2 * n, 3, generator=generator) * 2.0
    time_channel = torch.cat([torch.zeros(batch, n), torch.full((batch, n), TIME_CURRENT)], dim=1)
    prior = torch.cat([(points[:, :n].abs() < 1.0).all(-1).float(), torch.full((batch, n), 0.5)], dim=1)
    box_aware = torch.cat(
        [torch.rand(batch, n, 9, generator=generator) * 4.0, torch.zeros(batch, n, 9)], dim=1
    )
    size = torch.tensor([1.8, 4.2, 1.5]).repeat(batch, 1)
    return ModelInputs(
        points, time_channel, prior, box_aware, size, torch.ones(batch, 2 * n, dtype=torch.bool), n
    )


def random_targets(batch: int, points: int, generator: torch.Generator) -> TrainingTargets:
    return TrainingTargets(
        seg_label=torch.randint(0, 2, (batch, points), generator=generator),
        box_aware=torch.rand(batch, points, 9, generator=generator) * 4.0,
        prev_pose=torch.randn(batch, 4, generator=generator) * 0.1,
        cur_pose=torch.randn(batch, 4, generator=generator),
        motion_rtm=torch.randn(batch, 4, generator=generator),
        dynamic=torch.randint(0, 2, (batch,), generator=generator),
        weight=torch.ones(batch),
    )


def interleaved_ms(
    runs: dict[str, Callable[[], object]], repeats: int, clock: Callable[[], float] = time.perf_counter
) -> dict[str, tuple[float, float]]:
    """name -> (median, min) ms. The runs alternate, so a busy machine slows each of them alike."""
    times: dict[str, list[float]] = {name: [] for name in runs}
    for run in runs.values():
        run()  # warm-up
    for _ in range(repeats):
        for name, run in runs.items():
            start = clock()
            run()
            times[name].append((clock() - start) * 1e3)
    return {name: (statistics.median(values), min(values)) for name, values in times.items()}


def forward_runs(models: dict[str, nn.Module], inputs: ModelInputs) -> dict[str, Callable[[], object]]:
    def run(model: nn.Module) -> Callable[[], object]:
        def forward() -> object:
            with torch.no_grad():
                return model(inputs)

        return forward

    return {name: run(model) for name, model in models.items()}


def gflops(model: nn.Module, inputs: ModelInputs) -> float:
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(inputs)
    return counter.get_total_flops() / 1e9


def train_step(config: ModelConfig, batch: int, generator: torch.Generator) -> Callable[[], None]:
    """One optimisation step (forward, loss, backward, Adam) of a fresh model on a fixed batch."""
    model, criterion = build_model(config).train(), build_criterion(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    inputs = random_inputs(batch, config.points_per_frame, generator)
    targets = random_targets(batch, 2 * config.points_per_frame, generator)

    def step() -> None:
        loss = criterion(model(inputs), targets, inputs.valid)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return step


def plain_concatenation(model: nn.Module) -> nn.Module:
    """A copy of an M²-Track whose segmentation layer concatenates the global feature per point."""
    plain = copy.deepcopy(model)
    plain.segmentation.fuse = ConcatLinear(plain.segmentation.fuse)
    return plain


def show(label: str, timings: dict[str, tuple[float, float]]) -> None:
    cells = [f"{name} {median:7.1f} (min {low:6.1f})" for name, (median, low) in timings.items()]
    print(f"    {label}: " + "  ".join(cells) + " ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cpu-time", action="store_true", help="1 thread, its CPU time instead of wall time")
    args = parser.parse_args()
    torch.set_num_threads(1 if args.cpu_time else args.threads)
    clock = time.thread_time if args.cpu_time else time.perf_counter
    generator = torch.Generator().manual_seed(0)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, fp32, "
        f"{'thread CPU' if args.cpu_time else 'wall'} time, median (and min) of {args.repeats}; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    for preset in ("paper", "cpu"):
        for kind in ("m2track", "mvanilla"):
            torch.manual_seed(0)
            config = model_preset(preset, kind=kind)
            model = build_model(config).eval()
            n = config.points_per_frame
            models = {"as built": model, "BN folded": fold_batchnorm(model)}
            one = random_inputs(1, n, generator)
            flops = f"{gflops(model, one):.3f} GFLOPs/pair"
            if kind == "m2track":
                models["plain concat"] = plain_concatenation(model)
                flops += f" (plain concatenation {gflops(models['plain concat'], one):.3f})"
            params = sum(p.numel() for p in model.parameters())
            print(f"{preset} {kind}, {n}+{n} points: {params / 1e6:.3f} M parameters, {flops}")
            for batch in (1, 8):
                show(
                    f"B={batch}",
                    interleaved_ms(
                        forward_runs(models, random_inputs(batch, n, generator)), args.repeats, clock
                    ),
                )
            if preset == "cpu":
                show(
                    "training step B=32",
                    interleaved_ms({"": train_step(config, 32, generator)}, args.repeats, clock),
                )


if __name__ == "__main__":
    main()
