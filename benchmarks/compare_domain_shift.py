"""Variants of ``--adapt`` side by side on the long-track domain-shift benchmark.

Reads the records that ``bench_domain_shift.py`` writes (``domain_shift.json`` for the product's
--adapt, ``domain_shift-<variant>.json`` for each ``--variant``) and prints, per run (sensor, seed,
sequence) that every record holds, the adapted labels' Success against the pre-trained ones of
the same run, and what the selection kept; then the mean gain over those runs. The pre-trained
labels of a run do not depend on the variant (one model, one target): where two records differ
there by more than 0.05 the runs are not comparable and the script says so::

    .venv/bin/python benchmarks/compare_domain_shift.py benchmarks/results/domain_shift_variants/domain_shift.json \\
        benchmarks/results/domain_shift_variants/domain_shift-window30.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

REPRODUCED = 0.05
"""Success points by which one run's pre-trained labels may differ between records."""


def variant_name(path: Path) -> str:
    """``domain_shift-window30.json`` -> window30; ``domain_shift.json`` -> product."""
    stem = path.stem
    return stem.split("-", 1)[1] if "-" in stem else "product"


def runs_by_key(record: dict) -> dict[tuple[str, int, str], dict]:
    return {(run["sensor"], int(run["seed"]), run["sequence"]): run for run in record["runs"]}


def success(run: dict, labels: str) -> float:
    return float(run["reports"][labels]["mean"]["success"])


def compare(records: dict[str, dict]) -> str:
    """A markdown table: per shared run, pre-trained Success and each variant's adapted (gain) and
    selected Success; a last row of mean gains."""
    keyed = {name: runs_by_key(record) for name, record in records.items()}
    shared = sorted(set.intersection(*(set(runs) for runs in keyed.values())))
    if not shared:
        raise ValueError("the records share no run (sensor, seed, sequence)")
    names = list(records)
    header = ["run", "pre-trained"] + [f"{n}: adapted (gain) / selected" for n in names]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    gains: dict[str, list[float]] = {n: [] for n in names}
    problems = []
    for key in shared:
        pretrained = [success(keyed[n][key], "pre-trained") for n in names]
        if max(pretrained) - min(pretrained) > REPRODUCED:
            problems.append(f"{key}: pre-trained Success differs between records ({', '.join(map(str, pretrained))})")
        cells = [f"{key[0]} seed {key[1]}", f"{pretrained[0]:.1f}"]
        for name in names:
            run = keyed[name][key]
            gain = success(run, "adapted") - success(run, "pre-trained")
            gains[name].append(gain)
            cells.append(f"{success(run, 'adapted'):.1f} ({gain:+.1f}) / {success(run, 'selected'):.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    means = [f"{sum(g) / len(g):+.2f} (better in {sum(x > 0 for x in g)} of {len(g)})" for g in gains.values()]
    lines.append("| mean gain of adapted | | " + " | ".join(means) + " |")
    return "\n".join(lines + [""] + problems)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("records", nargs="+", type=Path, help="domain_shift*.json records of bench_domain_shift.py")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here (markdown)")
    args = parser.parse_args()
    records = {}
    for path in args.records:
        try:
            records[variant_name(path)] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            parser.error(f"{path}: {error}")
    try:
        table = compare(records)
    except (KeyError, ValueError) as error:
        parser.error(f"{', '.join(map(str, args.records))}: {error}")
    print(table)
    if args.out is not None:
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
