"""Label efficiency and ablation of SEMIM on the simulated benchmark (the paper's 'KITTI Cars with
different label ratios' table and its SEMIM ablation), `cpu` preset.

Training sequences and test sequences are simulated with different seeds. At each label ratio
the first ceil(ratio * N) training sequences keep their labels and the others keep only each
object's first box. Every model tracks every test Car from its first box (OPE Success /
Precision).

Protocol, as the paper's: every stage runs the same number of epochs over the labelled pairs.
Supervised M²-Track* (= SEMIM's pre-training stage) takes ``--steps`` optimiser steps; SEMIM's
mixed stage draws ``labelled_fraction`` of each batch from the labelled pairs, so it takes
``--steps / labelled_fraction`` steps to see them as often. Because that is more compute, the
table adds a control row at ``--control-ratios``: supervised training for the mixed stage's
number of steps, so a reader sees what SEMIM gains beyond longer training.

With the cpu preset the mixed stage trains on each pseudo track only up to its first frame
scored below 0.2 (``SemimConfig.pseudo_min_confidence``). Those boxes are clean enough to weigh
as labels, so at ``--full-weight-ratios`` SEMIM also runs with lambda = 1 (the paper: 0.1).

The ablation at one ratio (``--ablation-ratio``) trains the mixed stage four ways: pseudo
labels alone (no cycle loss, no delete-cut-paste), + cycle loss, + delete-cut-paste, both
(= SEMIM).

Stages are a work queue under --out: a process claims a stage by creating its ``.claim``
file, marks it ``.done`` when its checkpoint and test report are written, and takes the next
stage whose inputs are ready. Start the same command in several processes to share the work
(one thread each on a 2-core machine); whichever finds everything done prints the table.

    .venv/bin/python benchmarks/bench_label_efficiency.py --threads 1 &
    .venv/bin/python benchmarks/bench_label_efficiency.py --threads 1
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import LabelledSequence, Track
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
FULL_WEIGHT = "SEMIM, pseudo weight 1"
"""SEMIM with lambda = 1: confident pseudo labels (SemimConfig.pseudo_min_confidence) weigh as labels."""
SUPERVISED, CONTROL, SEMIM = "M²-Track* (supervised)", "supervised, SEMIM's steps (control)", "M²-Track* w/ SEMIM"
SEMIM_FULL = "M²-Track* w/ SEMIM, λ = 1"


@dataclass(frozen=True)
class Stage:
    """One training run of the table: ``kind`` "supervised", "control" or "mixed" (``variant``)."""

    kind: str
    ratio: float
    checkpoint: Path
    variant: str = ""

    @property
    def name(self) -> str:
        return f"{self.kind} {self.variant} {round(self.ratio * 100)}%".replace("  ", " ")

    def marker(self, suffix: str) -> Path:
        return self.checkpoint.with_suffix(suffix)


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


def labelled_count(ratio: float, train_sequences: int) -> int:
    """How many of the training sequences keep their labels at ``ratio`` (at least one)."""
    return max(1, math.ceil(ratio * train_sequences - 1e-9))


def plan(args: argparse.Namespace) -> list[Stage]:
    """Every stage of the table, the long mixed stages early so that processes finish together."""
    folder = {r: args.out / f"ratio-{round(r * 100):03d}" for r in [*args.ratios, 1.0]}
    stages = [Stage("supervised", r, folder[r] / "pretrained.pt") for r in args.ratios]
    for r in args.ratios:
        variants = list(ABLATION) if math.isclose(r, args.ablation_ratio) else ["SEMIM (both)"]
        slugs = {v: v.split(" (")[0].replace("+ ", "plus-").replace(" ", "-") for v in variants}
        stages += [Stage("mixed", r, folder[r] / f"mixed-{slugs[v]}.pt", v) for v in reversed(variants)]
    stages += [Stage("mixed", r, folder[r] / "mixed-SEMIM-lambda-1.pt", FULL_WEIGHT) for r in args.full_weight_ratios]
    stages += [Stage("control", r, folder[r] / "supervised-long.pt") for r in args.control_ratios]
    stages.append(Stage("supervised", 1.0, folder[1.0] / "pretrained.pt"))
    return stages


def claim(stage: Stage) -> bool:
    """True when this process now owns ``stage`` (atomic create of its claim file)."""
    stage.checkpoint.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.close(os.open(stage.marker(".claim"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


def write_pickle(path: Path, value: object) -> None:
    temporary = path.with_suffix(path.suffix + f".{os.getpid()}.tmp")
    temporary.write_bytes(pickle.dumps(value))
    temporary.replace(path)


def pseudo_labels_for(
    folder: Path, supervised: Path, rest: list[LabelledSequence], config: SemimConfig
) -> list[LabelledSequence]:
    """The pre-trained model's pseudo labels of ``rest`` (computed once per ratio, kept as tracks)."""
    cache = folder / "pseudo-tracks.pkl"
    if cache.is_file():
        tracks: list[tuple[Track, ...]] = pickle.loads(cache.read_bytes())
        return [LabelledSequence(s.sequence, t) for s, t in zip(rest, tracks, strict=True)]
    pseudo = pseudo_label(supervised, [first_boxes_of(s) for s in rest], config, progress=False)
    write_pickle(cache, [p.tracks for p in pseudo])
    write_pickle(folder / "pseudo-stats.pkl", label_statistics(pseudo))
    return pseudo


