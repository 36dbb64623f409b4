"""DuckDB over the store: an in-memory database whose views glob the committed Parquet files.

No DuckDB database file exists, so nothing is ever locked: any number of processes query the
store while one writes it. Views glob on every query, so a long-lived connection (the HTTP API)
sees units committed after it connected, and never a unit still in ``_staging/``.
A DuckDB connection is not thread-safe: give each thread its own cursor (ThreadCursors).
"""

from __future__ import annotations

import threading

import duckdb

from storage.layout import HIVE_KEYS, TABLES, Store

_HIVE_TYPES = "{" + ", ".join(f"'{key}': VARCHAR" for key in HIVE_KEYS) + "}"


def _quoted(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def create_views(conn: duckdb.DuckDBPyConnection, store: Store) -> None:
    """(Re)create one view per table (sequences, frames, tracks, boxes) over ``store``.

    Each view has the table's columns (storage.layout) plus the hive keys dataset, sequence and
    unit, all VARCHAR (sequence "0000" must stay a string).
    """
    for table in TABLES:
        source = (
            f"read_parquet({_quoted(store.table_glob(table))}, hive_partitioning = true, "
            f"hive_types = {_HIVE_TYPES}, union_by_name = true)"
        )
        conn.execute(f"CREATE OR REPLACE VIEW {table} AS SELECT * FROM {source}")


def connect(store: Store) -> duckdb.DuckDBPyConnection:
    """A fresh in-memory DuckDB connection with views over ``store``'s committed files."""
    conn = duckdb.connect(":memory:")
    create_views(conn, store)
    return conn


class ThreadCursors:
    """One cursor per thread over a shared connection (DuckDB connections are not thread-safe).

    ``get()`` returns the calling thread's cursor, creating it on first use; cursors share the
    connection's in-memory database, so they see the same views.
    """

    def __init__(self, conn: duckdb.DuckDBPyConnection) -> None:
        self.conn = conn
        self._local = threading.local()
        self._lock = threading.Lock()

    def get(self) -> duckdb.DuckDBPyConnection:
        cursor = getattr(self._local, "cursor", None)
        if cursor is None:
            with self._lock:  # creating a cursor touches the shared connection
                cursor = self.conn.cursor()
            self._local.cursor = cursor
        return cursor
