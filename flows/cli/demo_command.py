"""`autolabel demo`: the main job end to end on embedded defaults, sized for a 2-core laptop.

    autolabel demo --root data/demo

1. simulate a small KITTI-layout dataset (training sequences and one held-out test sequence);
2. ingest it into the local Parquet store (ROOT/store);
3. train M²-Track with the `cpu` preset on the training sequences;
4. track every object of the test sequence from its first box with M²-Track and with the
   zero-motion and ICP baselines, print the One Pass Evaluation table and plot the curves;
5. store M²-Track's boxes as an `auto` run of the test sequence and say where everything is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import typer
from tqdm import tqdm

from autolabel.baselines import IcpTracker, ZeroMotionTracker
from autolabel.data.kitti import read_kitti_sequence
from autolabel.metrics import format_comparison, plot_curves
from autolabel.model.config import model_preset
from autolabel.network_tracker import NetworkTracker
from autolabel.sim.simulate import simulate_dataset
from autolabel.tracking import TrackingConfig, track
from autolabel.train.config import train_preset
from autolabel.train.engine import evaluate_tracker, score_predictions, tracking_requests
from autolabel.train.trainer import train
from storage.connection import connect
from storage.ingest import ingest_kitti
from storage.layout import Store, open_store
from storage.tracks import read_tracks, write_tracks

DATASET = "demo-sim"


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the demo; the defaults finish in a few minutes on 2 cores."""

    train_sequences: int = 3
    frames: int = 60
    epochs: int = 8
    steps_per_epoch: int = 60
    seed: int = 0


def register(app: typer.Typer) -> None:
    """Add ``demo`` to ``app``."""
    app.command("demo")(demo)


def demo(
    root: Path = typer.Option(Path("data/demo"), "--root", help="Folder for the data, the store and the model."),
    train_sequences: int = typer.Option(DemoConfig.train_sequences, min=1, help="Simulated training sequences."),
    frames: int = typer.Option(DemoConfig.frames, min=5, help="Sweeps per simulated sequence."),
    epochs: int = typer.Option(DemoConfig.epochs, min=1, help="Training epochs (cpu preset)."),
    steps_per_epoch: int = typer.Option(DemoConfig.steps_per_epoch, min=1, help="Optimiser steps per epoch."),
    seed: int = typer.Option(DemoConfig.seed, help="Seed of the simulation and the training."),
) -> None:
    """Simulate, ingest, train M²-Track (cpu preset), track a held-out sequence, evaluate, store."""
    config = DemoConfig(train_sequences, frames, epochs, steps_per_epoch, seed)
    started = time.perf_counter()
    kitti_root = root / "kitti"
    names = simulate_step(kitti_root, config)
    store = open_store(root / "store")
    summary = ingest_step(store, kitti_root)
    typer.echo(summary)

    train_names, test_name = names[:-1], names[-1]
    labelled = [read_kitti_sequence(kitti_root, name) for name in train_names]
    test = read_kitti_sequence(kitti_root, test_name)
    checkpoint = root / "models" / "m2track-cpu.ckpt"
    result = train(
        labelled, "all", model_preset("cpu"),
        replace(train_preset("cpu"), epochs=config.epochs, lr_decay_epochs=max(1, config.epochs * 2 // 3),
                max_steps_per_epoch=config.steps_per_epoch, seed=config.seed),
        checkpoint,
    )  # fmt: skip
    search = replace(train_preset("cpu").search, n_prev=result.model.config.points_per_frame,
                     n_cur=result.model.config.points_per_frame)  # fmt: skip
    m2track = NetworkTracker(result.model, search)

    reports = {
        "zero motion": evaluate_tracker(ZeroMotionTracker(), [test]),
        "ICP": evaluate_tracker(IcpTracker(), [test]),
    }
    requests = tracking_requests([test])
    predicted = track(requests, m2track, TrackingConfig(), progress=True)
    reports["M²-Track (cpu)"] = score_predictions([test], requests, predicted)
    typer.echo(f"\nOne Pass Evaluation on held-out sequence {test_name} ({DATASET}):")
    typer.echo(format_comparison(reports))
    plot = plot_curves(reports["M²-Track (cpu)"], root / "m2track-curves.png")

    run_id = f"demo-{config.seed}"
    write_tracks(store, DATASET, test_name, predicted, run_id, source="auto", model_id=checkpoint.stem)
    stored = read_tracks(connect(store), DATASET, test_name, source="auto", run_id=run_id)
    typer.echo(
        f"\nstored {sum(len(t) for t in stored)} auto-labelled boxes of {len(stored)} tracks as run "
        f"{run_id!r} in {store.root} (dataset {DATASET!r}, sequence {test_name!r})\n"
        f"model: {checkpoint}   training log: {result.log}   curves: {plot}\n"
        f"review in Foxglove: autolabel export-mcap --data {kitti_root} --sequence {test_name} "
        f"--out {root / 'review.mcap'}\n"
        f"done in {time.perf_counter() - started:.0f} s"
    )


def simulate_step(kitti_root: Path, config: DemoConfig) -> list[str]:
    """Simulate ``train_sequences`` + 1 sequences (the last is held out for testing)."""
    n = config.train_sequences + 1
    with tqdm(total=n * config.frames, desc="simulate", unit="sweep") as bar:
        return simulate_dataset(
            kitti_root, n, config.frames, config.seed, on_frame=lambda _s, _f: bar.update(1)
        )


def ingest_step(store: Store, kitti_root: Path) -> str:
    """Ingest the simulated root; re-running the demo finds it unchanged and adds nothing."""
    return ingest_kitti(store, kitti_root, DATASET, replace=True).describe()
