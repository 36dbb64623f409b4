"""Label efficiency and ablation of SEMIM on the simulated benchmark (the paper's 'KITTI Cars with
different label ratios' table and its SEMIM ablation), `cpu` preset, over several training seeds.

Training sequences and test sequences are simulated with different seeds (``--test-seed``: a test set
that no choice of settings has seen; the data split is fixed;
``--seeds`` are training seeds: weights, pair order, augmentation). At each label ratio the first
ceil(ratio * N) training sequences keep their labels and the others keep only each object's first
box. Every model tracks every test Car from its first box (OPE Success / Precision).

Rows (label_efficiency_table.METHODS), per ratio and seed:
- ``supervised``: M²-Track* on the labelled sequences (= SEMIM's pre-training stage), ``--steps`` steps;
- ``control``: the same for SEMIM's number of steps, the compute-matched control: the mixed
  stage's steps (``--steps / labelled_fraction``, so it sees its labelled pairs as often), plus the
  pre-training steps when the tuned SEMIM fine-tunes the pre-trained model (``--tuned-init
  parent``: its model has been trained for both);
- ``semim_paper``: SEMIM with the paper's pseudo labels and weights (the model's forward tracking,
  every pseudo pair weighing lambda = 0.1) on the cpu network;
- ``semim``: SEMIM as tuned here (``semim_preset("cpu")``: the offline labeller's pseudo labels, each
  pair weighed lambda x its confidence) with lambda = ``--tuned-weight``, its mixed stage starting
  from the pre-trained model (``--tuned-init parent``) or a new one (``scratch``, the paper's),
  with delete-cut-paste and without the cycle loss, three quarters of each batch labelled pairs
  (TUNED_PARTS).
At 100 % there is nothing unlabelled: that column has the supervised row only. The ablation at
``--ablation-ratios`` (0: none) trains the mixed stage with neither, either or both of the cycle
loss and delete-cut-paste, and the other variants of ABLATION, for every seed.

The models do not depend on the test set: ``--checkpoints-from`` another run's ``--out`` tests the
stages that run trained on this run's test set instead of training them again (to choose a recipe
on one test set and report it on another).

Stages are a work queue under --out: a process claims a stage by creating its ``.claim`` file
(holding its process id), marks it ``.done`` when its checkpoint and test report are written, and
takes the next stage whose inputs are ready; the same command started again resumes, taking over the
stages whose process is gone. Start the same command in several processes to share the work (one thread each
on a 2-core machine); whichever finds everything done writes ``benchmarks/results/label_efficiency.json``
(``--results``: one row per method, fraction and seed; its plot beside it, .png) and prints the table
(label_efficiency_table).

    .venv/bin/python benchmarks/bench_label_efficiency.py --threads 1 &
    .venv/bin/python benchmarks/bench_label_efficiency.py --threads 1
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from label_efficiency_table import METHODS, ResultRow, format_table, plot_table, write_results  # this folder

from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import LabelledSequence, Track
from autolabel.metrics import format_comparison
from autolabel.semi.config import PSEUDO_LABELLERS, SemimConfig, semim_preset
from autolabel.semi.pipeline import mixed_train, pretrain, pseudo_label
from autolabel.semi.pseudo_label import first_boxes_of
from autolabel.semi.pseudo_quality import pseudo_label_quality, score_pseudo_boxes
from autolabel.sim.simulate import simulate_dataset
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.engine import evaluate
from autolabel.train.pairs import build_pair_specs

CATEGORY = "Car"
MATCHED_SOURCES = 32
"""Source draws of the matched delete-cut-paste variant (MotionAugmentConfig.source_candidates)."""
METHOD_PARTS = {"cycle": True, "dcp": True, "sources": 1, "init": None, "labelled": None}
"""The mixed stage with both of SEMIM's parts, the cycle loss and delete-cut-paste, as the cpu
preset has them (the tuned row until 25 Dec); ``init`` None: ``--tuned-init``; ``labelled`` None:
the preset's labelled share of a mixed batch (half)."""
TUNED_PARTS = METHOD_PARTS | {"cycle": False, "labelled": 0.75}
"""The tuned mixed stage (the ``semim`` row): delete-cut-paste without the cycle loss, three
quarters of each batch labelled pairs; chosen among "both", "+ delete-cut-paste" and this on the
seed-404 test set at 20 % (benchmarks/results/label_efficiency.md), scored on seed 505."""
ABLATION = {
    "pseudo labels only": METHOD_PARTS | {"cycle": False, "dcp": False},
    "+ cycle loss": METHOD_PARTS | {"dcp": False},
    "+ delete-cut-paste": METHOD_PARTS | {"cycle": False},
    "both": METHOD_PARTS,
    "both with matched sources": METHOD_PARTS | {"sources": MATCHED_SOURCES},
    "both fine-tuning the pre-trained model": METHOD_PARTS | {"init": "parent"},
    "both training a new model": METHOD_PARTS | {"init": "scratch"},
}
"""The mixed stage with neither, either or both of SEMIM's parts (half of each batch labelled),
with delete-cut-paste pasting the best-seen of MATCHED_SOURCES source objects instead of a random
one, and with its weights starting from the pre-trained model (``mixed_init="parent"``) or a new one."""