def run_stage(stage: Stage, args: argparse.Namespace, train_set: list[LabelledSequence],
              test_set: list[LabelledSequence], base: SemimConfig) -> None:  # fmt: skip
    n_labelled = labelled_count(stage.ratio, len(train_set))
    labelled, rest = train_set[:n_labelled], train_set[n_labelled:]
    mixed_steps = args.mixed_steps or round(args.steps / (base.labelled_fraction or 1.0))
    begun = time.perf_counter()
    if stage.kind in ("supervised", "control"):
        steps = args.steps if stage.kind == "supervised" else mixed_steps
        pretrain(labelled, stage_config(base, labelled, steps, args.max_steps_per_epoch), stage.checkpoint,
                 progress=False)  # fmt: skip
    else:
        supervised = stage.checkpoint.parent / "pretrained.pt"
        config = stage_config(base, labelled, args.steps, args.max_steps_per_epoch)
        pseudo = pseudo_labels_for(stage.checkpoint.parent, supervised, rest, config)
        # The mixed stage's epochs cover its labelled pairs as often as pre-training did.
        mixed = stage_config(base, labelled, mixed_steps, args.max_steps_per_epoch)
        parts = ABLATION.get(stage.variant, ABLATION["SEMIM (both)"])
        variant = replace(
            mixed,
            unlabelled_weight=1.0 if stage.variant == FULL_WEIGHT else mixed.unlabelled_weight,
            cycle_weight=mixed.cycle_weight if parts["cycle"] else 0.0,
            motion_augment=replace(mixed.motion_augment,
                                   probability=mixed.motion_augment.probability if parts["dcp"] else 0.0),
        )  # fmt: skip
        mixed_train(labelled, pseudo, variant, stage.checkpoint, supervised, progress=False)
    minutes = (time.perf_counter() - begun) / 60
    loaded = load_checkpoint(stage.checkpoint)
    report = evaluate(loaded.model, test_set, loaded.search_config, categories=(CATEGORY,))
    write_pickle(stage.marker(".report.pkl"), {"report": report, "minutes": minutes})
    stage.marker(".done").touch()  # a stage killed half-way leaves a claim, but no marker
    print(f"{stage.name}: {minutes:.1f} min, success {report.mean.success:.1f} "
          f"precision {report.mean.precision:.1f} ({report.mean.tracks} tracks)", flush=True)  # fmt: skip


def ready(stage: Stage) -> bool:
    """A mixed stage needs its ratio's pre-trained model; the others need nothing."""
    return stage.kind != "mixed" or (stage.checkpoint.parent / "pretrained.done").is_file()


