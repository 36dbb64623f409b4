"""Label efficiency and ablation of SEMIM on the simulated benchmark (the paper's 'KITTI Cars with
different label ratios' table and its SEMIM ablation), `cpu` preset.

Training sequences and test sequences are simulated with different seeds. At each label ratio
the first ceil(ratio * N) training sequences keep their labels and the others keep only each
object's first box. Supervised M²-Track* (the SEMIM pre-training stage) and SEMIM (pseudo
labels of the pre-trained model, then mixed training from scratch) are trained on the same
number of optimiser steps, so SEMIM's gain is not more compute; 100 % is supervised on
everything. Every model tracks every test Car from its first box (OPE Success / Precision).

The ablation at one ratio (``--ablation-ratio``) trains the mixed stage four ways: pseudo
labels alone (no cycle loss, no delete-cut-paste), + cycle loss, + delete-cut-paste, both
(= SEMIM). Checkpoints are kept under --out, so a rerun picks up where it stopped.

    .venv/bin/python benchmarks/bench_label_efficiency.py --out benchmarks/out/label_efficiency
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import torch

from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import LabelledSequence
from autolabel.metrics import OPEReport, format_comparison, plot_curves, report_to_dict
from autolabel.semi.config import SemimConfig, semim_preset
from autolabel.semi.pipeline import mixed_train, pretrain, pseudo_label
from autolabel.semi.pseudo_label import first_boxes_of, label_statistics
from autolabel.sim.simulate import simulate_dataset
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.engine import evaluate
from autolabel.train.pairs import build_pair_specs

CATEGORY = "Car"
ABLATION = {
    "pseudo labels only": {"cycle": False, "dcp": False},
    "+ cycle loss": {"cycle": True, "dcp": False},
    "+ delete-cut-paste": {"cycle": False, "dcp": True},
    "SEMIM (both)": {"cycle": True, "dcp": True},
}


def simulated(root: Path, sequences: int, frames: int, seed: int) -> list[LabelledSequence]:
    """Simulate once (kept between runs of the script), then read through the KITTI reader."""
    if not (root / "label_02").is_dir() or len(list_kitti_sequences(root)) < sequences:
        simulate_dataset(root, sequences, frames, seed)
    return [read_kitti_sequence(root, name) for name in list_kitti_sequences(root)[:sequences]]


def stage_config(config: SemimConfig, sequences: list[LabelledSequence], steps: int, max_per_epoch: int) -> SemimConfig:
    """``config`` with epochs (and their learning-rate decay) chosen so one stage takes ``steps`` steps."""
    pairs = build_pair_specs(sequences, replace(config.train.pairs, categories=(CATEGORY,)))
    per_epoch = max(1, min(steps, max_per_epoch, math.ceil(len(pairs) / config.train.batch_size)))
    epochs = max(1, math.ceil(steps / per_epoch))
    train = replace(config.train, max_steps_per_epoch=per_epoch, lr_decay_epochs=max(1, epochs * 2 // 3))
    return replace(config, pretrain_epochs=epochs, mixed_epochs=epochs, train=train)


def finished(checkpoint: Path) -> Path:
    """The marker of a training stage that ran to its end."""
    return checkpoint.with_suffix(".done")


def score(checkpoint: Path, test: list[LabelledSequence]) -> OPEReport:
    loaded = load_checkpoint(checkpoint)
    return evaluate(loaded.model, test, loaded.search_config, categories=(CATEGORY,))


def brief(report: OPEReport) -> str:
    return f"success {report.mean.success:.1f} precision {report.mean.precision:.1f} ({report.mean.tracks} tracks)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/label_efficiency"))
    parser.add_argument("--train-sequences", type=int, default=20)
    parser.add_argument("--test-sequences", type=int, default=6)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--ratios", type=float, nargs="+", default=[0.05, 0.2, 0.5])
    parser.add_argument("--steps", type=int, default=480, help="optimiser steps of every training stage")
    parser.add_argument("--max-steps-per-epoch", type=int, default=60)
    parser.add_argument("--ablation-ratio", type=float, default=0.2, help="ratio of the ablation; 0: none")
    parser.add_argument("--variants", nargs="+", default=list(ABLATION), choices=list(ABLATION),
                        help="ablation variants to train at --ablation-ratio (the others are scored when trained)")
    parser.add_argument("--skip-full", action="store_true", help="leave out supervised training at 100 %%")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    started = time.perf_counter()

    train_set = simulated(args.out / "train", args.train_sequences, args.frames, seed=303)
    test_set = simulated(args.out / "test", args.test_sequences, args.frames, seed=404)
    base = semim_preset("cpu")
    base = replace(base, categories=(CATEGORY,), train=replace(base.train, threads=args.threads))
    reports: dict[str, dict[str, OPEReport]] = {}
    ablation: dict[str, OPEReport] = {}
    minutes: dict[str, float] = {}
    pseudo_stats: dict[str, dict[str, float]] = {}

    def timed(name: str, make: Callable[..., Path], *args: object, **kwargs: object) -> Path:
        begun = time.perf_counter()
        path = make(*args, **kwargs)
        minutes[name] = (time.perf_counter() - begun) / 60
        print(f"{name}: {minutes[name]:.1f} min", flush=True)
        finished(path).touch()  # a stage killed half-way leaves a checkpoint, but no marker
        return path

    for ratio in args.ratios if args.skip_full else [*args.ratios, 1.0]:
        n_labelled = max(1, math.ceil(ratio * len(train_set) - 1e-9))
        labelled, rest = train_set[:n_labelled], train_set[n_labelled:]
        tag = f"{round(ratio * 100)}%"
        folder = args.out / f"ratio-{round(ratio * 100):03d}"
        config = stage_config(base, labelled, args.steps, args.max_steps_per_epoch)
        supervised = folder / "pretrained.pt"
        if not finished(supervised).is_file():
            timed(f"supervised {tag}", pretrain, labelled, config, supervised, progress=False)
        frames = sum(len(t) for s in labelled for t in s.tracks if t.category == CATEGORY)
        column = f"{tag} ({n_labelled} seq, {frames} frames)"
        reports.setdefault("M²-Track* (supervised)", {})[column] = score(supervised, test_set)
        print(f"{column} supervised: {brief(reports['M²-Track* (supervised)'][column])}", flush=True)
        if not rest:
            continue
        unlabelled = [first_boxes_of(s) for s in rest]
        pseudo = pseudo_label(supervised, unlabelled, config, progress=False)
        pseudo_stats[tag] = label_statistics(pseudo)
        mixed_config = stage_config(base, labelled + pseudo, args.steps, args.max_steps_per_epoch)
        variants = ABLATION if math.isclose(ratio, args.ablation_ratio) else {"SEMIM (both)": ABLATION["SEMIM (both)"]}
        for name, parts in variants.items():
            slug = name.split(" (")[0].replace("+ ", "plus-").replace(" ", "-")
            path = folder / f"mixed-{slug}.pt"
            if name not in args.variants and not finished(path).is_file():
                continue  # left to another process (see --variants)
            variant = replace(
                mixed_config,
                cycle_weight=mixed_config.cycle_weight if parts["cycle"] else 0.0,
                motion_augment=replace(mixed_config.motion_augment,
                                       probability=mixed_config.motion_augment.probability if parts["dcp"] else 0.0),
            )  # fmt: skip
            if not finished(path).is_file():
                timed(f"{name} {tag}", mixed_train, labelled, pseudo, variant, path, supervised, progress=False)
            report = score(path, test_set)
            if parts["cycle"] and parts["dcp"]:
                reports.setdefault("M²-Track* w/ SEMIM", {})[column] = report
            if variants is ABLATION:
                ablation[name] = report
            print(f"{column} {name}: {brief(report)}", flush=True)

    lines = ["| method | " + " | ".join(next(iter(reports.values())).keys()) + " |"]
    columns = list(reports["M²-Track* (supervised)"].keys())
    lines.append("|---" * (len(columns) + 1) + "|")
    for method, by_column in reports.items():
        cells = [f"{by_column[c].mean.success:.1f} / {by_column[c].mean.precision:.1f}" if c in by_column else "–"
                 for c in columns]  # fmt: skip
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    table = "Success / Precision on the test Cars\n" + "\n".join(lines)
    if ablation:
        table += f"\n\nAblation at {round(args.ablation_ratio * 100)}% labelled:\n" + format_comparison(ablation)
    print(table)
    if "SEMIM (both)" in ablation:
        plot_curves(ablation["SEMIM (both)"], args.out / "semim-curves.png")
    summary = {
        "settings": vars(args) | {"out": str(args.out)},
        "minutes": minutes,
        "total_minutes": (time.perf_counter() - started) / 60,
        "pseudo_labels": pseudo_stats,
        "reports": {m: {c: report_to_dict(r)["mean"] for c, r in by.items()} for m, by in reports.items()},
        "ablation": {name: report_to_dict(r)["mean"] for name, r in ablation.items()},
    }
    (args.out / "label_efficiency.json").write_text(json.dumps(summary, indent=2))
    (args.out / "label_efficiency.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
