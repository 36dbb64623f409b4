"""DuckDB over the store: an in-memory database whose views read the healthy committed Parquet files.

No DuckDB database file exists, so nothing is ever locked: any number of processes query the
store while one writes it. While every unit is whole the views glob on every query, so a
long-lived connection sees units committed after it connected, and never a unit still in
``_staging/``. A damaged unit (a truncated or overwritten file, storage.unit_health) must not
take the rest down, so then the views read the healthy units' files, listed by name: such a
connection is a snapshot of the healthy units until StoreViews.refresh (which ThreadCursors
calls on every get, as the HTTP API does) sees the store change. The API refreshes cheaply:
commits are seen by folder mtimes at once, damage in place within a few seconds (recheck_s).
A DuckDB connection is not thread-safe: give each thread its own cursor (ThreadCursors).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import duckdb

from storage.layout import HIVE_KEYS, TABLES, Store
from storage.store_check import StoreReport, UnitListing, check_listing, list_store_units

_HIVE_TYPES = "{" + ", ".join(f"'{key}': VARCHAR" for key in HIVE_KEYS) + "}"


def _quoted(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _files_sql(store: Store, table: str, report: StoreReport | None) -> str:
    """The glob of every ``table`` file, or (report with problems) the list of the healthy ones."""
    if report is None or not report.problems:
        return _quoted(store.table_glob(table))
    files: Sequence[Path] = [store.seed_path(table), *report.healthy_files(table)]
    return "[" + ", ".join(_quoted(str(path)) for path in files) + "]"


def create_views(conn: duckdb.DuckDBPyConnection, store: Store, report: StoreReport | None = None) -> None:
    """(Re)create one view per table (sequences, frames, tracks, boxes) over ``store``.

    Each view has the table's columns (storage.layout) plus the hive keys dataset, sequence and
    unit, all VARCHAR (sequence "0000" must stay a string). report: the store's checked units;
    when some are damaged the views read only the healthy units' files (None: glob everything).
    """
    for table in TABLES:
        source = (
            f"read_parquet({_files_sql(store, table, report)}, hive_partitioning = true, "
            f"hive_types = {_HIVE_TYPES}, union_by_name = true)"
        )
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


class StoreViews:
    """A connection's views and the unit listing they were built from; ``refresh`` keeps them current.

    A full refresh lists the units (a directory read per dataset and sequence, a stat per file)
    and, when the listing changed, checks the new or changed units and rebuilds the views if the
    set of files they must read changed. recheck_s: between full refreshes, refresh() only reads
    folder_stamps (a stat per dataset and sequence folder, none per file) and lists again when
    they changed, so a commit is seen at once and a file damaged in place within recheck_s
    seconds; 0: list on every call. Thread-safe.
    """

    def __init__(self, store: Store, conn: duckdb.DuckDBPyConnection | None = None, recheck_s: float = 0.0) -> None:
        self.store = store
        self.conn = conn if conn is not None else duckdb.connect(":memory:")
        self.recheck_s = recheck_s
        self._lock = threading.Lock()
        self._listing: UnitListing | None = None
        self._built: tuple[Path, ...] | None = None  # files of list-mode views; None: glob views
        self._folders: FolderStamps = ()
        self._listed_at = 0.0  # time.monotonic() of the last full listing
        self.report = StoreReport((), ())
        self.refresh(full=True)

    def refresh(self, full: bool = False) -> StoreReport:
        """The current report, with the views rebuilt first if the store changed since the last call.

        full: list every file now, whatever recheck_s says (``/ready`` and ``store check`` want it).
        """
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

    def _rebuild(self, listing: UnitListing) -> None:
        report = check_listing(listing)
        files = tuple(path for table in TABLES for path in report.healthy_files(table)) if report.problems else None
        if self._listing is None or files != self._built:
            create_views(self.conn, self.store, report)
        self._listing, self._built, self.report = listing, files, report


def connect(store: Store) -> duckdb.DuckDBPyConnection:
    """A fresh in-memory DuckDB connection with views over ``store``'s healthy committed files."""
    return StoreViews(store).conn


class ThreadCursors:
    """One cursor per thread over a shared connection (DuckDB connections are not thread-safe).

    ``get()`` returns the calling thread's cursor, creating it on first use; cursors share the
    connection's in-memory database, so they see the same views. views: refreshed on every get,
    so a unit damaged or committed since the last query is left out or seen.
    """

    def __init__(self, conn: duckdb.DuckDBPyConnection, views: StoreViews | None = None) -> None:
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
        return cursor
