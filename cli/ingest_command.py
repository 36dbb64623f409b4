"""``autolabel ingest``: load a KITTI tracking root, MCAP recordings or Argoverse 2 logs into the store.

    autolabel ingest --format kitti --src ../kitti/training --dataset kitti [--store ROOT]
    autolabel ingest --format mcap --src drive.mcap --dataset ouster [--topic /points]
    autolabel ingest --format av2 --src ../av2/sensor/val --dataset av2   (a log folder or a folder of logs)

Prints a per-sequence summary (frames, missing and empty sweeps, dropped points, boxes) on
stdout and a progress bar on stderr. Bad input exits with code 2 and a message naming the file
(and line); nothing is added to the store then.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

import typer

from autolabel.errors import InputError
from cli.store_root import StoreRootOption
from storage.ingest import ingest_kitti, ingest_mcap
from storage.ingest_av2 import ingest_av2
from storage.layout import DEFAULT_STORE_ROOT, open_store


class SourceFormat(StrEnum):
    kitti = "kitti"
    mcap = "mcap"
    av2 = "av2"


def ingest(
    source_format: SourceFormat = typer.Option(
        ..., "--format", help="kitti: a tracking root; mcap: a file or folder; av2: a log or a folder of logs"
    ),
    src: Path = typer.Option(
        ...,
        "--src",
        help="KITTI root (velodyne/, label_02/, calib/), .mcap file/folder, or AV2 log folder (sensors/lidar/)",
    ),
    dataset: str = typer.Option(..., "--dataset", help="dataset name in the store"),
    store_root: StoreRootOption = DEFAULT_STORE_ROOT,
    sequence: list[str] = typer.Option(
        [], "--sequence", help="KITTI: only these sequences (repeatable); MCAP: the sequence name of one file"
    ),
    topic: str | None = typer.Option(None, "--topic", help="MCAP point-cloud topic (default: most messages)"),
    replace: bool = typer.Option(False, "--replace", help="swap sequences already ingested from other data"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show a progress bar on stderr"),
) -> None:
    """Ingest LiDAR sweeps (and KITTI / Argoverse 2 ground truth) into the Parquet store."""
    try:
        store = open_store(store_root)
        if source_format is SourceFormat.av2:
            if topic is not None or sequence:
                raise InputError(src, "--topic and --sequence do not apply to Argoverse 2 logs (named by log id)")
            summary = ingest_av2(store, src, dataset, replace=replace, progress=progress)
        elif source_format is SourceFormat.kitti:
            if topic is not None:
                raise InputError(src, "--topic applies to MCAP sources only")
            summary = ingest_kitti(
                store, src, dataset, sequences=sequence or None, replace=replace, progress=progress
            )
        else:
            if len(sequence) > 1:
                raise InputError(src, "an MCAP file is one sequence: give --sequence at most once")
            name = sequence[0] if sequence else None
            summary = ingest_mcap(
                store, src, dataset, sequence=name, topic=topic, replace=replace, progress=progress
            )
    except InputError as error:
        # Exit 2 here as well as in cli.main, so the code holds however the app is invoked.
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from error
    typer.echo(summary.describe())


def register(app: typer.Typer) -> None:
    """Add ``ingest`` to ``app``."""
    app.command("ingest")(ingest)
