"""DuckDB over the store: an in-memory database whose views read the healthy committed Parquet files.

No DuckDB database file exists, so nothing is ever locked: any number of processes query the
store while one writes it. While every unit is whole the views glob on every query, so a
long-lived connection sees units committed after it connected, and never a unit still in
``_staging/``. A damaged unit (a truncated or overwritten file, storage.unit_health) must not
take the rest down, so then the views read the healthy units' files, listed by name: such a
connection is a snapshot of the healthy units until StoreViews.refresh (which ThreadCursors
calls on every get, as the HTTP API does) sees the store change. The API refreshes cheaply:
commits are seen by folder mtimes at once, damage in place within a few seconds (recheck_s).
Connecting checks no unit (a check opens every file: seconds per thousand sequences); what
DuckDB cannot read when it creates the views or runs a query is checked and left out then, and
the API checks every unit in a background thread after start-up (GET /ready: "checking").
A DuckDB connection is not thread-safe: give each thread its own cursor (ThreadCursors).
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import duckdb

from storage.layout import HIVE_KEYS, TABLES, Store
from storage.s3_store import S3Store
from storage.s3_views import S3StoreViews
from storage.store_check import StoreReport, UnitListing, check_listing, list_store_units
from storage.unit_health import UnitProblem, UnitRef, unit_stamp

logger = logging.getLogger(__name__)

_HIVE_TYPES = "{" + ", ".join(f"'{key}': VARCHAR" for key in HIVE_KEYS) + "}"


def sql_string(text: str | Path) -> str:
    """``text`` (a path or a glob) as a quoted SQL string literal."""
    return "'" + str(text).replace("'", "''") + "'"


def read_parquet_sql(files: str | Sequence[Path]) -> str:
    """A DuckDB ``read_parquet(...)`` over ``files`` (a glob, or a list of paths) with the hive keys
    dataset, sequence and unit as VARCHAR columns: how every query of the store reads its files."""
    listed = sql_string(files) if isinstance(files, str) else "[" + ", ".join(sql_string(p) for p in files) + "]"
    return f"read_parquet({listed}, hive_partitioning = true, hive_types = {_HIVE_TYPES}, union_by_name = true)"


def _table_files(store: Store, table: str, report: StoreReport | None) -> str | list[Path]:
    """The glob of every ``table`` file, or (report with problems) the list of the healthy ones."""
    if report is None or not report.problems:
        return store.table_glob(table)
    return [store.seed_path(table), *report.healthy_files(table)]


def create_views(conn: duckdb.DuckDBPyConnection, store: Store, report: StoreReport | None = None) -> None:
    """(Re)create one view per table (sequences, frames, tracks, boxes) over ``store``.

    Each view has the table's columns (storage.layout) plus the hive keys dataset, sequence and
    unit, all VARCHAR (sequence "0000" must stay a string). report: the store's checked units;
    when some are damaged the views read only the healthy units' files (None: glob everything).
    """
    for table in TABLES:
        source = read_parquet_sql(_table_files(store, table, report))
        conn.execute(f"CREATE OR REPLACE VIEW {table} AS SELECT * FROM {source}")


FolderStamps = tuple[tuple[str, int], ...]
"""(path, mtime in ns) of the sequences folder and of every dataset and sequence folder under it."""


def folder_stamps(store: Store) -> FolderStamps:
    """The mtimes of the folders a commit renames into or out of (one stat per dataset and sequence).

    Committing, replacing or quarantining a unit renames it in or out of its sequence folder,
    which changes that folder's mtime; a new sequence or dataset changes its parent's. Files
    changed in place (a truncated Parquet file) change none of these.
    """
    stamps = []
    pending = [(store.sequences_dir, 2)]  # (folder, levels of hive folders still below it)
    while pending:
        folder, depth = pending.pop()
        try:
            stamps.append((str(folder), folder.stat().st_mtime_ns))
            if depth:
                with os.scandir(folder) as entries:
                    pending += [(Path(e.path), depth - 1) for e in entries if e.is_dir(follow_symlinks=False)]
        except (FileNotFoundError, NotADirectoryError):
            continue  # renamed away while read: the parent's stamp changed too
    return tuple(sorted(stamps))


_NAMED_FILE = re.compile(r"'([^']+\.parquet)'")
"""A file a DuckDB read error names (DuckDB quotes the path of a file it cannot read)."""


class StoreViews:
    """A connection's views and the unit listing they were built from; ``refresh`` keeps them current.

    Built without a check: glob views, which DuckDB creates by reading every file's footer, so a
    truncated or overwritten file fails the creation; the unit DuckDB names is then checked and
    left out (a unit it does not name: every unit is checked, once). check_in_background: the
    first ``refresh`` (the first request, not start-up) starts the full check (storage.unit_health,
    each file opened once) in a thread, and ``checked`` is clear until it is done; without one,
    the first ``refresh`` checks every unit itself. A query that fails later: ``query_failed``.

    A full refresh lists the units (a directory read per dataset and sequence, a stat per file)
    and, when the listing changed, checks the new or changed units and rebuilds the views if the
    set of files they must read changed. recheck_s: between full refreshes, refresh() only reads
    folder_stamps (a stat per dataset and sequence folder, none per file) and lists again when
    they changed, so a commit is seen at once and a file damaged in place within recheck_s
    seconds; 0: list on every call. Until the background check is done refresh() changes
    nothing (that check rebuilds the views). Thread-safe.
    """

    def __init__(
        self,
        store: Store,
        conn: duckdb.DuckDBPyConnection | None = None,
        recheck_s: float = 0.0,
        check_in_background: bool = False,
    ) -> None:
        self.store = store
        self.conn = conn if conn is not None else duckdb.connect(":memory:")
        self.recheck_s = recheck_s
        self.checked = threading.Event()  # no check of every unit is pending (or running)
        self._lock = threading.RLock()
        self._listing: UnitListing | None = None  # what the last full refresh checked; None: none yet
        self._built: tuple[Path, ...] | None = None  # files of list-mode views; None: glob views
        self._folders: FolderStamps = ()
        self._listed_at = 0.0  # time.monotonic() of the last full listing
        self._suspects: set[UnitRef] = set()  # units a read failed on: always checked deep
        self._checker: threading.Thread | None = None
        self._pending_deep: bool | None = None  # a check asked for while one runs (deep or not)
        self.report = StoreReport((), ())
        with self._lock:
            self._create_views()
        if not check_in_background:
            self.checked.set()

    def refresh(self, full: bool = False) -> StoreReport:
        """The current report, with the views rebuilt first if the store changed since the last call.

        full: list every file now, whatever recheck_s says (``/ready`` and ``store check`` want it).
        """
        if not self.checked.is_set():
            if self._checker is None:  # the first call after start-up: the check starts now
                self.check_in_background()
            return self.report
        folders = folder_stamps(self.store) if self.recheck_s > 0 else ()
        due = full or time.monotonic() - self._listed_at >= self.recheck_s
        if not due and folders == self._folders:
            return self.report
        listed_at = time.monotonic()
        listing = list_store_units(self.store)  # after the folder stamps: a commit in between lists again
        with self._lock:
            if listing != self._listing:
                self._rebuild(listing)
            self._folders, self._listed_at = folders, max(self._listed_at, listed_at)
        return self.report

    def attach(self, cursor: duckdb.DuckDBPyConnection) -> None:
        """Nothing to do: the views read files by path, which every cursor can (S3StoreViews registers)."""

    def check_in_background(self, deep: bool = False) -> None:
        """Check every unit in a thread (deep: every page), then refresh; ``checked`` is clear meanwhile."""
        with self._lock:
            self.checked.clear()
            if self._checker is not None and self._checker.is_alive():
                self._pending_deep = deep or bool(self._pending_deep)
                return
            self._pending_deep = deep
            self._checker = threading.Thread(target=self._check_everything, name="store-check", daemon=True)
            self._checker.start()

    def query_failed(self, error: duckdb.Error) -> None:
        """A query over the views failed with ``error``: leave the damaged unit out of the next ones.

        The unit whose file DuckDB names is checked deep at once (a file gone meanwhile was
        replaced or quarantined: the next refresh sees that); when DuckDB names none (a damaged
        page is reported without its file), or that unit reads whole, every unit is checked deep
        in the background.
        """
        named = _NAMED_FILE.search(str(error))
        if named is not None and not Path(named.group(1)).exists():
            return
        with self._lock:
            if self._leave_out_named(error):
                self._build_views()
                return
        self.check_in_background(deep=True)

    def _check_everything(self) -> None:
        while True:
            with self._lock:
                deep, self._pending_deep = bool(self._pending_deep), None
                suspects = frozenset(self._suspects)
            listing = list_store_units(self.store)
            found = check_listing(listing, deep=deep, deep_units=suspects)  # the slow part, not under the lock
            with self._lock:
                if deep:  # what only a deep check finds stays checked deep
                    self._suspects.update(problem.unit for problem in found.problems)
                if self._pending_deep is not None:
                    continue  # asked for again meanwhile
                try:
                    self._rebuild(listing)  # from the cache just filled
                except (duckdb.Error, OSError) as error:  # the store cannot be read: the next query says so
                    logger.warning("the store views could not be rebuilt after the check: %s", error)
                self._listed_at = time.monotonic()
                self.checked.set()
                return

    def _rebuild(self, listing: UnitListing) -> None:
        self.report = check_listing(listing, deep_units=frozenset(self._suspects))
        self._listing = listing
        self._build_views()

    def _build_views(self) -> None:
        if _healthy_files(self.report) != self._built:
            self._create_views()

    def _create_views(self) -> None:
        """(Re)create the views over ``self.report``; a unit whose file DuckDB cannot read is left out."""
        while True:
            try:
                create_views(self.conn, self.store, self.report)
                break
            except duckdb.Error as error:
                if not self._leave_out_named(error) and not self._leave_out_checked():
                    raise
        self._built = _healthy_files(self.report)

    def _leave_out_named(self, error: duckdb.Error) -> bool:
        """Check deep the unit whose file ``error`` names and add its problem; False when none is new."""
        match = _NAMED_FILE.search(str(error))
        if match is None:
            return False
        listing = self.report.listing or list_store_units(self.store)
        folder = Path(match.group(1)).parent
        unit = next((unit for unit, _ in listing if unit.folder == folder), None)
        stamp = unit_stamp(folder) if unit is not None else None
        if unit is None or stamp is None:
            return False
        self._suspects.add(unit)
        return self._add_problems(listing, check_listing(((unit, stamp),), deep=True).problems)

    def _leave_out_checked(self) -> bool:
        """Check every unit (what a damaged store costs when DuckDB names no file); False when none is new."""
        listing = list_store_units(self.store)
        return self._add_problems(listing, check_listing(listing, deep_units=frozenset(self._suspects)).problems)

    def _add_problems(self, listing: UnitListing, found: tuple[UnitProblem, ...]) -> bool:
        known = {problem.unit for problem in self.report.problems}
        new = tuple(problem for problem in found if problem.unit not in known)
        if new:
            self.report = StoreReport(listing, self.report.problems + new)
        return bool(new)


def _healthy_files(report: StoreReport) -> tuple[Path, ...] | None:
    """The files list-mode views read (the healthy units'); None when no unit is damaged (glob views)."""
    return tuple(path for table in TABLES for path in report.healthy_files(table)) if report.problems else None


def store_views(
    store: Store, *, recheck_s: float = 0.0, check_in_background: bool = False
) -> StoreViews | S3StoreViews:
    """The views of ``store``: StoreViews for a folder, storage.s3_views.S3StoreViews on object storage."""
    if isinstance(store, S3Store):
        return S3StoreViews(store, recheck_s=recheck_s, check_in_background=check_in_background)
    return StoreViews(store, recheck_s=recheck_s, check_in_background=check_in_background)


def connect(store: Store) -> duckdb.DuckDBPyConnection:
    """A fresh in-memory DuckDB connection with views over ``store``'s committed files.

    No unit is checked: a unit whose Parquet file DuckDB cannot read is left out (StoreViews);
    a points.bin too short for its frames is found by the readers of points and by a check.
    """
    return store_views(store).conn


class ThreadCursors:
    """One cursor per thread over a shared connection (DuckDB connections are not thread-safe).

    ``get()`` returns the calling thread's cursor, creating it on first use; cursors share the
    connection's in-memory database, so they see the same views. views: refreshed on every get,
    so a unit damaged or committed since the last query is left out or seen.
    """

    def __init__(self, conn: duckdb.DuckDBPyConnection, views: StoreViews | S3StoreViews | None = None) -> None:
        self.conn = conn
        self.views = views
        self._local = threading.local()
        self._lock = threading.Lock()

    def get(self) -> duckdb.DuckDBPyConnection:
        if self.views is not None:
            self.views.refresh()
        cursor = getattr(self._local, "cursor", None)
        if cursor is None:
            with self._lock:  # creating a cursor touches the shared connection
                cursor = self.conn.cursor()
            self._local.cursor = cursor
        if self.views is not None:
            self.views.attach(cursor)
        return cursor
