"""The label-efficiency table from per-seed results: means, standard deviations and which
differences count (more than twice their standard error), and their plot. Used by
bench_label_efficiency.py; also runs on its own over results files (``--plot``: the PNG too;
``--write``: the rows of all of them in one file, a later file's row replacing an earlier one's of
the same method, fraction and seed, e.g. to add a column run on its own):

    .venv/bin/python benchmarks/label_efficiency_table.py benchmarks/results/label_efficiency.json
    .venv/bin/python benchmarks/label_efficiency_table.py benchmarks/results/label_efficiency.json \
        benchmarks/out/le505/le50.json --write benchmarks/results/label_efficiency.json \
        --plot benchmarks/results/label_efficiency.png
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

METHODS = ("supervised", "control", "semim_paper", "semim")
"""The table's rows: supervised; supervised for SEMIM's step count (the compute-matched control);
SEMIM with the paper's weights and pseudo labels; SEMIM as tuned for this CPU."""
LABELS = {
    "supervised": "M²-Track* (supervised)",
    "control": "supervised, SEMIM's steps (control)",
    "semim_paper": "SEMIM, the paper's recipe",
    "semim": "SEMIM, tuned",
}
COMPARISONS = (("semim", "control"), ("semim", "supervised"), ("semim_paper", "control"), ("semim", "semim_paper"))


@dataclass(frozen=True)
class ResultRow:
    """One trained model's score: what the results file holds, one row per (method, fraction, seed)."""

    method: str
    labelled_fraction: float
    seed: int
    steps: int
    success: float
    precision: float


@dataclass(frozen=True)
class Cell:
    """A method at one labelled fraction over its seeds: Success mean, sample sd and count."""

    mean: float
    sd: float
    n: int

    @property
    def standard_error(self) -> float:
        return self.sd / math.sqrt(self.n) if self.n > 1 else math.inf


def cells(rows: list[ResultRow], metric: str = "success") -> dict[tuple[str, float], Cell]:
    grouped: dict[tuple[str, float], list[float]] = {}
    for row in rows:
        grouped.setdefault((row.method, row.labelled_fraction), []).append(getattr(row, metric))
    return {
        key: Cell(statistics.fmean(v), statistics.stdev(v) if len(v) > 1 else 0.0, len(v)) for key, v in grouped.items()
    }


def difference(a: Cell, b: Cell) -> tuple[float, float, bool]:
    """(mean a - mean b, its standard error, whether it exceeds twice that error)."""
    error = math.sqrt(a.standard_error**2 + b.standard_error**2)
    gap = a.mean - b.mean
    return gap, error, abs(gap) > 2 * error


def paired_difference(rows: list[ResultRow], a: str, b: str, fraction: float) -> tuple[float, float, int] | None:
    """Success of ``a`` minus ``b`` seed by seed (both rows of a seed share its data and initial
    weights): (mean gap, its standard error, seeds); None without two common seeds."""
    by_seed = {(r.method, r.seed): r.success for r in rows if math.isclose(r.labelled_fraction, fraction)}
    gaps = [by_seed[a, seed] - by_seed[b, seed] for (m, seed) in by_seed if m == a and (b, seed) in by_seed]
    if len(gaps) < 2:
        return None
    return statistics.fmean(gaps), statistics.stdev(gaps) / math.sqrt(len(gaps)), len(gaps)


