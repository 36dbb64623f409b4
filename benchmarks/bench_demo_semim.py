"""SEMIM's settings at the demo's sizes, on data the demo does not report (another seed).

``make demo`` (seed 0) prints the pre-trained and the SEMIM model side by side. Choosing SEMIM's
settings on that table would tune the figure on the data that reports it, so this script runs
the demo's job on the sets of another seed (``--seed``, 1 by default: simulated with seeds
10 * seed + 0, 1, 2, as the demo does) and compares SEMIM settings there:

- ``pre-trained``: the demo's pre-trained model (its pseudo labels on the unlabelled set);
- ``product``: SEMIM with the demo's settings (cli.demo_command.DemoConfig.semim_overrides);
- each ``--variant NAME JSON``: the same job with the JSON's SemimConfig keys on top, fine-tuning
  the same pre-trained model (only its mixed stage and labelling run again).

Each is scored as the demo scores it (Cars, One Pass Evaluation): on the unlabelled set the labels
the job stored, on the test set the model labels anew. Run each variant in its own process to use
two cores (the product's run first: the variants start from its pre-trained model):

    .venv/bin/python benchmarks/bench_demo_semim.py --root benchmarks/out/demo_semim
    .venv/bin/python benchmarks/bench_demo_semim.py --root benchmarks/out/demo_semim --threads 1 \\
        --variant lambda1 '{"unlabelled_weight": 1.0}'

Each process prints its rows (``RESULT name unlabelled S P test S P``) and writes ROOT/NAME.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from autolabel.atomic_file import write_atomic
from autolabel.semi.config import merged_overrides
from cli.demo_command import CATEGORY, LABELLED, TEST, UNLABELLED, DemoConfig, simulate_sets
from storage.layout import open_store

PRODUCT = "product"


def scores(evaluation_metrics: dict[str, float]) -> list[float]:
    return [round(evaluation_metrics["success"], 2), round(evaluation_metrics["precision"], 2)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, default=Path("benchmarks/out/demo_semim"))
    parser.add_argument("--seed", type=int, default=1, help="data and training seed (the demo reports seed 0)")
    parser.add_argument("--variant", nargs=2, metavar=("NAME", "JSON"), default=None,
                        help="a variant's name and its SemimConfig overrides (default: the product's run)")  # fmt: skip
    parser.add_argument("--threads", type=int, default=None, help="torch threads of training and tracking")
    parser.add_argument("--frames", type=int, default=DemoConfig.frames, help="sweeps per sequence (the demo's)")
    parser.add_argument("--epochs", type=int, default=DemoConfig.epochs, help="epochs per stage (the demo's)")
    parser.add_argument("--steps-per-epoch", type=int, default=DemoConfig.steps_per_epoch)
    args = parser.parse_args()
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    if args.threads is not None:
        os.environ["AUTOLABEL_TORCH_THREADS"] = str(args.threads)
    from flows.evaluate import evaluate  # Prefect loads in seconds
    from flows.semim import semim

    demo = DemoConfig(frames=args.frames, epochs=args.epochs, steps_per_epoch=args.steps_per_epoch, seed=args.seed)
    overrides = demo.semim_overrides()
    if args.threads is not None:
        overrides = merged_overrides(overrides, {"train": {"threads": args.threads}})
    store = open_store(args.root / "store")
    root = str(store.root)
    name = args.variant[0] if args.variant else PRODUCT
    began = time.perf_counter()
    rows: dict[str, list[float]] = {}
    if args.variant is None:
        for summary in simulate_sets(store, args.root, demo):
            print(summary, flush=True)
        result = semim(LABELLED, UNLABELLED, "cpu", overrides, run_id=PRODUCT, store_root=root)
        pseudo = evaluate(UNLABELLED, predictions_run_id=result.pseudo_run_id, category=CATEGORY,
                          run_id="eval-unlabelled-pre-trained", store_root=root)  # fmt: skip
        test = evaluate(TEST, model_id=result.pretrained_model, category=CATEGORY, run_id="eval-test-pre-trained",
                        store_root=root)  # fmt: skip
        rows["pre-trained"] = scores(pseudo.metrics) + scores(test.metrics)
    else:
        overrides = merged_overrides(overrides, json.loads(args.variant[1]))
        result = semim(LABELLED, UNLABELLED, "cpu", overrides, pretrained_model=f"{PRODUCT}.pretrain", run_id=name,
                       store_root=root)  # fmt: skip
    labels = evaluate(UNLABELLED, predictions_run_id=result.label_run_id, category=CATEGORY,
                      run_id=f"eval-unlabelled-{name}", store_root=root)  # fmt: skip
    test = evaluate(TEST, model_id=result.model_id, category=CATEGORY, run_id=f"eval-test-{name}", store_root=root)
    rows[name] = scores(labels.metrics) + scores(test.metrics)
    for row, (us, up, ts, tp) in rows.items():
        print(f"RESULT {row} unlabelled {us} {up} test {ts} {tp}", flush=True)
    record = {"seed": args.seed, "variant": name, "overrides": overrides, "rows": rows,
              "minutes": round((time.perf_counter() - began) / 60, 1)}  # fmt: skip
    write_atomic(args.root / f"{name}.json", json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
