"""Write a synthetic store of many sequences, fast: Parquet units written directly, not by simulation.

Each sequence gets an ``ingest`` unit (--frames frames of one point each, no ground truth) and one
run unit ``run-synthetic`` of --tracks scored ``auto`` tracks with a box in every frame, so the
default 100 frames x 10 tracks give 1,000 boxes per sequence (10,000 sequences: 10 million boxes).
Sequences are spread over --datasets datasets (``synth00``, ``synth01``, ...).

The ingest unit is written once with the store's own writers (storage.frames.FramesWriter,
SEQUENCE_SCHEMA, storage.tracks.write_track_files) and its bytes copied into every sequence: the
hive keys come from the path, so identical files are valid units. Each run unit's boxes are drawn
per sequence (vectorised numpy, TRACK_SCHEMA/BOX_SCHEMA, storage.atomic.write_parquet). Units go
straight into a fresh, unread store and are not fsynced (a benchmark fixture, not a live store).

    .venv/bin/python benchmarks/make_synthetic_store.py OUT_ROOT --sequences 10000
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pyarrow as pa

from autolabel.data.types import Frame
from storage.atomic import write_parquet
from storage.frames import FramesWriter
from storage.layout import BOX_SCHEMA, INGEST_UNIT, SEQUENCE_SCHEMA, TRACK_SCHEMA, Store, open_store, run_unit
from storage.tracks import write_track_files

RUN_ID = "synthetic"
MODEL_ID = "synthetic-model"
CATEGORIES = ("Car", "Pedestrian", "Cyclist", "Van")


def dataset_name(index: int) -> str:
    return f"synth{index:02d}"


def sequence_name(index: int) -> str:
    return f"{index:05d}"


def write_ingest_template(folder: Path, num_frames: int) -> None:
    """An ingest unit of ``num_frames`` frames with one (x, y, z, intensity) point each and no tracks."""
    folder.mkdir(parents=True)
    with FramesWriter(folder) as writer:
        for i in range(num_frames):
            writer.add(Frame(i, np.array([[10.0, 0.0, 0.0, 0.5]], np.float32), 0.1 * i), 0)
    counts = writer.counts
    write_track_files(folder, (), source="ground_truth", run_id=None)
    row = {
        "num_frames": [counts.num_frames],
        "num_missing": [0],
        "num_empty": [0],
        "num_points": [counts.num_points],
        "dropped_nonfinite": [0],
        "dropped_zero": [None],
        "channels": [["x", "y", "z", "intensity"]],
        "source_format": ["synthetic"],
        "source_path": ["synthetic"],
        "source_topic": [None],
        "fingerprint": ["synthetic"],
        "ingested_at": [datetime.now(UTC)],
    }
    write_parquet(folder / "sequence.parquet", pa.table(row, schema=SEQUENCE_SCHEMA))


def run_tables(rng: np.random.Generator, num_tracks: int, num_frames: int) -> tuple[pa.Table, pa.Table]:
    """(tracks, boxes) of one run unit: ``num_tracks`` tracks with a scored box in every frame."""
    total = num_tracks * num_frames
    ids = np.arange(num_tracks, dtype=np.int64)
    n = num_tracks
    tracks = pa.table(
        {
            "track_id": ids,
            "category": [CATEGORIES[i % len(CATEGORIES)] for i in range(n)],
            "source": ["auto"] * n,
            "run_id": [RUN_ID] * n,
            "model_id": [MODEL_ID] * n,
            "round": pa.nulls(n, pa.int32()),
            "num_boxes": np.full(n, num_frames, np.int64),
            "first_frame": np.zeros(n, np.int64),
            "last_frame": np.full(n, num_frames - 1, np.int64),
        },
        schema=TRACK_SCHEMA,
    )
    centre = rng.uniform(-40.0, 40.0, (total, 3))
    size = rng.uniform(0.5, 5.0, (total, 3))
    boxes = pa.table(
        {
            "track_id": np.repeat(ids, num_frames),
            "frame": np.tile(np.arange(num_frames, dtype=np.int64), num_tracks),
            "x": centre[:, 0],
            "y": centre[:, 1],
            "z": centre[:, 2],
            "w": size[:, 0],
            "l": size[:, 1],
            "h": size[:, 2],
            "yaw": rng.uniform(-np.pi, np.pi, total),
            "score": rng.uniform(0.0, 1.0, total),
            "source": pa.repeat(pa.scalar("auto"), total),
            "run_id": pa.repeat(pa.scalar(RUN_ID), total),
            "model_id": pa.repeat(pa.scalar(MODEL_ID), total),
            "round": pa.nulls(total, pa.int32()),
            "extras": pa.MapArray.from_arrays(
                pa.array(np.zeros(total + 1, np.int32)), pa.array([], pa.string()), pa.array([], pa.float64())
            ),
        },
        schema=BOX_SCHEMA,
    )
    return tracks, boxes


def make_store(
    root: Path, num_sequences: int, num_datasets: int, num_frames: int, num_tracks: int, seed: int = 0
) -> Store:
    """A new store at ``root`` (which must not exist) of ``num_sequences`` synthetic sequences."""
    if root.exists():
        raise FileExistsError(f"{root} exists; the generator writes a fresh store only")
    store = open_store(root)
    template = store.staging_dir / "synthetic-ingest-template"
    write_ingest_template(template, num_frames)
    ingest_files = {path.name: path.read_bytes() for path in template.iterdir()}
    shutil.rmtree(template)
    rng = np.random.default_rng(seed)
    unit = run_unit(RUN_ID)
    for i in range(num_sequences):
        dataset, sequence = dataset_name(i % num_datasets), sequence_name(i)
        ingest_dir = store.unit_dir(dataset, sequence, INGEST_UNIT)
        ingest_dir.mkdir(parents=True)
        for name, data in ingest_files.items():
            (ingest_dir / name).write_bytes(data)
        run_dir = store.unit_dir(dataset, sequence, unit)
        run_dir.mkdir()
        track_table, box_table = run_tables(rng, num_tracks, num_frames)
        write_parquet(run_dir / "tracks.parquet", track_table)
        write_parquet(run_dir / "boxes.parquet", box_table)
    return store


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="where to write the store (must not exist)")
    parser.add_argument("--sequences", type=int, default=1000)
    parser.add_argument("--datasets", type=int, default=10)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--tracks", type=int, default=10, help="tracks per sequence, one box per frame each")
    args = parser.parse_args(argv)
    if min(args.sequences, args.datasets, args.frames, args.tracks) < 1:
        print("error: --sequences, --datasets, --frames and --tracks must be at least 1", file=sys.stderr)
        return 2
    if os.path.exists(args.root):
        print(f"error: {args.root} exists; give a new folder", file=sys.stderr)
        return 2
    start = time.perf_counter()
    make_store(args.root, args.sequences, args.datasets, args.frames, args.tracks)
    elapsed = time.perf_counter() - start
    boxes = args.sequences * args.tracks * args.frames
    print(f"{args.sequences} sequences, {boxes:,} boxes in {elapsed:.1f} s -> {args.root}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
