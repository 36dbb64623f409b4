"""The gap between tuned SEMIM and its compute-matched control against the training budget, at one
label ratio: does the gap close as both get more optimiser steps, and where does it cross zero?

At the label-efficiency table's budget (bench_label_efficiency.py: 480 steps of pre-training, 960
of the mixed stage and of the control) tuned SEMIM trails the control at 5 % labels: with one
labelled sequence the model is short of steps, and a mixed batch shows the labelled pairs half as
often. Here the mixed stage and the control get each of ``--budgets`` steps; the pre-trained model
and its pseudo labels stay those of the table (480 steps, linked from its folders, so only the
budget changes). The table's own 960-step stages are the first point of the curve (or, where
they are not under --out, the rows of its results file given as ``--table-results``). With
``--tuned-init parent`` (the table's tuned recipe: the mixed stage fine-tunes the pre-trained model)
the control gets the pre-training's steps too, and the curve's steps are each model's in all.

Run it after bench_label_efficiency.py has done the ratio (same --out; the stages share its work
queue, so several processes split them):

    .venv/bin/python benchmarks/bench_semim_budget.py --threads 1 --seeds 0 &
    .venv/bin/python benchmarks/bench_semim_budget.py --threads 1 --seeds 0

``--relabel`` adds a third row at each budget B: SEMIM in two rounds, the second relabelling. Round
1 is the tuned SEMIM stage of budget B / 2; its model labels the unlabelled sequences again (the
offline labeller) and is fine-tuned (``mixed_init="parent"``) on those labels for the other B / 2
steps. So its pseudo labels come from a model trained for half the budget, where the one-round row
keeps the pre-trained model's. The table gives both rounds' pseudo-label quality against the hidden
truth.

It writes ``--results`` (default ``benchmarks/results/semim_budget.json``: one row per method,
budget and seed, the label-efficiency results' fields, of the stages done under ``--out``), the
table (.md) and the plot (.png) beside it. Runs on machines of other numerics (bf16 autocast where
the CPU has native bf16, float32 elsewhere) belong in separate --out folders and results files.
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
import statistics
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
from bench_label_efficiency import (  # noqa: E402
    TUNED_PARTS,
    Stage,
    argument_parser,
    benchmark_data,
    control_steps,
    default_mixed_steps,
    finish_stage,
    labelled_count,
    method_config,
    pseudo_labels_for,
    ready,
    run_stage,
    stage_config,
    with_parts,
    work_through,
)
from label_efficiency_table import ResultRow, read_results, write_results  # noqa: E402

from autolabel.data.types import LabelledSequence  # noqa: E402
from autolabel.semi.config import SemimConfig  # noqa: E402
from autolabel.semi.pipeline import mixed_train  # noqa: E402
from autolabel.semi.pseudo_quality import pseudo_label_quality, score_pseudo_boxes  # noqa: E402

METHODS = ("control", "semim")
"""The two rows compared: supervised for the mixed stage's steps, and SEMIM as tuned."""
RELABELLED = "semim_relabelled"
"""SEMIM in two rounds of half the budget each, the second on pseudo labels of the first's model."""
RELABEL_TAG = "-round-2"
"""The relabelled pseudo labels' cache: pseudo-offline-round-2.pkl in the stage's folder."""
PRETRAINING = ("supervised.pt", "supervised.done", "pseudo-offline.pkl", "pseudo-forward.pkl")
"""What a budget's stages share with the label-efficiency table's stage of the same seed and ratio."""


@dataclass(frozen=True)
class Budget:
    """A stage's steps: its mixed stage's (the control: as many as its SEMIM's model has in all,
    bench_label_efficiency.control_steps) and those of the pre-trained model it starts from."""

    mixed: int
    pretraining: int

    def total(self, args: argparse.Namespace) -> int:
        """The steps its model was trained for: the mixed stage's, and the pre-training's when fine-tuning."""
        return control_steps(argparse.Namespace(**{**vars(args), "steps": self.pretraining}), self.mixed)


