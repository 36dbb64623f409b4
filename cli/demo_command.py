"""`autolabel demo`: the whole SEMIM job end to end on embedded defaults, sized for a 2-core laptop.

    autolabel demo --root data/demo

1. simulate three small KITTI-layout sets: labelled, unlabelled (only each object's first box
   is used) and a held-out test set;
2. ingest them into the local Parquet store (ROOT/store) as datasets demo-labelled,
   demo-unlabelled and demo-test;
3. run the ``semim`` flow (Prefect's temporary server, nothing to set up) with the ``cpu``
   preset in offline mode: pre-train on the labelled set, pseudo-label the unlabelled set,
   fine-tune the pre-trained model on both, then auto-label the unlabelled set with it;
4. run the ``evaluate`` flow: on the unlabelled set it scores the labels the job stored (the
   pre-trained model's are SEMIM's pseudo labels, the SEMIM model's are the auto-labels: how good
   they are), on the held-out test set each model labels anew; the labellers without a network
   (zero motion, yaw ICP, registration alone) label both; then print the table;
5. say where the labels, the models and the runs are, and how to look at them.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import typer
from tqdm import tqdm

from autolabel.sim.simulate import simulate_dataset
from storage.ingest import ingest_kitti
from storage.layout import Store, open_store

LABELLED, UNLABELLED, TEST = "demo-labelled", "demo-unlabelled", "demo-test"
CATEGORY = "Car"
MODEL_FREE_ROWS = {"zero motion": "zero-motion", "yaw ICP": "icp", "registration (no model)": "registration"}
"""The table's rows without a network, so that a reader sees what the learned models add."""


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the demo; the defaults finish in about ten minutes on 2 cores."""

    labelled_sequences: int = 2
    unlabelled_sequences: int = 4
    test_sequences: int = 2
    frames: int = 50
    epochs: int = 6
    steps_per_epoch: int = 50
    seed: int = 0

    def semim_overrides(self) -> dict[str, object]:
        """SemimConfig overrides on top of the ``cpu`` preset: offline mode, Cars, shorter stages.

        The mixed stage fine-tunes the pre-trained model (as ``auto-label --adapt`` does): at the
        demo's 300 steps a new network trained from scratch on both sets only caught up with it.
        It starts at the pre-training's last learning rate (the cpu preset's 3e-3 decayed once):
        restarting at 3e-3 lost 1-2 Success of the pre-trained model's on the sets of seeds 1
        and 2 (benchmarks/results/demo_semim.md). Its mixed stage is the label-efficiency table's
        tuned one, chosen on that benchmark's seed-404 test set: no cycle loss, three quarters of
        each batch labelled pairs (benchmarks/results/label_efficiency.md).
        """
        return {
            "mode": "offline",
            "mixed_init": "parent",
            "mixed_lr": 3e-4,
            "cycle_weight": 0.0,
            "labelled_fraction": 0.75,
            "categories": [CATEGORY],
            "pretrain_epochs": self.epochs,
            "mixed_epochs": self.epochs,
            "train": {
                "max_steps_per_epoch": self.steps_per_epoch,
                "lr_decay_epochs": max(1, self.epochs * 2 // 3),
                "seed": self.seed,
            },
        }


def register(app: typer.Typer) -> None:
    """Add ``demo`` to ``app``."""
    app.command("demo")(demo)


def demo(
    root: Path = typer.Option(Path("data/demo"), "--root", help="Folder for the data, the store and the models."),
    labelled_sequences: int = typer.Option(DemoConfig.labelled_sequences, min=1, help="Simulated labelled sequences."),
    unlabelled_sequences: int = typer.Option(DemoConfig.unlabelled_sequences, min=1, help="Simulated unlabelled ones."),
    test_sequences: int = typer.Option(DemoConfig.test_sequences, min=1, help="Simulated held-out test sequences."),
    frames: int = typer.Option(DemoConfig.frames, min=5, help="Sweeps per simulated sequence."),
    epochs: int = typer.Option(DemoConfig.epochs, min=1, help="Epochs of each SEMIM stage (cpu preset)."),
    steps_per_epoch: int = typer.Option(DemoConfig.steps_per_epoch, min=1, help="Optimiser steps per epoch."),
    seed: int = typer.Option(DemoConfig.seed, help="Seed of the simulation and the training."),
) -> None:
    """Simulate labelled + unlabelled data, run SEMIM (cpu preset), auto-label, evaluate, store."""
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")  # offline: no telemetry attempts
    from flows.evaluate import evaluate  # imported here: Prefect and the flows load in seconds
    from flows.semim import semim

    config = DemoConfig(labelled_sequences, unlabelled_sequences, test_sequences, frames, epochs, steps_per_epoch,
                        seed)  # fmt: skip
    started = time.perf_counter()
    store = open_store(root / "store")
    for summary in simulate_sets(store, root, config):
        typer.echo(summary)

    run_id = f"demo-semim-{config.seed}"
    result = semim(LABELLED, UNLABELLED, "cpu", config.semim_overrides(), run_id=run_id,
                   store_root=str(store.root))  # fmt: skip
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for name, dataset, tag, labeller in scored_labellers(result.pretrained_model, result.pseudo_run_id,
                                                         result.model_id, result.label_run_id):  # fmt: skip
        evaluation = evaluate(dataset, category=CATEGORY, run_id=f"{run_id}-eval-{dataset}-{tag}",
                              store_root=str(store.root), **labeller)  # fmt: skip
        rows.setdefault(name, {})[dataset] = evaluation.metrics

    typer.echo(f"\nOne Pass Evaluation of {CATEGORY}s (success / precision), models of SEMIM run {run_id!r}"
               " (the models label with the offline labeller: network and registration; on "
               f"{UNLABELLED} the pre-trained model's labels are SEMIM's pseudo labels):")
    typer.echo(format_rows(rows, [UNLABELLED, TEST]))
    typer.echo(
        f"\nauto-labels of {UNLABELLED}: run {result.label_run_id!r} in {store.root} "
        f"(source 'auto', model {result.model_id!r}); pseudo labels: run {result.pseudo_run_id!r}\n"
        f"models: pre-trained {result.pretrained_model!r}, SEMIM {result.model_id!r} (autolabel models table)\n"
        f"serve them: autolabel serve --store {store.root}   (GET /sequences/{UNLABELLED}:0000/tracks)\n"
        f"review in Foxglove: autolabel export-mcap --data {root / 'kitti' / UNLABELLED} --sequence 0000 "
        f"--out {root / 'review.mcap'}\n"
        f"done in {time.perf_counter() - started:.0f} s"
    )


def scored_labellers(
    pretrained: str, pseudo_run: str, semim_model: str, label_run: str
) -> list[tuple[str, str, str, dict[str, object]]]:
    """(table row, dataset, tag of the run id, ``evaluate`` arguments) of every cell of the table.

    Baselines label frame to frame, as bench_offline_labeller scores them (no 3-frame ensembling).
    On the unlabelled set the models' labels are scored as the job stored them (the pre-trained
    model's offline labels are SEMIM's pseudo labels, the SEMIM model's the auto-labels), rather
    than labelled a second time; on the test set each model labels anew.
    """
    cells = [
        (name, dataset, free, {"model_free": free, "ensemble": False})
        for name, free in MODEL_FREE_ROWS.items()
        for dataset in (UNLABELLED, TEST)
    ]
    models = (("pre-trained (supervised)", pretrained, pseudo_run), ("SEMIM", semim_model, label_run))
    for name, model, stored in models:
        cells += [(name, UNLABELLED, model, {"predictions_run_id": stored}), (name, TEST, model, {"model_id": model})]
    return cells


def format_rows(rows: dict[str, dict[str, dict[str, float]]], datasets: list[str]) -> str:
    """A fixed-width table: one row per model, one success / precision column per dataset."""
    width = max(len(name) for name in rows) + 2
    header = "model".ljust(width) + "".join(f"{d:>24}" for d in datasets)
    lines = [header, "-" * len(header)]
    for name, by_dataset in rows.items():
        cells = "".join(f"{m['success']:>12.1f} / {m['precision']:<9.1f}" for m in (by_dataset[d] for d in datasets))
        lines.append(name.ljust(width) + cells)
    return "\n".join(lines)


def simulate_sets(store: Store, root: Path, config: DemoConfig) -> Iterator[str]:
    """Simulate the labelled, unlabelled and test sets under ROOT/kitti (seeds 10 * seed + 0, 1, 2)
    and ingest each; yields each ingest's summary."""
    for offset, (dataset, count) in enumerate(
        ((LABELLED, config.labelled_sequences), (UNLABELLED, config.unlabelled_sequences),
         (TEST, config.test_sequences))
    ):  # fmt: skip
        folder = root / "kitti" / dataset
        simulate_step(folder, count, config.frames, config.seed * 10 + offset, dataset)
        yield ingest_step(store, folder, dataset)


def simulate_step(folder: Path, sequences: int, frames: int, seed: int, dataset: str) -> list[str]:
    """Simulate ``sequences`` sequences of ``frames`` sweeps into ``folder`` (a re-run writes the same)."""
    with tqdm(total=sequences * frames, desc=f"simulate {dataset}", unit="sweep") as bar:
        return simulate_dataset(folder, sequences, frames, seed, on_frame=lambda _s, _f: bar.update(1))


def ingest_step(store: Store, folder: Path, dataset: str) -> str:
    """Ingest the simulated root; re-running the demo finds it unchanged and adds nothing."""
    return ingest_kitti(store, folder, dataset, replace=True).describe()
