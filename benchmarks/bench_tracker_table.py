"""The simulated tracking benchmark: zero motion, ICP, M-Vanilla, M²-Track and M²-Track 3x.

Separate training and test sequences are simulated (different seeds: other streets, traffic
and distractors, all four categories); M²-Track and M-Vanilla are trained with the `cpu`
preset on the training sequences and every tracker follows every test object from its first
box over its labelled span (the standard SOT protocol). Prints the OPE table, writes a JSON
with every number and a PNG of M²-Track 3x's curves.

    .venv/bin/python benchmarks/bench_tracker_table.py --out benchmarks/out/table
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import torch

from autolabel.baselines import IcpTracker, ZeroMotionTracker
from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import LabelledSequence
from autolabel.metrics import OPEReport, format_comparison, plot_curves, report_to_dict
from autolabel.model.config import model_preset
from autolabel.network_tracker import NetworkTracker
from autolabel.sim.simulate import simulate_dataset
from autolabel.tracking import TrackingConfig
from autolabel.train.config import train_preset
from autolabel.train.engine import evaluate_tracker
from autolabel.train.trainer import train


def simulated(root: Path, sequences: int, frames: int, seed: int) -> list[LabelledSequence]:
    """Simulate once (kept between runs of the script), then read through the KITTI reader."""
    if not (root / "label_02").is_dir() or len(list_kitti_sequences(root)) < sequences:
        simulate_dataset(root, sequences, frames, seed)
    return [read_kitti_sequence(root, name) for name in list_kitti_sequences(root)[:sequences]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/table"))
    parser.add_argument("--train-sequences", type=int, default=6)
    parser.add_argument("--test-sequences", type=int, default=3)
    parser.add_argument("--frames", type=int, default=80)
    parser.add_argument("--epochs", type=int, default=12, help="M²-Track epochs")
    parser.add_argument("--mvanilla-epochs", type=int, default=6)
    parser.add_argument("--steps-per-epoch", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 beats 2 for the cpu preset)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    train_set = simulated(args.out / "train", args.train_sequences, args.frames, seed=101)
    test_set = simulated(args.out / "test", args.test_sequences, args.frames, seed=202)
    config = replace(train_preset("cpu"), max_steps_per_epoch=args.steps_per_epoch, threads=args.threads)
    trained: dict[str, tuple[torch.nn.Module, float]] = {}
    for kind, epochs in (("mvanilla", args.mvanilla_epochs), ("m2track", args.epochs)):
        started = time.perf_counter()
        kind_config = replace(config, epochs=epochs, lr_decay_epochs=max(1, epochs * 2 // 3))
        result = train(train_set, "all", model_preset("cpu", kind), kind_config, args.out / f"{kind}-cpu.ckpt")
        trained[kind] = (result.model, time.perf_counter() - started)
        print(f"{kind}: trained {epochs} epochs in {trained[kind][1] / 60:.1f} min", flush=True)

    search = replace(config.search, n_prev=model_preset("cpu").points_per_frame,
                     n_cur=model_preset("cpu").points_per_frame)  # fmt: skip
    single = TrackingConfig(ensemble_frames=2)
    reports: dict[str, OPEReport] = {
        "zero motion": evaluate_tracker(ZeroMotionTracker(), test_set, tracking_config=single),
        "ICP": evaluate_tracker(IcpTracker(), test_set, tracking_config=single),
        "M-Vanilla": evaluate_tracker(NetworkTracker(trained["mvanilla"][0], search), test_set,
                                      tracking_config=single),
        "M²-Track": evaluate_tracker(NetworkTracker(trained["m2track"][0], search), test_set,
                                     tracking_config=single),
        "M²-Track 3x": evaluate_tracker(NetworkTracker(trained["m2track"][0], search), test_set,
                                        tracking_config=TrackingConfig(ensemble_frames=3)),
    }  # fmt: skip
    table = format_comparison(reports)
    print(table)
    plot_curves(reports["M²-Track 3x"], args.out / "m2track-3x-curves.png")
    summary = {
        "settings": vars(args) | {"out": str(args.out)},
        "train_minutes": {kind: seconds / 60 for kind, (_, seconds) in trained.items()},
        "reports": {name: report_to_dict(report)["mean"] | {"per_category": report_to_dict(report)["per_category"]}
                    for name, report in reports.items()},
    }  # fmt: skip
    (args.out / "table.json").write_text(json.dumps(summary, indent=2))
    (args.out / "table.txt").write_text(table + "\n")


if __name__ == "__main__":
    main()
