"""Domain adaptation on real data: simulated labelled source, real unlabelled targets, with seeds.

Targets (../shared/data): the 10 real KITTI sweeps of kitti-tracking-mini (sequence 0000) and the
real Argoverse 2 pair of av2-sensor-sample (81 objects), each given to the product with every
object's first box only. For each target and training seed, as ``auto-label --adapt`` does:

1. before: the shipped model (or --checkpoint) labels the target (the offline labeller, from each
   first box over the object's labelled span) and is scored against the real labels;
2. SEMIM in offline mode from the shipped model: the simulated dataset that --adapt generates is
   the labelled set, the target the unlabelled one, --adapt's fine-tuning stage
   (flows.auto_label_kitti.fine_tuning) on the target's categories, then the adapted model labels
   the target; scored the same way;
3. the label-free selection that --adapt applies (flows.tasks_select.score_label_runs) picks one of
   the two labellings from the target alone; its pick is scored too.

Seeds change the fine-tuning (train.seed); the data are fixed. Figures: OPE Success / Precision per
category and overall; before is deterministic (one figure), after and selected are mean ± sd.

    .venv/bin/python benchmarks/bench_real_adaptation.py [--seeds 0 1 2] [--out benchmarks/out/real_adaptation]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import time
from pathlib import Path

from autolabel.data.types import CATEGORIES
from autolabel.refine.model_selection import SelectionConfig
from storage.connection import connect
from storage.datasets import list_sequences
from storage.ingest import ingest_kitti
from storage.ingest_av2 import ingest_av2
from storage.layout import Store, open_store
from storage.tracks import read_tracks

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
KITTI = SHARED / "kitti-tracking-mini" / "training"
AV2 = SHARED / "av2-sensor-sample" / "val"
SIM_SEQUENCES, SIM_FRAMES, SIM_SEED = 3, 60, 0  # what auto-label --adapt generates by default


def target_store(out: Path) -> Store:
    """A fresh store with both real targets ingested (datasets kitti-real and av2-real)."""
    shutil.rmtree(out / "store", ignore_errors=True)
    store = open_store(out / "store")
    ingest_kitti(store, KITTI, "kitti-real", sequences=["0000"], progress=False)
    ingest_av2(store, AV2, "av2-real", progress=False)
    return store


def target_categories(store: Store, dataset: str, sequence: str) -> list[str]:
    """The product's categories that the target's labels hold (what --adapt trains on)."""
    found = {t.category for t in read_tracks(connect(store), dataset, sequence, source="ground_truth")}
    return [c for c in CATEGORIES if c in found]


def per_category(metrics: dict[str, float], categories: list[str]) -> dict[str, float]:
    keys = ["success", "precision"] + [f"{m}_{c}" for c in categories for m in ("success", "precision")]
    return {k: metrics[k] for k in keys if k in metrics}


def spread(values: list[float]) -> str:
    return f"{statistics.mean(values):.1f} ± {statistics.stdev(values) if len(values) > 1 else 0.0:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/real_adaptation"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--checkpoint", type=Path, default=None, help="start from this model, not the shipped one")
    args = parser.parse_args()
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    from flows.auto_label import auto_label  # Prefect loads here, not at --help
    from flows.auto_label_kitti import fine_tuning, simulated_dataset
    from flows.evaluate import evaluate
    from flows.pretrained import shipped_model
    from flows.semim import semim
    from flows.tasks_select import Candidate, chosen, score_label_runs

    started = time.perf_counter()
    store = target_store(args.out)
    root = str(store.root)
    shipped = shipped_model(store, args.checkpoint)
    source = simulated_dataset(store, args.out / "sim", SIM_SEQUENCES, SIM_FRAMES, SIM_SEED)
    results: dict[str, dict] = {}
    for dataset in ("kitti-real", "av2-real"):
        [sequence] = [s.name for s in list_sequences(connect(store), dataset)]
        categories = target_categories(store, dataset, sequence)
        starting = Candidate(shipped, f"{dataset}-start")  # labelled once: it is deterministic
        auto_label(dataset, model_id=shipped, run_id=starting.label_run_id, store_root=root)
        before = evaluate(dataset, predictions_run_id=starting.label_run_id, run_id=f"{dataset}-before",
                          store_root=root).metrics  # fmt: skip
        rows: dict[str, list[dict[str, float]]] = {"after": [], "selected": []}
        picks, minutes = [], []
        for seed in args.seeds:
            overrides = fine_tuning("cpu", {"categories": categories, "mode": "offline", "train": {"seed": seed}})
            tic = time.perf_counter()
            run = semim(source, dataset, "cpu", overrides, pretrained_model=shipped, to_end=True,
                        run_id=f"{dataset}-adapt-{seed}", store_root=root)  # fmt: skip
            minutes.append((time.perf_counter() - tic) / 60)
            after = evaluate(dataset, predictions_run_id=run.label_run_id, run_id=f"{dataset}-after-{seed}",
                             store_root=root).metrics  # fmt: skip
            adapted = Candidate(run.model_id, run.label_run_id)
            selection = score_label_runs.fn(store, dataset, sequence, starting, adapted, SelectionConfig())
            kept = chosen(selection, starting, adapted)
            picks.append(selection.choice)
            rows["after"].append(per_category(after, categories))
            rows["selected"].append(per_category(before if kept is starting else after, categories))
        results[dataset] = {"categories": categories, "before": per_category(before, categories),
                            "after": rows["after"], "selected": rows["selected"], "choices": picks,
                            "adapt_minutes": minutes}  # fmt: skip
        print(f"\n{dataset} ({sequence}), Success / Precision; after and selected: mean ± sd over seeds {args.seeds}")
        print(f"{'':<14}{'before':>16}{'after':>26}{'selected':>26}")
        for key in ("", *[f"_{c}" for c in categories]):
            s, p = f"success{key}", f"precision{key}"
            if s not in before:
                continue
            cells = [f"{before[s]:.1f} / {before[p]:.1f}"] + [
                f"{spread([r[s] for r in rows[name]])} / {spread([r[p] for r in rows[name]])}"
                for name in ("after", "selected")
            ]
            print(f"{key.strip('_') or 'all':<14}{cells[0]:>16}{cells[1]:>26}{cells[2]:>26}")
        # Did the label-free pick match the truth (the better Success), and what did it cost at worst?
        better = ["adapted" if r["success"] > before["success"] else "starting" for r in rows["after"]]
        agreed = sum(p == b for p, b in zip(picks, better, strict=True))
        worst = min(r["success"] - before["success"] for r in rows["selected"])
        results[dataset].update(agreed=agreed, worst_selected_minus_before=worst)
        print(f"selection kept: {picks}; it agreed with the truth in {agreed} of {len(picks)}; selected - before "
              f"Success at worst {worst:+.1f}; adaptation took {spread(minutes)} min per seed")
    summary = {"settings": {k: str(v) for k, v in vars(args).items()}, "shipped_model": shipped,
               "results": results, "minutes": (time.perf_counter() - started) / 60}  # fmt: skip
    (args.out / "real_adaptation.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.out / 'real_adaptation.json'} in {summary['minutes']:.1f} min")


if __name__ == "__main__":
    main()