def assemble(args: argparse.Namespace, stages: list[Stage], train_sequences: int) -> None:
    """Print and write the table, the ablation and a JSON summary from the stages' reports."""
    results = {s: pickle.loads(s.marker(".report.pkl").read_bytes()) for s in stages}
    reports: dict[str, dict[str, OPEReport]] = {SUPERVISED: {}, SEMIM: {}, SEMIM_FULL: {}, CONTROL: {}}
    ablation: dict[str, OPEReport] = {}
    columns: dict[float, str] = {}
    for stage in stages:
        n_labelled = labelled_count(stage.ratio, train_sequences)
        column = columns.setdefault(stage.ratio, f"{round(stage.ratio * 100)}% ({n_labelled} seq)")
        report = results[stage]["report"]
        if stage.kind == "supervised":
            reports[SUPERVISED][column] = report
        elif stage.kind == "control":
            reports[CONTROL][column] = report
        elif stage.variant == FULL_WEIGHT:
            reports[SEMIM_FULL][column] = report
        else:
            if stage.variant == "SEMIM (both)":
                reports[SEMIM][column] = report
            if math.isclose(stage.ratio, args.ablation_ratio):
                ablation[stage.variant] = report
    ordered = [columns[r] for r in sorted(columns)]
    lines = ["| method | " + " | ".join(ordered) + " |", "|---" * (len(ordered) + 1) + "|"]
    for method, by_column in reports.items():
        cells = [f"{by_column[c].mean.success:.1f} / {by_column[c].mean.precision:.1f}" if c in by_column else "–"
                 for c in ordered]  # fmt: skip
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    table = "Success / Precision on the test Cars\n" + "\n".join(lines)
    if ablation:
        ordered_ablation = {name: ablation[name] for name in ABLATION if name in ablation}
        heading = f"\n\nAblation at {round(args.ablation_ratio * 100)}% labelled:\n"
        table += heading + format_comparison(ordered_ablation)
    print(table)
    if "SEMIM (both)" in ablation:
        plot_curves(ablation["SEMIM (both)"], args.out / "semim-curves.png")
    pseudo = {f"{round(r * 100)}%": pickle.loads(p.read_bytes()) for r in args.ratios
              if (p := args.out / f"ratio-{round(r * 100):03d}" / "pseudo-stats.pkl").is_file()}  # fmt: skip
    summary = {
        "settings": vars(args) | {"out": str(args.out)},
        "minutes": {s.name: results[s]["minutes"] for s in stages},
        "pseudo_labels": pseudo,
        "reports": {m: {c: report_to_dict(r)["mean"] for c, r in by.items()} for m, by in reports.items()},
        "ablation": {name: report_to_dict(r)["mean"] for name, r in ablation.items()},
    }
    (args.out / "label_efficiency.json").write_text(json.dumps(summary, indent=2, default=str))
    (args.out / "label_efficiency.md").write_text(table + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/label_efficiency"))
    parser.add_argument("--train-sequences", type=int, default=20)
    parser.add_argument("--test-sequences", type=int, default=6)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--ratios", type=float, nargs="+", default=[0.05, 0.2, 0.5])
    parser.add_argument("--steps", type=int, default=480, help="optimiser steps of supervised training")
    parser.add_argument("--mixed-steps", type=int, default=None,
                        help="steps of the mixed stage (default: --steps / labelled_fraction)")
    parser.add_argument("--control-ratios", type=float, nargs="*", default=[0.05, 0.2],
                        help="ratios at which supervised training also runs for the mixed stage's steps")
    parser.add_argument("--full-weight-ratios", type=float, nargs="*", default=[0.05, 0.2],
                        help="ratios at which SEMIM also runs with pseudo-label weight lambda = 1")
    parser.add_argument("--max-steps-per-epoch", type=int, default=60)
    parser.add_argument("--ablation-ratio", type=float, default=0.2, help="ratio of the ablation; 0: none")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    train_set = simulated(args.out / "train", args.train_sequences, args.frames, seed=303)
    test_set = simulated(args.out / "test", args.test_sequences, args.frames, seed=404)
    base = semim_preset("cpu")
    base = replace(base, categories=(CATEGORY,), train=replace(base.train, threads=args.threads))
    stages = plan(args)
    while True:
        pending = [s for s in stages if not s.marker(".done").is_file()]
        if not pending:
            break
        stage = next((s for s in pending if ready(s) and claim(s)), None)
        if stage is None:
            time.sleep(10)  # the rest is claimed by other processes or waits for their models
            continue
        run_stage(stage, args, train_set, test_set, base)
    assemble(args, stages, len(train_set))


if __name__ == "__main__":
    main()