@dataclass(frozen=True)
class Stage:
    """One training run: ``method`` (a table row, or "ablation") at ``ratio`` with training seed ``seed``."""

    method: str
    ratio: float
    seed: int
    root: Path
    variant: str = ""  # an ABLATION key

    @property
    def folder(self) -> Path:
        return self.root / f"seed-{self.seed}" / f"ratio-{round(self.ratio * 100):03d}"

    @property
    def checkpoint(self) -> Path:
        slug = re.sub(r"[^a-z0-9]+", "-", self.variant.replace("+ ", "plus-")) if self.variant else self.method
        return self.folder / f"{slug}.pt"

    @property
    def name(self) -> str:
        return f"{self.method}{' ' + self.variant if self.variant else ''} {round(self.ratio * 100)}% seed {self.seed}"

    def marker(self, suffix: str) -> Path:
        return self.checkpoint.with_suffix(suffix)


def simulated(root: Path, sequences: int, frames: int, seed: int) -> list[LabelledSequence]:
    """Simulate once (kept between runs of the script), then read through the KITTI reader."""
    if not (root / "label_02").is_dir() or len(list_kitti_sequences(root)) < sequences:
        simulate_dataset(root, sequences, frames, seed)
    return [read_kitti_sequence(root, name) for name in list_kitti_sequences(root)[:sequences]]


