"""`autolabel pretrain`: rebuild the tracker that ships with autolabel (``make pretrained``).

    autolabel pretrain --out autolabel/pretrained/m2track_cpu_wide.pt [--steps 4500] [--threads 1]

Simulates the fixed training set (16 sequences x 80 sweeps of Car, Van, Pedestrian and Cyclist
traffic, seed 20240), trains the cpu-wide preset for --steps optimiser steps with the trainer of
`autolabel train`, scores it on the fixed held-out set (2 x 40 sweeps, seed 90417: OPE Success /
Precision and the median one-step centre error) and writes one checkpoint of about 3.7 MB with
weights, configs, data fingerprints, metrics and this recipe (autolabel.pretrained.recipe). The
default budget (4500 steps) runs about 85 minutes on one thread of a 2-core CPU. The flows register the
file at the default --out on first use (flows.pretrained); commit it when it is rebuilt.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path
from typing import Annotated

import typer

from autolabel.errors import ConfigError, InputError
from autolabel.pretrained import shipped_checkpoint
from autolabel.pretrained.recipe import PretrainRecipe, pretrain_shipped
from autolabel.train.checkpoint import load_checkpoint

_DEFAULT = PretrainRecipe()
_REPORTED = ("loss", "heldout_success", "heldout_precision", "heldout_median_one_step_error_m",
             "quick_success", "quick_precision", "quick_median_one_step_error_m")  # fmt: skip


def code_version(folder: Path) -> dict[str, str]:
    """The git commit of ``folder``'s checkout and whether its tree had changes ("unknown" outside git)."""

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", *args], cwd=folder, capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    changes = git("status", "--porcelain", "--untracked-files=no")
    dirty = "unknown" if changes is None else str(bool(changes)).lower()
    return {"commit": commit or "unknown", "dirty": dirty}


def pretrain_command(
    out: Annotated[Path, typer.Option("--out", help="Checkpoint to write.")] = shipped_checkpoint(),
    steps: Annotated[int, typer.Option("--steps", min=1, help="Optimiser steps in all.")] = _DEFAULT.steps,
    epochs: Annotated[int, typer.Option("--epochs", min=1, help="Epochs the steps spread over.")] = _DEFAULT.epochs,
    sequences: Annotated[int, typer.Option("--sequences", min=1, help="Simulated training sequences.")] = (
        _DEFAULT.train_sequences
    ),
    frames: Annotated[int, typer.Option("--frames", min=2, help="Sweeps per training sequence.")] = (
        _DEFAULT.train_frames
    ),
    eval_sequences: Annotated[int, typer.Option("--eval-sequences", min=1, help="Held-out sequences.")] = (
        _DEFAULT.eval_sequences
    ),
    eval_frames: Annotated[int, typer.Option("--eval-frames", min=2, help="Sweeps per held-out one.")] = (
        _DEFAULT.eval_frames
    ),
    quick_frames: Annotated[int, typer.Option("--quick-frames", min=2, help="Sweeps of the quick set.")] = (
        _DEFAULT.quick_frames
    ),
    threads: Annotated[int, typer.Option("--threads", min=1, help="Torch CPU threads.")] = _DEFAULT.threads,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bars on stderr.")] = True,
) -> None:
    """Train and score the shipped cpu-wide tracker on fixed simulated data of all four categories."""
    try:
        recipe = PretrainRecipe(
            train_sequences=sequences, train_frames=frames, eval_sequences=eval_sequences, eval_frames=eval_frames,
            quick_frames=quick_frames, steps=steps, epochs=epochs, threads=threads,
        )  # fmt: skip
        if out.is_dir():
            raise InputError(out, "is a folder; --out names the checkpoint file to write")
        start = time.perf_counter()
        path = pretrain_shipped(recipe, out, progress, {"code": code_version(Path(__file__).resolve().parent)})
    except (InputError, ConfigError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from error
    metrics = load_checkpoint(path).meta.metrics
    summary = ", ".join(f"{name} {metrics[name]:.4g}" for name in _REPORTED if name in metrics)
    typer.echo(f"{path}: {path.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - start:.0f} s; {summary}")


def register(app: typer.Typer) -> None:
    """Add `pretrain` to ``app``."""
    app.command("pretrain")(pretrain_command)