def budget_stages(args: argparse.Namespace, base: SemimConfig) -> dict[Stage, Budget]:
    """Every stage -> its budget: the table's own stages at its default budget, then each of
    ``--budgets`` (budget by budget, each with every seed, the longer SEMIM run first).

    ``--scaled``: at mixed budget M the SEMIM stage fine-tunes a model of its own, pre-trained for
    M x (the table's pre-training / mixed steps); its control (as many steps in all) is the one the
    fixed-pretraining curve trains for that total, in that curve's folder, so the two curves share it.
    """
    default = default_mixed_steps(args, base)
    stages = {Stage(m, args.ratio, seed, args.out): Budget(default, args.steps) for seed in args.seeds for m in METHODS}
    methods = (*reversed(METHODS), *((RELABELLED,) if args.relabel else ()))
    for budget in args.budgets:
        root = args.out / f"budget-{budget}"
        if not args.scaled:
            stages |= {Stage(m, args.ratio, seed, root): Budget(budget, args.steps) for seed in args.seeds
                       for m in methods}  # fmt: skip
            continue
        pretraining = round(budget * args.steps / default)
        control = Budget(budget + pretraining - args.steps, args.steps)
        own = args.out / f"budget-{budget}-scaled"
        for seed in args.seeds:
            stages[Stage("supervised", args.ratio, seed, own)] = Budget(0, pretraining)
            stages[Stage("semim", args.ratio, seed, own)] = Budget(budget, pretraining)
            stages[Stage("control", args.ratio, seed, args.out / f"budget-{control.mixed}")] = control
    return stages


def first_round(stage: Stage, budget: int, default: int, table_root: Path) -> Stage:
    """The relabelled stage's round 1: the one-round SEMIM stage of half its budget."""
    half = budget // 2
    return Stage("semim", stage.ratio, stage.seed, table_root if half == default else table_root / f"budget-{half}")


