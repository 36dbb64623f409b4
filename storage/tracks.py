"""Tracks and their boxes: written as one immutable write unit per (sequence, run), read with DuckDB.

Every box row repeats its track's provenance (source, run_id, model_id, round) so box queries
filter without a join, and later writers (pseudo labels, human review, SEMIM rounds) only add
units. Ground truth is written by the ingest into the sequence's ``ingest`` unit; a run's tracks
go to ``unit=run-<run_id>``. Re-running a run id writes nothing: the unit is already there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence as SequenceABC
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa

from autolabel.data.types import BoxSource, Track
from storage.atomic import UnitExists, remove_stale_staging, staged_folder, write_parquet
from storage.frames import load_frame_index
from storage.layout import BOX_SCHEMA, TRACK_SCHEMA, Store, check_name, run_unit

BOX_SOURCES: tuple[str, ...] = ("ground_truth", "pseudo", "auto", "human_reviewed")
_BOX_COLUMNS = ("x", "y", "z", "w", "l", "h", "yaw")


def tracks_tables(
    tracks: SequenceABC[Track],
    *,
    source: BoxSource,
    run_id: str | None,
    model_id: str | None = None,
    round: int | None = None,
) -> tuple[pa.Table, pa.Table]:
    """(tracks, boxes) Arrow tables for ``tracks`` with the given provenance (TRACK/BOX_SCHEMA)."""
    if source not in BOX_SOURCES:
        raise ValueError(f"source {source!r} is not one of {BOX_SOURCES}")
    for track in tracks:
        for name, given, own in (("run_id", run_id, track.run_id), ("model_id", model_id, track.model_id)):
            if own is not None and own != given:
                raise ValueError(f"track {track.track_id} has {name} {own!r}, written as {given!r}")
    ids = [t.track_id for t in tracks]
    if len(set(ids)) != len(ids):
        raise ValueError("track ids must be unique within one write")
    n = len(tracks)
    track_table = pa.table(
        {
            "track_id": ids,
            "category": [t.category for t in tracks],
            "source": [source] * n,
            "run_id": [run_id] * n,
            "model_id": [model_id] * n,
            "round": [round] * n,
            "num_boxes": [len(t) for t in tracks],
            "first_frame": [int(t.frames[0]) if len(t) else None for t in tracks],
            "last_frame": [int(t.frames[-1]) if len(t) else None for t in tracks],
        },
        schema=TRACK_SCHEMA,
    )
    counts = np.array([len(t) for t in tracks], dtype=np.int64)
    total = int(counts.sum())
    boxes = np.concatenate([t.boxes for t in tracks]) if n else np.zeros((0, 7))
    # A NaN score is a box without one (a reviewed box of a partly reviewed correction): stored as null.
    per_box = [s for t in tracks for s in (t.scores.tolist() if t.scores is not None else [None] * len(t))]
    scores = [None if s is None or math.isnan(s) else s for s in per_box]
    columns: dict[str, object] = {
        "track_id": np.repeat(np.array(ids, dtype=np.int64), counts),
        "frame": np.concatenate([np.asarray(t.frames, np.int64) for t in tracks])
        if n
        else np.zeros(0, np.int64),
        **{name: boxes[:, i].astype(np.float64) for i, name in enumerate(_BOX_COLUMNS)},
        "score": scores,
        "source": [source] * total,
        "run_id": [run_id] * total,
        "model_id": [model_id] * total,
        "round": [round] * total,
        "extras": _extras_array(tracks),
    }
    return track_table, pa.table(columns, schema=BOX_SCHEMA)


def _extras_array(tracks: SequenceABC[Track]) -> pa.MapArray:
    """Per box, the map {extra name: value} of its track's ``extras`` (as float64)."""
    keys: list[str] = []
    items: list[np.ndarray] = []
    per_box: list[np.ndarray] = []
    for track in tracks:
        names = sorted(track.extras)
        for name in names:
            if np.shape(track.extras[name]) != (len(track),):
                raise ValueError(f"track {track.track_id}: extras[{name!r}] must be ({len(track)},)")
        if names:
            values = np.stack([np.asarray(track.extras[k], np.float64) for k in names], axis=1)
            keys.extend(names * len(track))
            items.append(values.ravel())
        per_box.append(np.full(len(track), len(names), dtype=np.int32))
    sizes = np.concatenate(per_box) if per_box else np.zeros(0, np.int32)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)
    values = np.concatenate(items) if items else np.zeros(0)
    return pa.MapArray.from_arrays(pa.array(offsets), pa.array(keys, pa.string()), pa.array(values))


def write_track_files(
    folder: Path,
    tracks: SequenceABC[Track],
    *,
    source: BoxSource,
    run_id: str | None,
    model_id: str | None = None,
    round: int | None = None,
) -> tuple[int, int]:
    """Write tracks.parquet and boxes.parquet into a staging ``folder``; (tracks, boxes) written."""
    track_table, box_table = tracks_tables(
        tracks, source=source, run_id=run_id, model_id=model_id, round=round
    )
    write_parquet(folder / "tracks.parquet", track_table)
    write_parquet(folder / "boxes.parquet", box_table)
    return track_table.num_rows, box_table.num_rows


