"""The gap between tuned SEMIM and its compute-matched control against the training budget, at one
label ratio: does the gap close as both get more optimiser steps, and where does it cross zero?

At the label-efficiency table's budget (bench_label_efficiency.py: 480 steps of pre-training, 960
of the mixed stage and of the control) tuned SEMIM trails the control at 5 % labels: with one
labelled sequence the model is short of steps, and a mixed batch shows the labelled pairs half as
often. Here the mixed stage and the control get each of ``--budgets`` steps; the pre-trained model
and its pseudo labels stay those of the table (480 steps, linked from its folders, so only the
budget changes). The table's own 960-step stages are the first point of the curve.

Run it after bench_label_efficiency.py has done the ratio (same --out; the stages share its work
queue, so several processes split them):

    .venv/bin/python benchmarks/bench_semim_budget.py --threads 1 --seeds 0 &
    .venv/bin/python benchmarks/bench_semim_budget.py --threads 1 --seeds 0

It writes ``benchmarks/results/semim_budget.json`` (one row per method, budget and seed, the
label-efficiency results' fields), the table ``semim_budget.md`` and the plot ``semim_budget.png``
beside it.
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
import statistics
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
from bench_label_efficiency import Stage, argument_parser, benchmark_data, run_stage, work_through  # noqa: E402
from label_efficiency_table import ResultRow, write_results  # noqa: E402

from autolabel.semi.config import SemimConfig  # noqa: E402

METHODS = ("control", "semim")
"""The two rows compared: supervised for the mixed stage's steps, and SEMIM as tuned."""
PRETRAINING = ("supervised.pt", "supervised.done", "pseudo-offline.pkl", "pseudo-forward.pkl")
"""What a budget's stages share with the label-efficiency table's stage of the same seed and ratio."""


def budget_stages(args: argparse.Namespace, base: SemimConfig) -> dict[Stage, int]:
    """Every stage -> its mixed-stage budget: the table's own stages at its default budget, then
    each of ``--budgets`` (budget by budget, each with every seed, the longer SEMIM run first)."""
    default = round(args.steps / (base.labelled_fraction or 1.0))  # as bench_label_efficiency.run_stage
    stages = {Stage(m, args.ratio, seed, args.out): default for seed in args.seeds for m in METHODS}
    for budget in args.budgets:
        root = args.out / f"budget-{budget}"
        stages |= {Stage(m, args.ratio, seed, root): budget for seed in args.seeds for m in reversed(METHODS)}
    return stages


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


def result_rows(stages: dict[Stage, int]) -> list[ResultRow]:
    """The done stages' scores; ``steps`` is the budget asked for (the stage's epochs round it)."""
    rows = []
    for stage, budget in stages.items():
        if stage.marker(".done").is_file():
            report = pickle.loads(stage.marker(".report.pkl").read_bytes())["report"]
            rows.append(ResultRow(stage.method, stage.ratio, stage.seed, budget, report.mean.success,
                                  report.mean.precision))  # fmt: skip
    return rows


def gaps_by_budget(rows: list[ResultRow]) -> dict[int, list[float]]:
    """Budget -> SEMIM's Success minus the control's, seed by seed (seeds with both rows)."""
    score = {(r.method, r.steps, r.seed): r.success for r in rows}
    gaps: dict[int, list[float]] = {}
    for method, budget, seed in sorted(score):
        if method == "semim" and ("control", budget, seed) in score:
            gaps.setdefault(budget, []).append(score[method, budget, seed] - score["control", budget, seed])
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


def format_budget_table(rows: list[ResultRow]) -> str:
    score = {(r.method, r.steps, r.seed): (r.success, r.precision) for r in rows}
    gaps = gaps_by_budget(rows)
    lines = ["| budget (steps) | seeds | control, Success per seed | SEMIM, tuned | SEMIM − control | mean ± SE |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for budget in sorted({r.steps for r in rows}):
        seeds = sorted({s for m, b, s in score if b == budget})
        cells = []
        for method in METHODS:
            values = [score[method, budget, s] for s in seeds if (method, budget, s) in score]
            cells.append(" / ".join(f"{s:.1f}" for s, _ in values) or "–")
        gap = gaps.get(budget, [])
        spread = f" ± {statistics.stdev(gap) / math.sqrt(len(gap)):.1f}" if len(gap) > 1 else ""
        mean = f"{statistics.fmean(gap):+.1f}{spread}" if gap else "–"
        lines.append(f"| {budget:,} | {', '.join(map(str, seeds))} | {cells[0]} | {cells[1]} | "
                     f"{' / '.join(f'{g:+.1f}' for g in gap) or '–'} | {mean} |")  # fmt: skip
    return "\n".join(lines) + f"\n\n{crossing(gaps)}."


def plot(rows: list[ResultRow], path: Path) -> None:
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for method, label in (("control", "control (supervised)"), ("semim", "SEMIM, tuned")):
        mine = sorted((r.steps, r.success) for r in rows if r.method == method)
        left.scatter([s for s, _ in mine], [v for _, v in mine], alpha=0.5)
        means = {b: statistics.fmean(v for s, v in mine if s == b) for b, _ in mine}
        left.plot(list(means), list(means.values()), marker="o", label=label)
    gaps = gaps_by_budget(rows)
    right.plot(sorted(gaps), [statistics.fmean(gaps[b]) for b in sorted(gaps)], marker="o", color="black")
    for budget, values in gaps.items():
        right.scatter([budget] * len(values), values, color="grey", alpha=0.6)
    right.axhline(0, color="red", linestyle=":")
    budgets = sorted({r.steps for r in rows})
    for axis, label in ((left, "OPE Success, test Cars"), (right, "SEMIM − control (Success)")):
        axis.set_xscale("log", base=2)
        axis.set_xticks(budgets, [f"{b:,}" for b in budgets])
        axis.minorticks_off()
        axis.set_xlabel("optimiser steps of the mixed stage / the control")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    left.legend(fontsize=8)
    figure.suptitle("Label-efficiency benchmark, one labelled sequence of 20 (5 %), cpu preset, dots: seeds")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argument_parser(__doc__)
    parser.add_argument("--ratio", type=float, default=0.05, help="the label ratio of the curve")
    parser.add_argument("--budgets", type=int, nargs="+", default=[1920, 3840], help="steps of the mixed stage")
    parser.set_defaults(results=Path("benchmarks/results/semim_budget.json"))
    args = parser.parse_args()
    train_set, test_set, base = benchmark_data(args)
    stages = budget_stages(args, base)
    if not args.report_only:
        budgets = [stage for stage in stages if stage.root != args.out]  # the table's stages are its own work
        for stage in budgets:
            link_pretraining(stage, args.out)

        def run(stage: Stage) -> None:
            at_budget = argparse.Namespace(**{**vars(args), "mixed_steps": stages[stage]})
            run_stage(stage, at_budget, train_set, test_set, base)

        work_through(budgets, run)
    rows = result_rows(stages)
    write_results(rows, args.results)
    text = format_budget_table(rows)
    args.results.with_suffix(".md").write_text(text + "\n")
    plot(rows, args.results.with_suffix(".png"))
    print(text)


if __name__ == "__main__":
    main()
