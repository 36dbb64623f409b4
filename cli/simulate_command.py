"""`autolabel simulate`: write simulated LiDAR sequences in the KITTI tracking layout.

    autolabel simulate --out DIR --sequences N --frames T --seed S [--categories Car,Pedestrian]
                       [--config sim.json]

DIR receives velodyne/, label_02/, calib/ and times/ exactly as a real KITTI root, so every later
step reads simulated and real data through autolabel.data.kitti. The same seed writes the same
files. Bad input (an unknown category, an unreadable or invalid --config) exits with code 2.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import typer
from tqdm import tqdm

from autolabel.config import config_from_dict
from autolabel.data.types import CATEGORIES
from autolabel.errors import ConfigError, InputError
from autolabel.sim.config import SimConfig
from autolabel.sim.simulate import simulate_dataset
from cli.json_config import read_json_object


def register(app: typer.Typer) -> None:
    """Add ``simulate`` to ``app``."""
    app.command("simulate")(simulate)


def simulate(
    out: Path = typer.Option(..., "--out", help="KITTI tracking root to write (velodyne/, label_02/, ...)."),
    sequences: int = typer.Option(4, "--sequences", min=1, help="Number of sequences (named 0000, 0001, ...)."),
    frames: int = typer.Option(100, "--frames", min=1, help="Sweeps per sequence (10 Hz)."),
    seed: int = typer.Option(0, "--seed", help="Seed; the same seed writes the same data."),
    categories: list[str] | None = typer.Option(
        None, "--categories", help=f"Categories to place and label, comma-separated or repeated "
        f"(default: all of {', '.join(CATEGORIES)})."),
    config: Path | None = typer.Option(None, "--config", help="JSON file of SimConfig overrides."),
) -> None:
    """Simulate KITTI-like HDL-64E sequences with ground-truth tracks."""
    try:
        sim_config = _load_config(config)
        if categories:
            wanted = parse_categories(categories)
            sim_config = replace(sim_config, traffic=replace(sim_config.traffic, categories=wanted))
    except (InputError, ConfigError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from error
    with tqdm(total=sequences * frames, desc="simulate", unit="sweep", file=sys.stderr) as bar:
        names = simulate_dataset(out, sequences, frames, seed, sim_config, on_frame=lambda _s, _f: bar.update(1))
    typer.echo(f"wrote {len(names)} sequences of {frames} sweeps to {out} ({names[0]}..{names[-1]})")


def parse_categories(values: list[str]) -> tuple[str, ...]:
    """'Car,Van' / repeated options -> a tuple of known categories; ConfigError for others."""
    wanted = tuple(dict.fromkeys(v.strip() for value in values for v in value.split(",") if v.strip()))
    unknown = [c for c in wanted if c not in CATEGORIES]
    if unknown or not wanted:
        raise ConfigError(f"--categories: unknown {unknown or values}; choose from {', '.join(CATEGORIES)}")
    return wanted


def _load_config(path: Path | None) -> SimConfig:
    if path is None:
        return SimConfig()
    values = read_json_object(path, "SimConfig")
    try:
        return config_from_dict(SimConfig, values)
    except (ConfigError, TypeError) as exc:
        raise InputError(path, str(exc)) from exc