def format_table(rows: list[ResultRow]) -> str:
    """Success and Precision (mean ± sd over seeds) per method and fraction, then the comparisons."""
    fractions = sorted({row.labelled_fraction for row in rows})
    success, precision = cells(rows, "success"), cells(rows, "precision")
    head = [f"{round(f * 100)} %" for f in fractions]
    lines = ["| method | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    for method in METHODS:
        out = []
        for fraction in fractions:
            s, p = success.get((method, fraction)), precision.get((method, fraction))
            text = "–" if s is None or p is None else f"{s.mean:.1f} ± {s.sd:.1f} / {p.mean:.1f} ± {p.sd:.1f} ({s.n})"
            out.append(text)
        lines.append(f"| {LABELS[method]} | " + " | ".join(out) + " |")
    lines += ["", "Success differences (mean ± standard error; counts: |gap| > 2 SE)", ""]
    lines += ["| comparison | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    for a, b in COMPARISONS:
        out = []
        for fraction in fractions:
            left, right = success.get((a, fraction)), success.get((b, fraction))
            if left is None or right is None:
                out.append("–")
                continue
            gap, error, counts = difference(left, right)
            out.append(f"{gap:+.1f} ± {error:.1f}" + (" **counts**" if counts else ""))
        lines.append(f"| {a} − {b} | " + " | ".join(out) + " |")
    lines += ["", "The same differences seed by seed (mean ± standard error of the per-seed gaps; counts: > 2 SE)", ""]
    lines += ["| comparison | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    for a, b in COMPARISONS:
        out = []
        for fraction in fractions:
            paired = paired_difference(rows, a, b, fraction)
            if paired is None:
                out.append("–")
                continue
            gap, error, _ = paired
            out.append(f"{gap:+.1f} ± {error:.1f}" + (" **counts**" if abs(gap) > 2 * error else ""))
        lines.append(f"| {a} − {b} | " + " | ".join(out) + " |")
    return "Success / Precision on the test Cars, mean ± sd over training seeds (n)\n\n" + "\n".join(lines)


def write_results(rows: list[ResultRow], path: Path) -> None:
    """The per-seed rows as a JSON list (the issue's results file), atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(json.dumps([asdict(row) for row in rows], indent=1) + "\n")
    temporary.replace(path)


def read_results(path: Path) -> list[ResultRow]:
    return [ResultRow(**row) for row in json.loads(path.read_text())]


def merge_results(files: list[list[ResultRow]]) -> list[ResultRow]:
    """The rows of all ``files``, a later file's row replacing an earlier one's of the same method,
    labelled fraction and seed; ordered by method (METHODS), fraction and seed."""
    merged = {(row.method, row.labelled_fraction, row.seed): row for rows in files for row in rows}
    order = {method: i for i, method in enumerate(METHODS)}
    return sorted(merged.values(), key=lambda r: (order.get(r.method, len(order)), r.labelled_fraction, r.seed))


def plot_table(rows: list[ResultRow], path: Path) -> None:
    """Left: Success per method against the labelled fraction (lines: means, dots: seeds). Right:
    SEMIM (tuned, the paper's) minus the control seed by seed, mean ± 2 standard errors."""
    fractions = sorted({row.labelled_fraction for row in rows})
    where = {f: i for i, f in enumerate(fractions)}  # evenly spaced columns, as in the table
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for method in METHODS:
        mine = [r for r in rows if r.method == method]
        if not mine:
            continue
        means = cells(mine)
        xs = sorted(f for m, f in means if m == method)
        line = left.plot([where[f] for f in xs], [means[method, f].mean for f in xs], marker="o", label=LABELS[method])
        left.scatter([where[r.labelled_fraction] for r in mine], [r.success for r in mine], s=12, alpha=0.5,
                     color=line[0].get_color())  # fmt: skip
    for offset, method in ((-0.06, "semim"), (0.06, "semim_paper")):
        paired = [(f, paired_difference(rows, method, "control", f)) for f in fractions]
        paired = [(f, p) for f, p in paired if p is not None]
        if paired:
            right.errorbar([where[f] + offset for f, _ in paired], [p[0] for _, p in paired],
                           yerr=[2 * p[1] for _, p in paired], marker="o", capsize=4, linestyle="none",
                           label=f"{LABELS[method]} − control (± 2 SE)")  # fmt: skip
    right.axhline(0, color="red", linestyle=":")
    for axis, label in ((left, "OPE Success, test Cars"), (right, "Success gap, seed by seed")):
        axis.set_xticks(range(len(fractions)), [f"{round(f * 100)} %" for f in fractions])
        axis.set_xlim(-0.5, len(fractions) - 0.5)
        axis.set_xlabel("labelled training sequences")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    figure.suptitle("Label efficiency on the simulated benchmark, cpu preset (dots: training seeds)")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path, nargs="+", help="results files (later rows replace earlier ones)")
    parser.add_argument("--plot", type=Path, default=None, help="also write the plot to this PNG")
    parser.add_argument("--write", type=Path, default=None, help="also write the merged rows to this results file")
    args = parser.parse_args()
    rows = merge_results([read_results(path) for path in args.results])
    if args.write:
        write_results(rows, args.write)
    print(format_table(rows))
    if args.plot:
        plot_table(rows, args.plot)


if __name__ == "__main__":
    main()
