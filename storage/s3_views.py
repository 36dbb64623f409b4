"""DuckDB views over a store on object storage: pyarrow datasets of the committed units' files.

DuckDB's own S3 reader (the httpfs extension) cannot be installed offline, so each table is a
pyarrow dataset over exactly the files the commit manifests name, registered with DuckDB; the
hive keys dataset, sequence and unit are the datasets' partition values (known per file from its
manifest, not parsed from paths), so a query filtered to one sequence opens that sequence's
files only. The views have the same names and columns as a local store's (storage.connection),
so every query of storage/ runs unchanged on both.

A unit whose objects do not match its manifest (an object missing, or of another size) is left
out and reported, as a damaged local unit is. A refresh lists ``commits/`` (one LIST request)
and rebuilds the datasets only when the set of manifests changed.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.dataset as ds

from storage.layout import HIVE_KEYS, TABLE_FILES, TABLES
from storage.s3_store import COMMITS_PREFIX, QUARANTINE_PREFIX, UNITS_PREFIX, Manifest, S3Store, manifest_key
from storage.store_check import StoreReport
from storage.unit_health import UnitProblem, UnitRef

logger = logging.getLogger(__name__)

_HIVE_FIELDS = [pa.field(key, pa.string()) for key in HIVE_KEYS]


def unit_ref(store: S3Store, manifest: Manifest) -> UnitRef:
    """The unit as storage.unit_health names units (its folder: the unit's prefix in the bucket)."""
    folder = Path(store.objects.path(f"{UNITS_PREFIX}dataset={manifest.dataset}/sequence={manifest.sequence}"
                                     f"/unit={manifest.unit}"))  # fmt: skip
    return UnitRef(manifest.dataset, manifest.sequence, manifest.unit, folder)


def table_dataset(store: S3Store, table: str, manifests: list[Manifest]) -> ds.FileSystemDataset:
    """One table (storage.layout TABLES) over the ``manifests``' files, hive keys as columns."""
    name = TABLE_FILES[table]
    paths, partitions = [], []
    for manifest in manifests:
        entry = manifest.file(name)
        if entry is None:
            continue
        paths.append(store.objects.path(entry.key))
        partitions.append(
            (ds.field("dataset") == manifest.dataset)
            & (ds.field("sequence") == manifest.sequence)
            & (ds.field("unit") == manifest.unit)
        )
    schema = pa.schema([*TABLES[table], *_HIVE_FIELDS])
    return ds.FileSystemDataset.from_paths(
        paths, schema=schema, format=ds.ParquetFileFormat(), filesystem=store.objects.filesystem, partitions=partitions
    )


def manifest_problems(store: S3Store, manifests: list[Manifest]) -> list[UnitProblem]:
    """The units whose objects are missing or not the size their manifest says (one LIST of units/)."""
    sizes = {info.key: info.size for info in store.objects.list(UNITS_PREFIX)}
    problems = []
    for manifest in manifests:
        for entry in manifest.files:
            size = sizes.get(entry.key)
            if size != entry.size:
                problem = "missing" if size is None else f"{size} bytes where its commit says {entry.size}"
                problems.append(UnitProblem(unit_ref(store, manifest), entry.name, problem))
                break
    return problems


def check_s3_store(store: S3Store, deep: bool = False) -> StoreReport:
    """Every committed unit of ``store`` against its manifest: sizes (one LIST); deep: also every
    object's SHA-256 (reads the whole store)."""
    manifests = store.manifests()
    problems = manifest_problems(store, manifests)
    if deep:
        damaged = {p.unit.name for p in problems}
        for manifest in manifests:
            ref = unit_ref(store, manifest)
            if ref.name in damaged:
                continue
            for entry in manifest.files:
                if hashlib.sha256(store.objects.get(entry.key)).hexdigest() != entry.sha256:
                    problems.append(UnitProblem(ref, entry.name, "its bytes are not the ones committed (SHA-256)"))
                    break
    return StoreReport(tuple((unit_ref(store, m), ()) for m in manifests), tuple(problems))


def quarantine_s3_units(store: S3Store, problems: tuple[UnitProblem, ...]) -> list[str]:
    """Take the damaged units out of the store: each commit manifest moves to ``quarantine/`` (its
    objects stay, for a person to look at); -> the units moved."""
    moved = []
    for problem in problems:
        key = manifest_key(problem.unit.dataset, problem.unit.sequence, problem.unit.unit)
        try:
            body = store.objects.get(key)
        except FileNotFoundError:
            continue
        store.objects.put(QUARANTINE_PREFIX + key[len(COMMITS_PREFIX) :], body)
        store.objects.delete([key])
        moved.append(problem.unit.name)
    return moved


class S3StoreViews:
    """StoreViews' interface (storage.connection) over a store on object storage.

    refresh lists the manifests (at most every ``recheck_s`` seconds, 0: on every call) and
    rebuilds the views when they changed; the first full check (or ``check_in_background``) also
    compares every object's size with its manifest and leaves mismatched units out.
    """

    def __init__(
        self,
        store: S3Store,
        conn: duckdb.DuckDBPyConnection | None = None,
        recheck_s: float = 0.0,
        check_in_background: bool = False,
    ) -> None:
        self.store = store
        self.conn = conn if conn is not None else duckdb.connect(":memory:")
        self.recheck_s = recheck_s
        self.checked = threading.Event()
        self.report = StoreReport((), ())
        self._lock = threading.RLock()
        self._built: frozenset[tuple[str, str]] | None = None
        self._listed_at = 0.0
        self._datasets: dict[str, ds.FileSystemDataset] = {}  # kept alive while DuckDB scans them
        self._generation = 0  # counts rebuilds: a cursor registered before one registers again
        # id(cursor) -> (cursor, the generation registered on it); holding the cursor keeps its id
        # from being reused by a new cursor that has nothing registered.
        self._attached: dict[int, tuple[duckdb.DuckDBPyConnection, int]] = {}
        with self._lock:
            try:
                self._rebuild(self.store.manifests(), problems=())
            except OSError as error:  # the endpoint is down: serve (503s) and list again on the next refresh
                logger.warning("the store on %s cannot be listed: %s", self.store.location, error)
                self._rebuild([], problems=())
                self._listed_at = -float("inf")
        if check_in_background:
            threading.Thread(target=self._check_everything, name="s3-store-check", daemon=True).start()
        else:
            self.checked.set()

    def refresh(self, full: bool = False) -> StoreReport:
        """The current report, with the views rebuilt first if a unit was committed since the last call."""
        if not self.checked.is_set():
            return self.report
        if not full and time.monotonic() - self._listed_at < self.recheck_s:
            return self.report
        manifests = self.store.manifests()
        with self._lock:
            problems = tuple(manifest_problems(self.store, manifests)) if full else self.report.problems
            self._rebuild(manifests, problems)
        return self.report

    def attach(self, cursor: duckdb.DuckDBPyConnection) -> None:
        """Register the current datasets on ``cursor``: DuckDB registrations are per connection,
        and the views (shared by every cursor) name them."""
        with self._lock:
            known = self._attached.get(id(cursor))
            if known is not None and known[0] is cursor and known[1] == self._generation:
                return
            for table, dataset in self._datasets.items():
                cursor.register(f"_s3_{table}", dataset)
            self._attached[id(cursor)] = (cursor, self._generation)

    def check_in_background(self, deep: bool = False) -> None:
        """Compare every object with its manifest in a thread; ``checked`` is clear meanwhile."""
        self.checked.clear()
        threading.Thread(target=self._check_everything, name="s3-store-check", daemon=True).start()

    def query_failed(self, error: duckdb.Error) -> None:
        """A query failed (an object gone or cut short): check every unit against its manifest."""
        self.check_in_background(deep=True)

    def _check_everything(self) -> None:
        try:
            manifests = self.store.manifests()
            problems = tuple(manifest_problems(self.store, manifests))
            with self._lock:
                self._rebuild(manifests, problems)
        except (OSError, duckdb.Error) as error:  # the endpoint is down: the next query says so
            logger.warning("the store on %s could not be checked: %s", self.store.location, error)
        finally:
            self.checked.set()

    def _rebuild(self, manifests: list[Manifest], problems: tuple[UnitProblem, ...]) -> None:
        damaged = {(p.unit.dataset, p.unit.sequence, p.unit.unit) for p in problems}
        healthy = [m for m in manifests if (m.dataset, m.sequence, m.unit) not in damaged]
        units = [(unit_ref(self.store, m), ()) for m in manifests]
        self.report = StoreReport(tuple(units), problems)
        self._listed_at = time.monotonic()
        built = frozenset((m.dataset + "/" + m.sequence + "/" + m.unit, m.writer) for m in healthy)
        if built == self._built:
            return
        for table in TABLES:
            dataset = table_dataset(self.store, table, healthy)
            self._datasets[table] = dataset
            self.conn.register(f"_s3_{table}", dataset)
            self.conn.execute(f"CREATE OR REPLACE VIEW {table} AS SELECT * FROM _s3_{table}")
        self._built = built
        self._generation += 1
        self._attached = {id(self.conn): (self.conn, self._generation)} | {
            key: (cursor, -1) for key, (cursor, _) in self._attached.items() if cursor is not self.conn
        }
