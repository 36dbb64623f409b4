"""Several learning curves (bench_learning_curve.py's curve.json files) in one table and one PNG.

    .venv/bin/python benchmarks/plot_learning_curves.py benchmarks/out/lc90/cpu benchmarks/out/lc90/cpu-wide \
        benchmarks/out/lc90/mvanilla --out benchmarks/results/learning_curves

Writes OUT.md (per run and budget: samples, training minutes, median one-step centre and yaw error,
Success / Precision, training loss; runs that differ only in seed side by side, with their
spread) and OUT.png (centre error and Success against samples seen, log
scale, with ICP's Success and zero motion's centre error for reference). A run's plateau is where a
doubling of samples last improved its centre error by less than 5 %: the table marks it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

PLATEAU_GAIN = 0.05


def load(folder: Path) -> dict:
    return json.loads((folder / "curve.json").read_text())


def plateau(curve: list[dict]) -> int | None:
    """Samples at the first budget from which no later doubling improved the centre error by 5 % or more."""
    errors = [row["one_step"]["all"]["centre_m"] for row in curve]
    for start in range(len(curve)):
        if all(errors[i + 1] > errors[i] * (1 - PLATEAU_GAIN) for i in range(start, len(curve) - 1)):
            return curve[start]["samples"] if start < len(curve) - 1 else None
    return None


def table(runs: dict[str, dict]) -> str:
    lines = []
    for name, run in runs.items():
        curve = run["curve"]
        flat = plateau(curve)
        icp = run["icp"]
        lines += [
            f"### {name} ({run['settings'].get('preset')} / {run['settings'].get('model')}, {run['amp_dtype']})",
            f"ICP on the same tracks {icp['success']:.1f} / {icp['precision']:.1f}; zero motion's centre error "
            f"{run['zero_motion_centre_m']:.3f} m; plateau (no later doubling gains 5 %): "
            + (f"from {flat:,} samples" if flat else "not reached"),
            "",
            "| samples | train min | centre m | yaw deg | Success / Precision | loss |",
            "|---|---|---|---|---|---|",
        ]
        for row in curve:
            step, track = row["one_step"]["all"], row["tracking"]
            lines.append(
                f"| {row['samples']:,} | {row['train_minutes']:.1f} | {step['centre_m']:.3f} | {step['yaw_deg']:.2f} "
                f"| {track['success']:.1f} / {track['precision']:.1f} | {row['losses'].get('loss', float('nan')):.3f} |"
            )
        lines.append("")
    return "\n".join(lines)


def seed_spread(runs: dict[str, dict]) -> str:
    """Runs of one preset, model and schedule that differ only in seed: their figures side by side at
    each budget they share, and the largest difference between seeds (what one seed's figure can be off by)."""
    groups: dict[tuple, list[str]] = {}
    for name, run in runs.items():
        key = tuple(run["settings"].get(k) for k in ("preset", "model", "max_samples", "lr", "amp"))
        groups.setdefault(key, []).append(name)
    lines = []
    for (preset, model, max_samples, *_), names in groups.items():
        if len(names) < 2:
            continue
        seeds = [runs[n]["seeds"]["model"] for n in names]
        budgets = sorted(set.intersection(*({row["samples"] for row in runs[n]["curve"]} for n in names)))
        title = f"### Seeds {', '.join(map(str, seeds))} of {preset} / {model} ({int(max_samples):,}-sample schedule)"
        header = "| samples | centre m by seed | spread | Success by seed | spread |"
        lines += [title, "", header, "|---|---|---|---|---|"]
        for samples in budgets:
            rows = [next(r for r in runs[n]["curve"] if r["samples"] == samples) for n in names]
            centre = [r["one_step"]["all"]["centre_m"] for r in rows]
            success = [r["tracking"]["success"] for r in rows]
            by_seed = " / ".join(f"{c:.3f}" for c in centre), " / ".join(f"{v:.1f}" for v in success)
            lines.append(f"| {samples:,} | {by_seed[0]} | {max(centre) - min(centre):.3f} "
                         f"| {by_seed[1]} | {max(success) - min(success):.1f} |")  # fmt: skip
        lines.append("")
    return "\n".join(lines)


def plot(runs: dict[str, dict], path: Path) -> None:
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, run in runs.items():
        samples = [row["samples"] for row in run["curve"]]
        left.plot(samples, [row["one_step"]["all"]["centre_m"] for row in run["curve"]], marker="o", label=name)
        right.plot(samples, [row["tracking"]["success"] for row in run["curve"]], marker="o", label=name)
    first = next(iter(runs.values()))
    left.axhline(first["zero_motion_centre_m"], color="grey", linestyle="--", label="zero motion")
    left.axhline(0.15, color="red", linestyle=":", label="target 0.15 m")
    right.axhline(first["icp"]["success"], color="grey", linestyle="--", label="ICP")
    right.axhline(first["icp"]["success"] + 20, color="red", linestyle=":", label="ICP + 20")
    for axis, label in ((left, "median one-step centre error (m)"), (right, "OPE Success")):
        axis.set_xscale("log")
        axis.set_xlabel("training samples seen")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    figure.suptitle("Simulated test set (seed 202), one model per curve, 1 CPU thread")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", type=Path, nargs="+", help="folders holding a curve.json")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/learning_curves"))
    args = parser.parse_args()
    runs = {folder.name: load(folder) for folder in args.runs}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    text = table(runs) + "\n" + seed_spread(runs)
    args.out.with_suffix(".md").write_text(text)
    plot(runs, args.out.with_suffix(".png"))
    print(text)


if __name__ == "__main__":
    main()
