"""`autolabel train`: supervised training of M²-Track / M-Vanilla on KITTI-layout data.

    autolabel train --data ROOT --category Car --preset cpu --out model.pt [--model mvanilla]
        [--epochs N] [--resume model.pt] [--val-data ROOT] [--sequences 0000,0001]

ROOT is a KITTI tracking root (velodyne/, label_02/, calib/), real or written by
`autolabel simulate`; every sequence with sweeps is used unless --sequences names some. The
checkpoint (and OUT.csv, one row per epoch) is what `autolabel track --checkpoint` reads.

Data-parallel: the same command runs unchanged under torchrun, one process per GPU (or CPU
process with gloo); only rank 0 logs and writes:

    torchrun --nproc_per_node 2 -m cli.train_command --data ROOT --category Car --out model.pt
"""

from __future__ import annotations

import os
from dataclasses import replace
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import CATEGORIES, LabelledSequence
from autolabel.errors import ConfigError, InputError
from autolabel.model.config import ModelConfig, model_preset
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.config import TrainConfig, train_preset
from autolabel.train.trainer import resolve_categories, train


class Preset(StrEnum):
    cpu = "cpu"
    paper = "paper"


class ModelKindOption(StrEnum):
    m2track = "m2track"
    mvanilla = "mvanilla"


def read_kitti_root(root: Path, names: list[str] | None) -> list[LabelledSequence]:
    """The named sequences of ``root`` (default: every one with sweeps); InputError when none."""
    if not root.is_dir():
        raise InputError(root, "no such KITTI root folder")
    if names:
        chosen = [n.strip() for name in names for n in name.split(",") if n.strip()]
        for name in chosen:
            if not (root / "velodyne" / name).is_dir():
                raise InputError(root / "velodyne" / name, "no sweeps for this sequence")
    else:
        chosen = [name for name in list_kitti_sequences(root) if (root / "velodyne" / name).is_dir()]
    if not chosen:
        raise InputError(root, "no sequence with sweeps (velodyne/SEQ/) to train on")
    return [read_kitti_sequence(root, name) for name in chosen]


def _configs(
    preset: Preset | None, model: ModelKindOption | None, resume: Path | None
) -> tuple[ModelConfig, TrainConfig]:
    """The preset's configs, or the checkpoint's when resuming (whose model cannot change)."""
    if resume is None:
        name = (preset or Preset.cpu).value
        kind = (model or ModelKindOption.m2track).value
        return model_preset(name, kind), train_preset(name)  # type: ignore[arg-type]
    if preset is not None or model is not None:
        raise InputError(resume, "--preset and --model come from the checkpoint when resuming; leave them out")
    loaded = load_checkpoint(resume)
    return loaded.model_config, loaded.train_config


def train_command(
    data: Annotated[Path, typer.Option("--data", help="KITTI tracking root to train on.")],
    category: Annotated[str, typer.Option("--category", help=f"{', '.join(CATEGORIES)} or all.")],
    out: Annotated[Path, typer.Option("--out", help="Checkpoint to write (its log goes beside it as .csv).")],
    preset: Annotated[Preset | None, typer.Option("--preset", help="cpu (default) or paper.")] = None,
    model: Annotated[ModelKindOption | None, typer.Option("--model", help="m2track (default) or mvanilla.")] = None,
    epochs: Annotated[int | None, typer.Option("--epochs", help="Total epochs (preset's by default).")] = None,
    resume: Annotated[Path | None, typer.Option("--resume", help="Continue from this checkpoint.")] = None,
    val_data: Annotated[Path | None, typer.Option("--val-data", help="KITTI root tracked after each epoch.")] = None,
    sequences: Annotated[
        list[str] | None,
        typer.Option("--sequences", help="Training sequences (repeatable or comma-separated)."),
    ] = None,
    val_sequences: Annotated[list[str] | None, typer.Option("--val-sequences", help="Of --val-data.")] = None,
    batch_size: Annotated[int | None, typer.Option("--batch-size", help="Global batch size.")] = None,
    steps_per_epoch: Annotated[int | None, typer.Option("--steps-per-epoch", help="Cap on steps per epoch.")] = None,
    points: Annotated[int | None, typer.Option("--points", help="Points per frame (new models only).")] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Seed of weights, order and augmentation.")] = None,
    device: Annotated[str | None, typer.Option("--device", help="auto, cpu, cuda or cuda:N.")] = None,
    threads: Annotated[int | None, typer.Option("--threads", help="Torch CPU threads per process.")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="DataLoader worker processes.")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bar on stderr.")] = True,
) -> None:
    """Train a tracker network on the ground truth of a KITTI-layout root."""
    try:
        categories = resolve_categories(category)
        model_config, train_config = _configs(preset, model, resume)
        if points is not None:
            if resume is not None:
                raise InputError(resume, "--points cannot change a checkpoint's network")
            model_config = replace(model_config, points_per_frame=points)
        overrides = {
            "epochs": epochs, "batch_size": batch_size, "max_steps_per_epoch": steps_per_epoch,
            "seed": seed, "device": device, "threads": threads, "num_workers": workers,
        }  # fmt: skip
        train_config = replace(train_config, **{k: v for k, v in overrides.items() if v is not None})
        training = read_kitti_root(data, sequences)
        validation = read_kitti_root(val_data, val_sequences) if val_data is not None else None
        result = train(training, categories, model_config, train_config, out, resume, validation, progress)
    except (InputError, ConfigError) as error:
        # Exit 2 here as well as in cli.main, so the code holds however the app is invoked.
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from error
    if int(os.environ.get("RANK", "0")) == 0:
        last = result.history[-1] if result.history else {}
        summary = f"{result.checkpoint}: epoch {int(last.get('epoch', 0))}, {len(result.data.pair_ids)} pairs"
        if "loss" in last:
            summary += f", loss {last['loss']:.4f}, {last['samples_per_s']:.1f} samples/s"
        if "val_success" in last:
            summary += f", val success {last['val_success']:.2f} precision {last['val_precision']:.2f}"
        typer.echo(summary)
        typer.echo(f"log: {result.log}", err=True)


def register(app: typer.Typer) -> None:
    """Add `train` to ``app``."""
    app.command("train")(train_command)


def main() -> None:
    """``python -m cli.train_command`` (and torchrun -m): the train command on its own."""
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)
    app()


if __name__ == "__main__":
    main()
