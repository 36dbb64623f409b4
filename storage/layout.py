"""Where the store keeps what, and the schema of every table.

The store is a folder of immutable files, no database server and no database file::

    ROOT/
      sequences/dataset=D/sequence=S/unit=U/    one committed write unit
          sequence.parquet   1 row: what was ingested (ingest unit only)
          frames.parquet     1 row per frame: timestamp, counts, flags, where its points are
          points.bin         every frame's points, raw little-endian float32 (N, C), concatenated
          tracks.parquet     1 row per track   (when the unit has tracks)
          boxes.parquet      1 row per box
      _staging/              units being written; never read
      _claims/               track numbers taken by new tracks (storage.new_tracks); never read as data
      _quarantine/           damaged units moved aside by ``autolabel store check --quarantine``

A *write unit* is everything one writer adds for one sequence: ``unit=ingest`` holds the frames
and the ground truth of one ingest, ``unit=run-<run_id>`` the tracks of one run. A unit is built
under ``_staging/`` and becomes visible by one atomic directory rename (storage.atomic), so
readers, which only glob ``sequences/dataset=*/sequence=*/unit=*/<table>.parquet``, see a unit
whole or not at all. The hive keys ``dataset``, ``sequence`` and ``unit`` come from the path
and are not stored in the files.

Points layout (chosen by benchmarks/bench_frame_read.py): one raw file per sequence with byte
offsets in frames.parquet; reading a frame seeks and reads only that frame's bytes.
Every glob also matches one zero-row ``dataset=_schema`` seed per table, so DuckDB views over an
empty store still have their columns.

The same store on S3-compatible object storage (``s3://bucket/prefix``) is storage.s3_store's
S3Store: the methods of Store below (units by name, commits, records) are what readers and writers
use, so that they work on both.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from storage.atomic import commit_unit, exchange_units, write_parquet_atomic, write_parquet_once
from storage.object_store import is_s3_url

DEFAULT_STORE_ROOT = Path("data/store")
SEQUENCES_DIR = "sequences"
STAGING_DIR = "_staging"
QUARANTINE_DIR = "_quarantine"
SEED_NAME = "_schema"
"""Dataset, sequence and unit name of the zero-row seed files (not a valid user name)."""
INGEST_UNIT = "ingest"
POINTS_FILE = "points.bin"
POINT_DTYPE = "<f4"
HIVE_KEYS: tuple[str, ...] = ("dataset", "sequence", "unit")

NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}"
"""A dataset, sequence or run name (unanchored, so that ids can be built of names; check_name)."""
_NAME = re.compile(rf"^{NAME_PATTERN}$")


class MissingFromStore(LookupError):
    """A dataset, sequence or frame that the store does not hold."""


class UnitDamaged(OSError):
    """A committed write unit whose files cannot be read whole (truncated, overwritten, missing).

    The message names the unit as ``dataset:sequence:unit`` and the file, never a server path,
    so it can be shown to an API client (storage.unit_health finds these).
    """

    def __init__(self, dataset: str, sequence: str, unit: str, file: str, problem: str) -> None:
        super().__init__(f"unit {dataset}:{sequence}:{unit} is damaged: {file}: {problem}")
        self.dataset, self.sequence, self.unit, self.file, self.problem = dataset, sequence, unit, file, problem


SEQUENCE_SCHEMA = pa.schema(
    [
        ("num_frames", pa.int64()),
        ("num_missing", pa.int64()),
        ("num_empty", pa.int64()),
        ("num_points", pa.int64()),
        ("dropped_nonfinite", pa.int64()),
        ("dropped_zero", pa.int64()),  # points at exactly (0, 0, 0) (no return); null for KITTI
        ("channels", pa.list_(pa.string())),
        ("source_format", pa.string()),  # "kitti", "mcap" or whatever wrote the frames
        ("source_path", pa.string()),
        ("source_topic", pa.string()),  # MCAP topic read; null otherwise
        ("fingerprint", pa.string()),  # identifies the source content, to tell a re-run from new data
        ("ingested_at", pa.timestamp("us", tz="UTC")),
    ]
)

FRAME_SCHEMA = pa.schema(
    [
        ("frame", pa.int64()),
        ("timestamp", pa.float64()),  # seconds
        ("num_points", pa.int64()),
        ("num_channels", pa.int32()),
        ("missing", pa.bool_()),  # no sweep recorded for this frame
        ("dropped_nonfinite", pa.int64()),  # null where the reader only counts per sequence (MCAP)
        ("points_file", pa.string()),  # relative to the unit folder
        ("points_offset", pa.int64()),  # bytes
        ("pose", pa.list_(pa.float64(), 16)),  # row-major (4, 4) LiDAR-to-world; null when unknown
    ]
)

PROVENANCE_FIELDS: list[tuple[str, pa.DataType]] = [
    ("source", pa.string()),  # ground_truth | pseudo | auto | human_reviewed
    ("run_id", pa.string()),
    ("model_id", pa.string()),
    ("round", pa.int32()),  # SEMIM round
]

TRACK_SCHEMA = pa.schema(
    [
        ("track_id", pa.int64()),
        ("category", pa.string()),
        *PROVENANCE_FIELDS,
        ("num_boxes", pa.int64()),
        ("first_frame", pa.int64()),
        ("last_frame", pa.int64()),
    ]
)

BOX_SCHEMA = pa.schema(
    [
        ("track_id", pa.int64()),
        ("frame", pa.int64()),
        ("x", pa.float64()),
        ("y", pa.float64()),
        ("z", pa.float64()),
        ("w", pa.float64()),
        ("l", pa.float64()),
        ("h", pa.float64()),
        ("yaw", pa.float64()),
        ("score", pa.float64()),  # per-box confidence in [0, 1]; null for ground truth
        *PROVENANCE_FIELDS,
        ("extras", pa.map_(pa.string(), pa.float64())),  # Track.extras, e.g. KITTI truncated/occluded
    ]
)

TABLES: dict[str, pa.Schema] = {
    "sequences": SEQUENCE_SCHEMA,
    "frames": FRAME_SCHEMA,
    "tracks": TRACK_SCHEMA,
    "boxes": BOX_SCHEMA,
}
TABLE_FILES: dict[str, str] = {
    "sequences": "sequence.parquet",
    "frames": "frames.parquet",
    "tracks": "tracks.parquet",
    "boxes": "boxes.parquet",
}


@dataclass(frozen=True)
class UnitFiles:
    """Where one committed unit's files are, for readers that work on any store (local or S3).

    filesystem / folder: a pyarrow filesystem and the unit's folder in it; version: changes
    when the unit is replaced (the folder's inode locally, the writer's id on S3); names: its files;
    read_range: read (file name, byte offset, size; -1: to the end) in one request where the store
    has a cheaper way than opening the file (S3: one GET, no HEAD); None: open it on ``filesystem``.
    """

    filesystem: pafs.FileSystem
    folder: str
    version: str
    names: frozenset[str]
    read_range: Callable[[str, int, int], bytes] | None = field(default=None, compare=False)

    def path(self, name: str) -> str:
        return f"{self.folder}/{name}"

    def read_table(self, name: str, columns: list[str] | None = None) -> pa.Table:
        """Parquet file ``name`` (those columns). On S3 the file is fetched whole in one GET (the
        store's tables are small): three requests fewer than opening it (HEAD, footer, data)."""
        if self.read_range is not None:
            return pq.read_table(pa.BufferReader(self.read_range(name, 0, -1)), columns=columns)
        return pq.read_table(self.path(name), columns=columns, filesystem=self.filesystem)

    def num_rows(self, name: str) -> int:
        """The row count of Parquet file ``name`` (its footer only, locally)."""
        if self.read_range is not None:
            return self.read_table(name, columns=[]).num_rows
        return pq.read_metadata(self.path(name), filesystem=self.filesystem).num_rows

    def read_bytes_at(self, name: str, offset: int, size: int) -> bytes:
        """``size`` bytes of file ``name`` from ``offset`` (fewer at its end)."""
        if self.read_range is not None:
            return self.read_range(name, offset, size)
        with self.filesystem.open_input_file(self.path(name)) as stream:
            return stream.read_at(size, offset)


_LOCAL_FILESYSTEM = pafs.LocalFileSystem()


@dataclass(frozen=True)
class Store:
    """A store root (an absolute path); open one with open_store. storage.s3_store.S3Store is the
    same store on object storage: the methods below are what readers and writers use on both."""

    root: Path

    @property
    def location(self) -> str:
        """What to call the store in messages: its folder, or its s3:// URL."""
        return str(self.root)

    def has_unit(self, dataset: str, sequence: str, unit: str) -> bool:
        return self.unit_dir(dataset, sequence, unit).exists()

    def unit_versions(self, dataset: str, sequence: str) -> dict[str, str]:
        """The committed units of one sequence -> their version (UnitFiles.version): one directory
        read, no file listed, as cheap as a hot path (every request of a track page) needs."""
        try:
            with os.scandir(self.sequence_dir(dataset, sequence)) as entries:
                return {
                    entry.name[len("unit=") :]: str(entry.inode())
                    for entry in entries
                    if entry.name.startswith("unit=") and entry.is_dir(follow_symlinks=False)
                }
        except (FileNotFoundError, NotADirectoryError):
            return {}

    def unit_files(self, dataset: str, sequence: str) -> dict[str, UnitFiles]:
        """The committed units of one sequence by name (one directory read per unit)."""
        found = {}
        try:
            entries = list(os.scandir(self.sequence_dir(dataset, sequence)))
        except (FileNotFoundError, NotADirectoryError):
            return {}
        for entry in entries:
            if entry.name.startswith("unit=") and entry.is_dir(follow_symlinks=False):
                try:
                    names = frozenset(os.listdir(entry.path))
                except FileNotFoundError:
                    continue  # replaced or quarantined this instant
                found[entry.name[len("unit=") :]] = UnitFiles(_LOCAL_FILESYSTEM, entry.path, str(entry.inode()), names)
        return found

    def commit_staged(self, staged: Path, dataset: str, sequence: str, unit: str) -> None:
        """Make staged folder ``staged`` the committed unit (storage.atomic.commit_unit); UnitExists if taken."""
        commit_unit(staged, self.unit_dir(dataset, sequence, unit))

    def replace_staged(self, staged: Path, dataset: str, sequence: str, unit: str) -> None:
        """Replace committed unit ``dataset/sequence/unit`` by folder ``staged`` (storage.atomic.exchange_units)."""
        exchange_units(staged, self.unit_dir(dataset, sequence, unit))

    # Records: small Parquet files outside the units (runs, models), by key relative to the root.
    def write_record(self, key: str, table: pa.Table, *, once: bool = False) -> bool:
        """Write record ``key`` atomically; once: only if absent (False, writing nothing, when present)."""
        path = self.root / key
        if once:
            return write_parquet_once(path, table)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_parquet_atomic(path, table)
        return True

    def read_record(self, key: str, columns: list[str] | None = None) -> pa.Table | None:
        """Record ``key``, or None when there is none."""
        try:
            return pq.read_table(self.root / key, columns=columns)
        except FileNotFoundError:
            return None

    def list_records(self, prefix: str) -> list[str]:
        """The keys of the records in ``prefix``'s folder whose names start as its last part, sorted."""
        folder, _, start = prefix.rpartition("/")
        return sorted(f"{folder}/{p.name}" for p in (self.root / folder).glob(f"{start}*") if p.is_file())

    def keep_file(self, key: str, path: Path) -> str:
        """Make local file ``path`` the store's file ``key`` (here: it already is); -> how records name it."""
        return str(path.expanduser().resolve())

    def local_file(self, name: str) -> Path:
        """A file a record names (``keep_file``), as a local path."""
        return Path(name)

    @property
    def sequences_dir(self) -> Path:
        return self.root / SEQUENCES_DIR

    @property
    def staging_dir(self) -> Path:
        return self.root / STAGING_DIR

    @property
    def quarantine_dir(self) -> Path:
        return self.root / QUARANTINE_DIR

    def sequence_dir(self, dataset: str, sequence: str) -> Path:
        """Folder of all write units of one sequence."""
        return self.sequences_dir / f"dataset={dataset}" / f"sequence={sequence}"

    def unit_dir(self, dataset: str, sequence: str, unit: str) -> Path:
        """Folder of one committed write unit."""
        return self.sequence_dir(dataset, sequence) / f"unit={unit}"

    def committed_units(self, dataset: str, sequence: str) -> set[str]:
        """Names of the committed write units of one sequence (empty when it has none)."""
        folder = self.sequence_dir(dataset, sequence)
        if not folder.is_dir():
            return set()
        return {path.name.split("=", 1)[1] for path in folder.iterdir() if path.name.startswith("unit=")}

    def table_glob(self, table: str) -> str:
        """Glob of every committed file of ``table`` (one of TABLES)."""
        return str(self.sequences_dir / "dataset=*" / "sequence=*" / "unit=*" / TABLE_FILES[table])

    def seed_path(self, table: str) -> Path:
        return self.unit_dir(SEED_NAME, SEED_NAME, SEED_NAME) / TABLE_FILES[table]


def open_store(root: str | Path = DEFAULT_STORE_ROOT) -> Store:
    """The store at ``root`` (a folder, or ``s3://bucket/prefix``), created with its seed files when absent."""
    if is_s3_url(root):
        # Imported here: storage.s3_store builds on this module (S3Store is a Store).
        from storage.s3_store import open_s3_store

        return open_s3_store(str(root))
    store = Store(Path(root).expanduser().resolve())
    store.staging_dir.mkdir(parents=True, exist_ok=True)
    for table, schema in TABLES.items():
        seed = store.seed_path(table)
        if not seed.is_file():
            seed.parent.mkdir(parents=True, exist_ok=True)
            write_parquet_atomic(seed, schema.empty_table())
    return store


def unit_keys(folder: Path) -> tuple[str, str, str]:
    """(dataset, sequence, unit) of a committed unit folder ``.../dataset=D/sequence=S/unit=U``."""
    parts = (folder.parent.parent.name, folder.parent.name, folder.name)
    return tuple(part.split("=", 1)[-1] for part in parts)  # type: ignore[return-value]


def check_name(kind: str, name: str) -> str:
    """``name`` if it is a valid dataset/sequence/run name, else ValueError.

    Names become folder names and hive values, so they are restricted to letters, digits,
    ``.``, ``_`` and ``-``, starting with a letter or digit (at most 128 characters).
    """
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"{kind} name {name!r} is not allowed: use letters, digits, '.', '_' and '-', "
            "starting with a letter or digit"
        )
    return name


def run_unit(run_id: str) -> str:
    """The write-unit name of run ``run_id``."""
    return f"run-{check_name('run id', run_id)}"
