"""A compacted index of the store: what the store-wide routes need, in four small Parquet files.

``/datasets`` and the whole-store review queue read every unit's files through the store's globs
(storage.connection), so their cost grows with the store (benchmarks/bench_store_scale.py).
``compact`` (storage.store_compaction) writes one *generation* of the index under ``ROOT/_index/``::

    <generation>.sequences.parquet   per ingested sequence: dataset, sequence, num_frames, num_points
    <generation>.queue.parquet       per (unit, frame, run id) of the scored boxes not yet reviewed:
                                     min, mean and sum of scores, box count, lowest box's track id
    <generation>.frames.parquet      those rows merged per frame (the unfiltered queue's rows)
    <generation>.covered.parquet     per sequence folder: its mtime (ns), whether it is indexed,
                                     and whether it was left out for a damaged unit

Each file is written atomically (storage.atomic), ``covered`` last, so a generation without it is
unfinished and never read. Files are never changed; a newer generation replaces an older one.

A sequence's rows are all computed from one listing of its folder, and every commit, replacement
or quarantine renames a unit into or out of that folder, which changes its mtime. So a query
(storage.datasets, storage.review_queue) reads the index for the sequences whose folder mtime is
the one recorded (``fresh``) and reads the other sequences' own folders (``live``: new, changed, or not indexed):
a fresh commit is seen at once, and rows of a unit that is gone are never used. A sequence with a
damaged unit (storage.unit_health) is never indexed (``indexed`` false: always read live). A file
damaged in place after compaction changes no folder mtime: its rows stay in use until the next
compaction (the API's views leave that unit out within recheck_s).
"""

from __future__ import annotations

import functools
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from storage.connection import read_parquet_sql  # as the views read, so both read alike
from storage.layout import SEED_NAME, TABLE_FILES, Store
from storage.unit_health import UnitRef

logger = logging.getLogger(__name__)

INDEX_DIR = "_index"
SequenceKey = tuple[str, str]
"""(dataset, sequence)."""

COVERED_SCHEMA = pa.schema(
    [
        ("dataset", pa.string()),
        ("sequence", pa.string()),
        ("mtime_ns", pa.int64()),
        ("indexed", pa.bool_()),
        ("damaged", pa.bool_()),  # left out for a damaged unit (not indexed: just changed)
    ]
)
SEQUENCES_SCHEMA = pa.schema(
    [("dataset", pa.string()), ("sequence", pa.string()), ("num_frames", pa.int64()), ("num_points", pa.int64())]
)
QUEUE_SCHEMA = pa.schema(
    [
        ("dataset", pa.string()),
        ("sequence", pa.string()),
        ("unit", pa.string()),
        ("frame", pa.int64()),
        ("run_id", pa.string()),
        ("min_score", pa.float64()),
        ("mean_score", pa.float64()),
        ("sum_score", pa.float64()),
        ("num_boxes", pa.int64()),
        ("lowest_track_id", pa.int64()),
    ]
)
FRAMES_SCHEMA = pa.schema(
    [
        ("dataset", pa.string()),
        ("sequence", pa.string()),
        ("frame", pa.int64()),
        ("min_score", pa.float64()),
        ("mean_score", pa.float64()),
        ("num_boxes", pa.int64()),
        ("lowest_unit", pa.string()),
        ("lowest_track_id", pa.int64()),
    ]
)
INDEX_FILES: dict[str, pa.Schema] = {
    "sequences": SEQUENCES_SCHEMA,
    "queue": QUEUE_SCHEMA,
    "frames": FRAMES_SCHEMA,
    "covered": COVERED_SCHEMA,  # last: written last
}
KEY_SQL = "dataset || '/' || sequence"
"""A row's sequence as ``dataset/sequence``, how Freshness.stale names it."""
MERGED_FRAMES_SQL = """
SELECT dataset, sequence, frame, min(min_score) AS min_score,
       CASE WHEN count(*) = 1 THEN any_value(mean_score) ELSE sum(sum_score) / sum(num_boxes) END AS mean_score,
       sum(num_boxes) AS num_boxes, arg_min(unit, min_score) AS lowest_unit,
       arg_min(lowest_track_id, min_score) AS lowest_track_id
FROM {rows}
GROUP BY dataset, sequence, frame
"""
"""``queue`` rows (of several units) merged per frame: the review queue's row of each frame."""


class IndexDamaged(OSError):
    """An index file that cannot be read whole (the message names the file, not a server path)."""


@dataclass(frozen=True)
class StoreIndex:
    """One finished generation: its files and the sequence folders it covers."""

    folder: Path
    generation: str
    covered: dict[SequenceKey, tuple[int, bool, bool]]  # (dataset, sequence) -> (folder mtime ns, indexed, damaged)

    def path(self, name: str) -> Path:
        """The generation's ``name`` file (one of INDEX_FILES)."""
        return self.folder / f"{self.generation}.{name}.parquet"