def run_relabelled(
    stage: Stage,
    parent: Stage,
    budget: int,
    args: argparse.Namespace,
    train_set: list[LabelledSequence],
    test_set: list[LabelledSequence],
    base: SemimConfig,
) -> None:
    """Round 2: the round-1 model's pseudo labels, then that model fine-tuned on them for budget / 2 steps."""
    n_labelled = labelled_count(stage.ratio, len(train_set))
    labelled, rest = train_set[:n_labelled], train_set[n_labelled:]
    config = method_config(base, "semim", stage.seed, args.tuned_weight, tuned_init="parent")
    begun = time.perf_counter()
    pseudo = pseudo_labels_for(stage, rest, config, model=parent.checkpoint, tag=RELABEL_TAG)
    mixed, steps = stage_config(config, labelled, budget - budget // 2, args.max_steps_per_epoch)
    mixed = with_parts(mixed, TUNED_PARTS | {"init": "parent"})  # round 1's recipe (run_stage's)
    mixed_train(labelled, pseudo, mixed, stage.checkpoint, parent.checkpoint, progress=False)
    finish_stage(stage, test_set, (time.perf_counter() - begun) / 60, steps)


def pseudo_quality_lines(
    stages: dict[Stage, Budget], train_set: list[LabelledSequence], args: argparse.Namespace
) -> list[str]:
    """The quality of the pseudo labels the SEMIM stages trained on (mean IoU with the hidden
    truth): those of each pre-trained model, and for a relabelled stage its round 2's."""
    rest = train_set[labelled_count(args.ratio, len(train_set)) :]
    lines, seen = [], set()
    for stage, budget in stages.items():
        if stage.method not in ("semim", RELABELLED):
            continue
        rounds = [(f"the {budget.pretraining:,}-step pre-trained model", "")]
        if stage.method == RELABELLED:
            rounds = [(f"round 1 ({rounds[0][0]})", ""), ("round 2 (the round-1 model)", RELABEL_TAG)]
        for name, tag in rounds:
            cache = stage.folder / f"pseudo-offline{tag}.pkl"
            if not cache.is_file():
                continue
            file_id = (status := cache.stat()).st_ino, status.st_dev
            if file_id not in seen:  # a budget's hard link to the table's labels counts once
                seen.add(file_id)
                tracks = pickle.loads(cache.read_bytes())
                pseudo = [LabelledSequence(s.sequence, t) for s, t in zip(rest, tracks, strict=True)]
                q = pseudo_label_quality(score_pseudo_boxes(rest, pseudo))
                lines.append(f"- {ROW_LABELS[stage.method]}, {budget.total(args):,} steps, seed "
                             f"{stage.seed}, pseudo labels of {name}: mean IoU {q['mean_iou']:.3f}, "
                             f"{q['share_good'] * 100:.1f} % above 0.5, Spearman {q['spearman']:.2f}")  # fmt: skip
    return lines


def link_pretraining(stage: Stage, table_root: Path) -> None:
    """Hard-link the table's pre-trained model and pseudo labels of the stage's seed and ratio into
    its folder (they are written once and never change)."""
    source = Stage("supervised", stage.ratio, stage.seed, table_root).folder
    if not (source / "supervised.done").is_file():
        raise SystemExit(f"{source}: no pre-trained model; run bench_label_efficiency.py for this ratio and seed first")
    stage.folder.mkdir(parents=True, exist_ok=True)
    for name in PRETRAINING:
        if (source / name).is_file() and not (stage.folder / name).exists():
            os.link(source / name, stage.folder / name)


def result_rows(stages: dict[Stage, Budget], args: argparse.Namespace) -> list[ResultRow]:
    """The done stages' scores (the compared rows); ``steps`` is the steps each model was trained
    for (the budget asked, and the pre-training when the tuned SEMIM fine-tunes; epochs round them)."""
    rows = []
    for stage, budget in stages.items():
        if stage.method in ROW_LABELS and stage.marker(".done").is_file():
            report = pickle.loads(stage.marker(".report.pkl").read_bytes())["report"]
            rows.append(ResultRow(stage.method, stage.ratio, stage.seed, budget.total(args),
                                  report.mean.success, report.mean.precision))  # fmt: skip
    return rows


def with_table_rows(rows: list[ResultRow], table: list[ResultRow], ratio: float) -> list[ResultRow]:
    """``rows`` and, for every seed the curve has no table-budget stage of, the label-efficiency
    results' control and tuned SEMIM rows at ``ratio`` (the same stages, scored by that run)."""
    have = {(r.method, r.steps, r.seed) for r in rows}
    return rows + [r for r in table if r.method in METHODS and r.labelled_fraction == ratio
                   and (r.method, r.steps, r.seed) not in have]  # fmt: skip


def gaps_by_budget(rows: list[ResultRow], method: str = "semim") -> dict[int, list[float]]:
    """Budget -> ``method``'s Success minus the control's, seed by seed (seeds with both rows)."""
    score = {(r.method, r.steps, r.seed): r.success for r in rows}
    gaps: dict[int, list[float]] = {}
    for name, budget, seed in sorted(score):
        if name == method and ("control", budget, seed) in score:
            gaps.setdefault(budget, []).append(score[name, budget, seed] - score["control", budget, seed])
    return gaps


def crossing(gaps: dict[int, list[float]]) -> str:
    """Where the mean gap changes sign, interpolated linearly in log2(steps), or that it does not."""
    points = sorted((b, statistics.fmean(g)) for b, g in gaps.items())
    for (b0, g0), (b1, g1) in zip(points, points[1:], strict=False):
        if g0 < 0 <= g1 or g0 > 0 >= g1:
            where = math.log2(b0) + (0 - g0) / (g1 - g0) * (math.log2(b1) - math.log2(b0))
            return f"the mean gap crosses zero near {2**where:,.0f} steps (between {b0:,} and {b1:,})"
    if len(points) < 2:
        return "one budget only: no trend"
    (b0, g0), (b1, g1) = points[0], points[-1]
    slope = (g1 - g0) / (math.log2(b1) - math.log2(b0))
    text = f"the mean gap does not cross zero between {b0:,} and {b1:,} steps ({slope:+.1f} per doubling"
    if slope * g1 < 0:  # heading for zero: where the same slope would reach it (an extrapolation)
        text += f"; at that slope it would cross near {b1 * 2 ** (-g1 / slope):,.0f} steps"
    return text + ")"


ROW_LABELS = {"control": "control", "semim": "SEMIM, tuned", RELABELLED: "SEMIM, relabelled"}


def format_budget_table(rows: list[ResultRow]) -> str:
    """Success per seed of each row at each budget, then each SEMIM row's gap to the control."""
    score = {(r.method, r.steps, r.seed): r.success for r in rows}
    methods = [m for m in ROW_LABELS if any(r.method == m for r in rows)]
    semims = [m for m in methods if m != "control"]
    header = ["steps of each model", "seeds", *(f"{ROW_LABELS[m]}, Success per seed" for m in methods),
              *(f"{ROW_LABELS[m]} − control (mean ± SE)" for m in semims)]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for budget in sorted({r.steps for r in rows}):
        seeds = sorted({s for m, b, s in score if b == budget})
        cells = [" / ".join(f"{score[m, budget, s]:.1f}" for s in seeds if (m, budget, s) in score) or "–"
                 for m in methods]  # fmt: skip
        for method in semims:
            gap = gaps_by_budget(rows, method).get(budget, [])
            spread = f" ± {statistics.stdev(gap) / math.sqrt(len(gap)):.1f}" if len(gap) > 1 else ""
            per_seed = " / ".join(f"{g:+.1f}" for g in gap)
            cells.append(f"{per_seed} ({statistics.fmean(gap):+.1f}{spread})" if gap else "–")
        lines.append(f"| {budget:,} | {', '.join(map(str, seeds))} | " + " | ".join(cells) + " |")
    notes = [f"{ROW_LABELS[m]}: {crossing(gaps_by_budget(rows, m))}." for m in semims]
    return "\n".join(lines) + "\n\n" + "\n".join(notes)


def plot(rows: list[ResultRow], path: Path, title: str) -> None:
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for method, label in ROW_LABELS.items():
        mine = sorted((r.steps, r.success) for r in rows if r.method == method)
        if not mine:
            continue
        dots = left.scatter([s for s, _ in mine], [v for _, v in mine], alpha=0.5)
        means = {b: statistics.fmean(v for s, v in mine if s == b) for b, _ in mine}
        left.plot(list(means), list(means.values()), marker="o", label=label, color=dots.get_facecolor()[0])
        gaps = gaps_by_budget(rows, method)
        if method != "control" and gaps:
            right.plot(sorted(gaps), [statistics.fmean(gaps[b]) for b in sorted(gaps)], marker="o", label=label,
                       color=dots.get_facecolor()[0])  # fmt: skip
            for budget, values in gaps.items():
                right.scatter([budget] * len(values), values, color="grey", alpha=0.6)
    right.axhline(0, color="red", linestyle=":")
    right.legend(fontsize=8)
    budgets = sorted({r.steps for r in rows})
    for axis, label in ((left, "OPE Success, test Cars"), (right, "SEMIM − control (Success)")):
        axis.set_xscale("log", base=2)
        axis.set_xticks(budgets, [f"{b:,}" for b in budgets])
        axis.minorticks_off()
        axis.set_xlabel("optimiser steps of each model")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    left.legend(fontsize=8)
    figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argument_parser(__doc__)
    parser.add_argument("--ratio", type=float, default=0.05, help="the label ratio of the curve")
    parser.add_argument("--budgets", type=int, nargs="+", default=[1920, 3840], help="steps of the mixed stage")
    parser.add_argument("--relabel", action="store_true", help="add the two-round row (SEMIM relabelled)")
    parser.add_argument("--scaled", action="store_true",
                        help="SEMIM pre-trains for the table's share of each budget (--tuned-init parent)")  # fmt: skip
    parser.add_argument("--table-results", type=Path,
                        help="label-efficiency results (.json) whose control and tuned SEMIM rows at --ratio are "
                        "the table-budget point where its stages are not under --out")  # fmt: skip
    # The curve was measured so: its one-round SEMIM trains a new model, the control gets the mixed
    # stage's steps, and both are scored on the first test set.
    parser.set_defaults(results=Path("benchmarks/results/semim_budget.json"), tuned_init="scratch", test_seed=404)
    args = parser.parse_args()
    if args.scaled and (args.tuned_init != "parent" or args.relabel):
        parser.error("--scaled is the fine-tuning recipe's curve: give --tuned-init parent, without --relabel")
    train_set, test_set, base = benchmark_data(args)
    stages = budget_stages(args, base)
    default = default_mixed_steps(args, base)
    if not args.report_only:
        budgets = [stage for stage in stages if stage.root != args.out]  # the table's stages are its own work
        for stage in budgets:
            if stages[stage].pretraining == args.steps and stage.method != "control":
                link_pretraining(stage, args.out)

        def run(stage: Stage) -> None:
            budget = stages[stage]
            if stage.method == RELABELLED:
                parent = first_round(stage, budget.mixed, default, args.out)
                run_relabelled(stage, parent, budget.mixed, args, train_set, test_set, base)
                return
            at_budget = argparse.Namespace(**{**vars(args), "steps": budget.pretraining, "mixed_steps": budget.mixed})
            run_stage(stage, at_budget, train_set, test_set, base)

        def inputs_ready(stage: Stage) -> bool:  # round 2 waits for its round 1
            first = first_round(stage, stages[stage].mixed, default, args.out)
            return ready(stage) and (stage.method != RELABELLED or first.marker(".done").is_file())

        work_through(budgets, run, inputs_ready)
    rows = result_rows(stages, args)
    if args.table_results:
        rows = with_table_rows(rows, read_results(args.table_results), args.ratio)
    write_results(rows, args.results)
    text = format_budget_table(rows)
    quality = pseudo_quality_lines(stages, train_set, args)
    if quality:
        text += "\n\nPseudo labels against the unlabelled sequences' hidden truth:\n" + "\n".join(quality)
    args.results.with_suffix(".md").write_text(text + "\n")
    recipe = "fine-tuning the pre-trained model" if args.tuned_init == "parent" else "a new network"
    share = Fraction(args.steps, args.steps + default)  # the pre-training's share of a scaled budget
    recipe += f", which had {share.numerator}/{share.denominator} of each budget" if args.scaled else ""
    plot(rows, args.results.with_suffix(".png"), f"Label-efficiency benchmark at {args.ratio:.0%} labels: tuned "
         f"SEMIM {recipe}\ntest seed {args.test_seed}, cpu preset; dots: seeds")  # fmt: skip
    print(text)


if __name__ == "__main__":
    main()
