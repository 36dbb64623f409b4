"""New tracks a person started (a first box drawn or fitted where no track was), through the
corrections path (storage.corrections), so they are human-reviewed labels like any correction.

Every new track of a sequence gets run id ``first-boxes`` and the next free track number of
that run, so ``auto_label(..., init_run_id="first-boxes", to_end=True)`` follows all of a
sequence's person-made first boxes through the sequence. Its review row names the unit
``new``: the track corrects nothing that existed before.

A number is taken by creating the folder ``_claims/new-tracks/dataset=D/sequence=S/<n>``
before the track is written: ``mkdir`` either creates the folder or fails because it exists, in
one step, on one host or on a shared file system, so of two saves racing for a sequence one
gets ``n`` and the other goes on to ``n + 1``. A claim whose write then failed leaves a gap in
the numbers, never a duplicate.
"""

from __future__ import annotations

from pathlib import Path

import duckdb
import numpy as np

from autolabel.data.types import Track
from storage.corrections import Correction, write_correction
from storage.layout import Store, check_name
from storage.s3_store import S3Store

NEW_TRACK_RUN_ID = "first-boxes"
NEW_TRACK_UNIT = "new"
CLAIMS_DIR = "_claims"


def claims_key(dataset: str, sequence: str) -> str:
    """Where the track numbers claimed by new tracks of one sequence are, relative to the store root."""
    dataset, sequence = check_name("dataset", dataset), check_name("sequence", sequence)
    return f"{CLAIMS_DIR}/new-tracks/dataset={dataset}/sequence={sequence}"


def claims_dir(store: Store, dataset: str, sequence: str) -> Path:
    """Folder of the track numbers claimed by new tracks of one sequence (one empty folder each)."""
    return store.root / claims_key(dataset, sequence)


def next_new_track_id(conn: duckdb.DuckDBPyConnection, dataset: str, sequence: str) -> int:
    """1 + the largest committed track number of run ``first-boxes`` in the sequence (1 for the first)."""
    row = conn.execute(
        "SELECT max(track_id) FROM tracks WHERE dataset = ? AND sequence = ? AND run_id = ?",
        [dataset, sequence, NEW_TRACK_RUN_ID],
    ).fetchone()
    return 1 if row is None or row[0] is None else int(row[0]) + 1


def claim_new_track_id(store: Store, conn: duckdb.DuckDBPyConnection, dataset: str, sequence: str) -> int:
    """A track number of run ``first-boxes`` no other new track of the sequence has or will get."""
    if isinstance(store, S3Store):  # the same claims as objects, each put only if absent
        prefix = claims_key(dataset, sequence) + "/"
        taken = [int(name) for info in store.objects.list(prefix) if (name := info.key[len(prefix) :]).isdigit()]
        track_id = max([next_new_track_id(conn, dataset, sequence), *(n + 1 for n in taken)])
        while not store.objects.put_if_absent(f"{prefix}{track_id}", b""):
            track_id += 1  # another save claimed it since the listing
        return track_id
    folder = claims_dir(store, dataset, sequence)
    folder.mkdir(parents=True, exist_ok=True)
    claimed = [int(entry.name) for entry in folder.iterdir() if entry.name.isdigit()]
    track_id = max([next_new_track_id(conn, dataset, sequence), *(n + 1 for n in claimed)])
    while True:
        try:
            (folder / str(track_id)).mkdir()
        except FileExistsError:  # another save claimed it since the listing
            track_id += 1
            continue
        return track_id


def write_new_track(
    store: Store,
    conn: duckdb.DuckDBPyConnection,
    dataset: str,
    sequence: str,
    category: str,
    frames: np.ndarray,
    boxes: np.ndarray,
    *,
    reviewer: str,
    comment: str | None = None,
) -> Correction:
    """Commit a new human-reviewed track of ``category`` with boxes (T, 7) at frames (T,).

    Same checks and errors as write_correction; the track number is claimed first (see above),
    so concurrent saves on one sequence get distinct numbers.
    """
    track_id = claim_new_track_id(store, conn, dataset, sequence)
    empty = Track(
        track_id=track_id,
        category=category,
        frames=np.zeros(0, np.int64),
        boxes=np.zeros((0, 7)),
        source="human_reviewed",
        run_id=NEW_TRACK_RUN_ID,
    )
    return write_correction(
        store, dataset, sequence, empty, NEW_TRACK_UNIT, frames, boxes, reviewer=reviewer, comment=comment
    )