@dataclass(frozen=True)
class Freshness:
    """Which of the store's sequences a query may read from the index, and which it reads live."""

    stale: list[str]  # "dataset/sequence" of indexed sequences whose rows must not be used
    live: list[SequenceKey]  # sequences read from their own folders


def index_dir(store: Store) -> Path:
    return store.root / INDEX_DIR


def index_generations(store: Store) -> list[str]:
    """The store's finished index generations, oldest first (whether they read or not)."""
    return index_generations_in(index_dir(store))


def index_generations_in(folder: Path) -> list[str]:
    """Finished generations (a ``covered`` file exists), oldest first."""
    try:
        names = os.listdir(folder)
    except (FileNotFoundError, NotADirectoryError):
        return []
    suffix = ".covered.parquet"
    return sorted(name[: -len(suffix)] for name in names if name.endswith(suffix) and not name.startswith("."))


def _stamp(path: Path) -> tuple[int, int, int]:
    try:
        stat = path.stat()
    except OSError as error:
        raise IndexDamaged(f"store index file {INDEX_DIR}/{path.name} cannot be read: {error.strerror}") from None
    return stat.st_size, stat.st_mtime_ns, stat.st_ino


@functools.lru_cache(maxsize=8)
def _load(folder: Path, generation: str, stamps: tuple[tuple[int, int, int], ...]) -> StoreIndex:
    """Read and check one generation (cached by its files' stamps: a finished generation never changes)."""
    index = StoreIndex(folder, generation, {})
    for name, schema in INDEX_FILES.items():
        path = index.path(name)
        try:
            found = pq.read_schema(path)
            table = pq.read_table(path) if name == "covered" else None
        except (OSError, pa.ArrowInvalid) as error:
            reason = str(error).replace(str(folder), INDEX_DIR)  # no server path in the message
            raise IndexDamaged(f"store index file {INDEX_DIR}/{path.name} cannot be read: {reason}") from None
        if not found.equals(schema):
            raise IndexDamaged(f"store index file {INDEX_DIR}/{path.name} does not have the index's columns")
        if table is not None:
            columns = [table.column(key).to_pylist() for key in COVERED_SCHEMA.names]
            index.covered.update({(d, s): (m, i, x) for d, s, m, i, x in zip(*columns, strict=True)})
    return index


def load_index(store: Store) -> StoreIndex | None:
    """The newest finished generation; None when there is none or it is damaged (logged: queries then
    read the store's files, and the next ``compact`` writes a new one)."""
    folder = index_dir(store)
    generations = index_generations_in(folder)
    if not generations:
        return None
    generation = generations[-1]
    try:
        stamps = tuple(_stamp(folder / f"{generation}.{name}.parquet") for name in INDEX_FILES)
        return _load(folder, generation, stamps)
    except IndexDamaged as error:
        logger.warning("%s; reading the store's files instead (autolabel store compact writes a new index)", error)
        return None


def sequence_folders(store: Store) -> dict[SequenceKey, int]:
    """Every sequence folder of the store (the seeds left out) -> its mtime in ns.

    One directory read per dataset and one stat per sequence folder, none per unit or file.
    """
    found: dict[SequenceKey, int] = {}
    try:
        datasets = [e for e in os.scandir(store.sequences_dir) if e.name.startswith("dataset=") and e.is_dir()]
    except FileNotFoundError:
        return found
    for dataset_entry in datasets:
        dataset = dataset_entry.name[len("dataset=") :]
        if dataset == SEED_NAME:
            continue
        try:
            with os.scandir(dataset_entry.path) as entries:
                for entry in entries:
                    if entry.name.startswith("sequence="):
                        try:
                            found[(dataset, entry.name[len("sequence=") :])] = entry.stat().st_mtime_ns
                        except FileNotFoundError:
                            continue  # renamed away while read
        except (FileNotFoundError, NotADirectoryError):
            continue
    return found


def freshness(store: Store, index: StoreIndex) -> Freshness:
    """Compare the store's sequence folders with what ``index`` covers."""
    folders = sequence_folders(store)
    stale = [
        f"{d}/{s}" for (d, s), (mtime, indexed, _) in index.covered.items() if indexed and folders.get((d, s)) != mtime
    ]
    live = [key for key, mtime in folders.items() if index.covered.get(key, (None, False))[:2] != (mtime, True)]
    return Freshness(stale, sorted(live))


def index_failed(index: StoreIndex, error: duckdb.Error) -> None:
    """A query reading ``index`` failed (a file damaged since it was loaded, or a live unit): say so."""
    logger.warning(
        "a query over the store index %s/%s failed (%s); reading the store's files instead",
        INDEX_DIR,
        index.generation,
        str(error).splitlines()[0],
    )


def files_sql(store: Store, table: str, units: list[UnitRef]) -> str:
    """A DuckDB ``read_parquet(...)`` over the ``table`` files of ``units`` (plus the table's seed)."""
    name = TABLE_FILES[table]
    return read_parquet_sql([store.seed_path(table), *(u.folder / name for u in units if (u.folder / name).is_file())])