def write_tracks(
    store: Store,
    dataset: str,
    sequence: str,
    tracks: SequenceABC[Track],
    run_id: str,
    *,
    source: BoxSource,
    model_id: str | None = None,
    round: int | None = None,
) -> bool:
    """Commit ``tracks`` of an ingested sequence as run ``run_id``'s write unit, atomically.

    Returns False, writing nothing, when that run already wrote this sequence (a re-run
    replaces nothing and duplicates nothing). MissingFromStore for an unknown sequence,
    ValueError for boxes outside the sequence's frames or provenance that contradicts a track.
    """
    unit = run_unit(run_id)
    frames = load_frame_index(store, check_name("dataset", dataset), check_name("sequence", sequence))
    for track in tracks:
        if len(track) and (track.frames[0] < 0 or track.frames[-1] >= len(frames)):
            raise ValueError(
                f"track {track.track_id}: frames {track.frames[0]}..{track.frames[-1]} outside "
                f"{dataset}/{sequence}'s {len(frames)} frames"
            )
    if store.has_unit(dataset, sequence, unit):
        return False
    remove_stale_staging(store.staging_dir)
    with staged_folder(store.staging_dir) as folder:
        write_track_files(folder, tracks, source=source, run_id=run_id, model_id=model_id, round=round)
        try:
            store.commit_staged(folder, dataset, sequence, unit)
        except UnitExists:
            return False
    return True


def read_tracks(
    conn: duckdb.DuckDBPyConnection,
    dataset: str,
    sequence: str,
    source: BoxSource | None = None,
    run_id: str | None = None,
    round: int | None = None,
    unit_prefix: str | None = None,
) -> list[Track]:
    """Committed tracks of one sequence, filtered by provenance; ordered by write unit, track id.

    ``None`` filters match anything (ground truth has run_id NULL: select it with source).
    unit_prefix: only write units whose name starts so (the review units of storage.corrections).
    """
    where = ["dataset = ?", "sequence = ?"]
    params: list[object] = [dataset, sequence]
    for column, value in (("source", source), ("run_id", run_id), ("round", round)):
        if value is not None:
            where.append(f"{column} = ?")
            params.append(value)
    if unit_prefix is not None:
        where.append("starts_with(unit, ?)")
        params.append(unit_prefix)
    condition = " AND ".join(where)
    heads = conn.sql(
        f"SELECT unit, track_id, category, source, run_id, model_id, num_boxes FROM tracks "
        f"WHERE {condition} ORDER BY unit, track_id",
        params=params,
    ).to_arrow_table()
    boxes = conn.sql(
        f"SELECT frame, {', '.join(_BOX_COLUMNS)}, score, extras FROM boxes "
        f"WHERE {condition} ORDER BY unit, track_id, frame",
        params=params,
    ).to_arrow_table()
    counts = heads.column("num_boxes").to_numpy()
    if int(counts.sum()) != boxes.num_rows:
        raise RuntimeError(f"{dataset}/{sequence}: tracks and boxes tables disagree; the store is damaged")
    return _tracks_from_arrow(heads, boxes, counts)


def _tracks_from_arrow(heads: pa.Table, boxes: pa.Table, counts: np.ndarray) -> list[Track]:
    frames = boxes.column("frame").to_numpy()
    values = np.stack([boxes.column(c).to_numpy() for c in _BOX_COLUMNS], axis=1) if boxes.num_rows else None
    score = boxes.column("score").combine_chunks()
    score_valid = np.asarray(score.is_valid().to_numpy(zero_copy_only=False), dtype=bool)
    score_values = score.fill_null(np.nan).to_numpy()
    extras = boxes.column("extras").combine_chunks()
    offsets = extras.offsets.to_numpy()
    extra_keys = extras.keys.to_pylist()
    extra_items = extras.items.to_numpy()
    tracks = []
    start = 0
    for row, count in zip(heads.to_pylist(), counts.tolist(), strict=True):
        stop = start + count
        track_extras: dict[str, np.ndarray] = {}
        width = int(offsets[start + 1] - offsets[start]) if count else 0
        if width:
            names = extra_keys[offsets[start] : offsets[start] + width]
            block = extra_items[offsets[start] : offsets[stop]].reshape(count, width)
            track_extras = {name: block[:, i].copy() for i, name in enumerate(names)}
        tracks.append(
            Track(
                track_id=row["track_id"],
                category=row["category"],
                frames=frames[start:stop].astype(np.int64),
                boxes=values[start:stop].copy() if values is not None else np.zeros((0, 7)),
                scores=score_values[start:stop].copy() if score_valid[start:stop].any() else None,
                source=row["source"],
                run_id=row["run_id"],
                model_id=row["model_id"],
                extras=track_extras,
            )
        )
        start = stop
    return tracks