def stage_config(
    config: SemimConfig, sequences: list[LabelledSequence], steps: int, max_per_epoch: int
) -> tuple[SemimConfig, int]:
    """``config`` with epochs (and their learning-rate decay) chosen so one stage takes about ``steps``
    steps; -> (config, the steps it takes)."""
    pairs = build_pair_specs(sequences, replace(config.train.pairs, categories=(CATEGORY,)))
    per_epoch = max(1, min(steps, max_per_epoch, math.ceil(len(pairs) / config.train.batch_size)))
    epochs = max(1, math.ceil(steps / per_epoch))
    train = replace(config.train, max_steps_per_epoch=per_epoch, lr_decay_epochs=max(1, epochs * 2 // 3))
    return replace(config, pretrain_epochs=epochs, mixed_epochs=epochs, train=train), epochs * per_epoch


def labelled_count(ratio: float, train_sequences: int) -> int:
    """How many of the training sequences keep their labels at ``ratio`` (at least one)."""
    return max(1, math.ceil(ratio * train_sequences - 1e-9))


def plan(args: argparse.Namespace) -> list[Stage]:
    """Every stage, ratio by ratio in the order given (each ratio's seeds together, so a run cut
    short has whole columns), the ablation after its ratio's table rows, 100 % last; of the table's
    rows those in --methods, and always the supervised one (every SEMIM stage starts from it)."""
    rows = [m for m in ("supervised", "semim", "semim_paper", "control") if m in args.methods or m == "supervised"]
    stages = []
    for r in args.ratios:
        for seed in args.seeds:
            stages += [Stage(method, r, seed, args.out) for method in rows]
        if any(math.isclose(r, a) for a in args.ablation_ratios):
            stages += [Stage("ablation", r, seed, args.out, v) for seed in args.seeds for v in args.ablation_variants]
    return stages + [Stage("supervised", 1.0, seed, args.out) for seed in args.seeds]


def claim(stage: Stage) -> bool:
    """True when this process now owns ``stage``: its claim file, holding this process's id, is
    linked into place atomically (so a reader never finds it empty)."""
    stage.checkpoint.parent.mkdir(parents=True, exist_ok=True)
    mine = stage.marker(f".claim.{os.getpid()}.tmp")
    mine.write_text(str(os.getpid()))
    try:
        os.link(mine, stage.marker(".claim"))
    except FileExistsError:
        return False
    finally:
        mine.unlink()
    return True


def release_stale_claims(stages: list[Stage]) -> None:
    """Remove the claims of unfinished stages whose process is gone (killed, or a session ended),
    so that the queue resumes; the work queue runs on one machine."""
    for stage in stages:
        path = stage.marker(".claim")
        if not path.is_file() or stage.marker(".done").is_file():
            continue
        holder = path.read_text().strip()
        if not holder.isdigit() or not Path(f"/proc/{holder}").exists():
            print(f"resuming {stage.name}: its claim by process {holder or '?'} is stale")
            path.unlink(missing_ok=True)


def write_pickle(path: Path, value: object) -> None:
    temporary = path.with_suffix(path.suffix + f".{os.getpid()}.tmp")
    temporary.write_bytes(pickle.dumps(value))
    temporary.replace(path)


def method_config(base: SemimConfig, method: str, seed: int, tuned_weight: float, tuned_init: str) -> SemimConfig:
    """The SEMIM settings of a row on the cpu network, with training seed ``seed``."""
    config = replace(base, train=replace(base.train, seed=seed))
    if method == "semim_paper":  # the paper's pseudo labels and weights (semim_preset("paper"))
        return replace(config, pseudo_labeller="forward", pseudo_weighting="uniform", unlabelled_weight=0.1)
    if method in ("semim", "ablation"):
        return replace(config, unlabelled_weight=tuned_weight, mixed_init=tuned_init)
    return config


def default_mixed_steps(args: argparse.Namespace, base: SemimConfig) -> int:
    """The mixed stage's steps when --mixed-steps is not given: as many labelled pairs as the
    pre-training's --steps showed, at the mixed batch's labelled share."""
    return round(args.steps / (base.labelled_fraction or 1.0))


def control_steps(args: argparse.Namespace, mixed_steps: int) -> int:
    """The control's steps: as many as the tuned SEMIM's model was trained for (its mixed stage, and
    the pre-training too when the mixed stage fine-tunes the pre-trained model)."""
    return mixed_steps + (args.steps if args.tuned_init == "parent" else 0)


def pseudo_labels_for(
    stage: Stage, rest: list[LabelledSequence], config: SemimConfig, model: Path | None = None, tag: str = ""
) -> list[LabelledSequence]:
    """The pseudo labels of ``rest`` by the stage's labeller with ``model`` (default: the seed's
    pre-trained model), cached in the stage's folder as pseudo-LABELLER{tag}.pkl."""
    model = model or stage.folder / "supervised.pt"
    cache = stage.folder / f"pseudo-{config.pseudo_labeller}{tag}.pkl"
    if cache.is_file():
        tracks: list[tuple[Track, ...]] = pickle.loads(cache.read_bytes())
        return [LabelledSequence(s.sequence, t) for s, t in zip(rest, tracks, strict=True)]
    pseudo = pseudo_label(model, [first_boxes_of(s) for s in rest], config, progress=False)
    write_pickle(cache, [p.tracks for p in pseudo])
    return pseudo


def reuse_stage(stage: Stage, trained: Path) -> dict | None:
    """Link the model (and the pseudo labels) of ``stage`` from the run whose --out is ``trained``
    into this run's folder; -> that stage's report (its minutes and steps), None when it has none."""
    source = replace(stage, root=trained)
    if not source.marker(".done").is_file():
        return None
    for path in [source.checkpoint, *source.folder.glob("pseudo-*.pkl")]:
        target = stage.folder / path.name
        if not target.exists():
            os.link(path, target)
    return pickle.loads(source.marker(".report.pkl").read_bytes())


def with_parts(mixed: SemimConfig, parts: dict) -> SemimConfig:
    """``mixed`` (a mixed stage's settings) with the parts of TUNED_PARTS or an ABLATION variant."""
    motion = replace(mixed.motion_augment, source_candidates=parts["sources"],
                     probability=mixed.motion_augment.probability if parts["dcp"] else 0.0)  # fmt: skip
    return replace(mixed, cycle_weight=mixed.cycle_weight if parts["cycle"] else 0.0, motion_augment=motion,
                   mixed_init=parts["init"] or mixed.mixed_init,
                   labelled_fraction=parts["labelled"] or mixed.labelled_fraction)  # fmt: skip


def run_stage(stage: Stage, args: argparse.Namespace, train_set: list[LabelledSequence],
              test_set: list[LabelledSequence], base: SemimConfig) -> None:  # fmt: skip
    reused = reuse_stage(stage, args.checkpoints_from) if args.checkpoints_from else None
    if reused is not None:
        finish_stage(stage, test_set, reused["minutes"], reused["steps"])
        return
    n_labelled = labelled_count(stage.ratio, len(train_set))
    labelled, rest = train_set[:n_labelled], train_set[n_labelled:]
    config = method_config(base, stage.method, stage.seed, args.tuned_weight, args.tuned_init)
    mixed_steps = args.mixed_steps or default_mixed_steps(args, base)
    begun = time.perf_counter()
    if stage.method in ("supervised", "control"):
        wanted = args.steps if stage.method == "supervised" else control_steps(args, mixed_steps)
        planned, steps = stage_config(config, labelled, wanted, args.max_steps_per_epoch)
        pretrain(labelled, planned, stage.checkpoint, progress=False)
    else:
        pretraining, pretrained_steps = stage_config(config, labelled, args.steps, args.max_steps_per_epoch)
        pseudo = pseudo_labels_for(stage, rest, pretraining)
        # The mixed stage's epochs cover its labelled pairs as often as pre-training did.
        mixed, steps = stage_config(config, labelled, mixed_steps, args.max_steps_per_epoch)
        mixed = with_parts(mixed, ABLATION.get(stage.variant, TUNED_PARTS))
        mixed_train(labelled, pseudo, mixed, stage.checkpoint, stage.folder / "supervised.pt", progress=False)
        steps += pretrained_steps if mixed.mixed_init == "parent" else 0  # the steps its model has had
    finish_stage(stage, test_set, (time.perf_counter() - begun) / 60, steps)


def finish_stage(stage: Stage, test_set: list[LabelledSequence], minutes: float, steps: int) -> None:
    """Test the stage's checkpoint on every test Car, write its report, mark it done and say so."""
    loaded = load_checkpoint(stage.checkpoint)
    report = evaluate(loaded.model, test_set, loaded.search_config, categories=(CATEGORY,))
    write_pickle(stage.marker(".report.pkl"), {"report": report, "minutes": minutes, "steps": steps})
    stage.marker(".done").touch()  # a stage killed half-way leaves a claim, but no marker
    print(f"{stage.name}: {steps} steps, {minutes:.1f} min, success {report.mean.success:.1f} "
          f"precision {report.mean.precision:.1f} ({report.mean.tracks} tracks)", flush=True)  # fmt: skip


def ready(stage: Stage) -> bool:
    """A mixed stage needs its seed and ratio's pre-trained model; the others need nothing."""
    return stage.method in ("supervised", "control") or (stage.folder / "supervised.done").is_file()


def pseudo_label_table(stages: list[Stage], train_set: list[LabelledSequence]) -> str:
    """The quality of the pseudo labels the mixed stages trained on, per labeller, ratio and seed,
    against the unlabelled sequences' hidden truth (autolabel.semi.pseudo_quality)."""
    lines = ["| labeller | labelled | seed | boxes | mean IoU | IoU > 0.5 | mean confidence | Spearman |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for folder, ratio, seed in sorted({(s.folder, s.ratio, s.seed) for s in stages if s.method != "supervised"}):
        rest = train_set[labelled_count(ratio, len(train_set)) :]
        for labeller in PSEUDO_LABELLERS:
            cache = folder / f"pseudo-{labeller}.pkl"
            if not cache.is_file():
                continue
            tracks = pickle.loads(cache.read_bytes())
            pseudo = [LabelledSequence(s.sequence, t) for s, t in zip(rest, tracks, strict=True)]
            q = pseudo_label_quality(score_pseudo_boxes(rest, pseudo))
            lines.append(f"| {labeller} | {round(ratio * 100)} % | {seed} | {q['boxes']:.0f} | {q['mean_iou']:.3f} | "
                         f"{q['share_good'] * 100:.1f} % | {q['mean_score']:.3f} | {q['spearman']:.2f} |")  # fmt: skip
    return "\n".join(lines)


def assemble(args: argparse.Namespace, stages: list[Stage], train_set: list[LabelledSequence]) -> None:
    """Write the results file and print the table, the ablation and the pseudo labels' quality."""
    results = {s: pickle.loads(s.marker(".report.pkl").read_bytes()) for s in stages}
    rows = [
        ResultRow(
            s.method,
            s.ratio,
            s.seed,
            results[s]["steps"],
            results[s]["report"].mean.success,
            results[s]["report"].mean.precision,
        )  # fmt: skip
        for s in stages
        if s.method != "ablation"
    ]
    write_results(rows, args.results)
    plot_table(rows, args.results.with_suffix(".png"))
    table = format_table(rows)
    for ratio in args.ablation_ratios:
        for seed in args.seeds:
            at = [s for s in stages if s.seed == seed and math.isclose(s.ratio, ratio)]
            ablation = {s.variant: results[s]["report"] for s in at if s.method == "ablation"}
            tuned = [results[s]["report"] for s in at if s.method == "semim"]
            if ablation:  # beside the tuned row when it was trained too
                heading = f"\n\nAblation at {round(ratio * 100)}% labelled, seed {seed}:\n"
                table += heading + format_comparison(ablation | ({"SEMIM (tuned)": tuned[0]} if tuned else {}))
    table += "\n\nPseudo labels of the unlabelled training sequences against their hidden truth:\n\n"
    table += pseudo_label_table(stages, train_set)
    minutes = sum(r["minutes"] for r in results.values())
    table += f"\n\n{len(stages)} stages, {minutes:.0f} min of pseudo-labelling and training in all (tests not counted)"
    print(table)
    (args.out / "label_efficiency.md").write_text(table + "\n")


def argument_parser(description: str = __doc__) -> argparse.ArgumentParser:
    """The options of this benchmark (bench_semim_budget.py adds its own to them)."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/label_efficiency"))
    parser.add_argument("--results", type=Path, default=Path("benchmarks/results/label_efficiency.json"))
    parser.add_argument("--train-sequences", type=int, default=20)
    parser.add_argument("--test-sequences", type=int, default=6)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (data fixed)")
    parser.add_argument("--ratios", type=float, nargs="+", default=[0.05, 0.2, 0.5])
    parser.add_argument("--steps", type=int, default=480, help="optimiser steps of supervised training")
    parser.add_argument(
        "--mixed-steps",
        type=int,
        default=None,
        help="steps of the mixed stage and the control (default: --steps / labelled fraction)",
    )
    parser.add_argument("--tuned-weight", type=float, default=1.0,
                        help="lambda of the tuned SEMIM (pairs weigh lambda x their confidence)")  # fmt: skip
    parser.add_argument("--tuned-init", choices=("parent", "scratch"), default="parent",
                        help="the tuned mixed stage starts from the pre-trained model, or a new one")  # fmt: skip
    parser.add_argument("--test-seed", type=int, default=505,
                        help="test sequences' simulation seed (505: no choice was made on it; 404 before)")  # fmt: skip
    parser.add_argument("--max-steps-per-epoch", type=int, default=60)
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS),
                        help="the table's rows to train (default: all; supervised is always trained)")  # fmt: skip
    parser.add_argument("--ablation-ratios", type=float, nargs="+", default=[0.2],
                        help="ratios of the ablation (0: none)")  # fmt: skip
    parser.add_argument(
        "--ablation-variants",
        nargs="+",
        choices=list(ABLATION),
        default=list(ABLATION),
        metavar="VARIANT",
        help=f"variants of the ablation (default: all: {list(ABLATION)})",
    )
    parser.add_argument("--checkpoints-from", type=Path, default=None, metavar="OUT",
                        help="test the stages done under that run's --out here instead of training them")  # fmt: skip
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--report-only", action="store_true",
                        help="train nothing: write the results and the table from the stages done so far")  # fmt: skip
    return parser


def benchmark_data(args: argparse.Namespace) -> tuple[list[LabelledSequence], list[LabelledSequence], SemimConfig]:
    """-> (training sequences, test sequences, the cpu SEMIM settings on Cars), simulated once."""
    torch.set_num_threads(args.threads)
    train_set = simulated(args.out / "train", args.train_sequences, args.frames, seed=303)
    test_folder = args.out / ("test" if args.test_seed == 404 else f"test-{args.test_seed}")  # 404: as before
    test_set = simulated(test_folder, args.test_sequences, args.frames, seed=args.test_seed)
    base = semim_preset("cpu")
    return train_set, test_set, replace(base, categories=(CATEGORY,), train=replace(base.train, threads=args.threads))


def work_through(stages: list[Stage], run: Callable[[Stage], None], ready: Callable[[Stage], bool] = ready) -> None:
    """Run every stage not done yet, once ``ready`` says its inputs are, sharing them with other
    processes through the claims; returns when all are done (by this process or others)."""
    release_stale_claims(stages)
    while True:
        pending = [s for s in stages if not s.marker(".done").is_file()]
        if not pending:
            return
        stage = next((s for s in pending if ready(s) and claim(s)), None)
        if stage is None:
            time.sleep(10)  # the rest is claimed by other processes or waits for their models
            continue
        run(stage)


def main() -> None:
    args = argument_parser().parse_args()
    train_set, test_set, base = benchmark_data(args)
    stages = plan(args)
    if args.report_only:
        done = [s for s in stages if s.marker(".done").is_file()]
        for stage in stages:
            if stage not in done:
                print(f"not run yet: {stage.name}")
        assemble(args, done, train_set)
        return
    work_through(stages, lambda stage: run_stage(stage, args, train_set, test_set, base))
    assemble(args, stages, train_set)


if __name__ == "__main__":
    main()
