"""The files of one sequence's healthy committed units: what a query about one sequence reads.

The store's views (storage.connection) glob ``dataset=*/sequence=*/unit=*``, so even a query
filtered to one sequence lists every folder of the store: its cost grows with the store
(benchmarks/bench_store_scale.py: about 0.6 s per query at 1,000 sequences). A sequence's
units all live in one folder, so listing that folder (one directory read, one stat per file)
finds them in time independent of the store's size. Damaged units (storage.unit_health, checks
cached by file stamps) are left out, as the views leave them out.
"""

from __future__ import annotations

import os
from pathlib import Path

from storage.connection import read_parquet_sql, sql_string  # as the views read, so both read alike
from storage.layout import TABLE_FILES, Store, check_name
from storage.s3_store import S3Store
from storage.unit_health import UnitRef, check_unit, unit_stamp


def healthy_units(store: Store, dataset: str, sequence: str) -> list[UnitRef]:
    """The whole committed units of one sequence, by unit name; [] for an unknown or invalid name."""
    try:
        check_name("dataset", dataset)
        check_name("sequence", sequence)
    except ValueError:
        return []  # no folder of the store can have this name
    units = []
    try:
        with os.scandir(store.sequence_dir(dataset, sequence)) as entries:
            for entry in entries:
                if entry.name.startswith("unit=") and entry.is_dir(follow_symlinks=False):
                    units.append(UnitRef(dataset, sequence, entry.name[len("unit=") :], Path(entry.path)))
    except (FileNotFoundError, NotADirectoryError):
        return []
    healthy = []
    for unit in sorted(units, key=lambda ref: ref.unit):
        stamp = unit_stamp(unit.folder)
        if stamp is not None and check_unit(unit, stamp) is None:  # None: renamed away meanwhile
            healthy.append(unit)
    return healthy


def sequence_table_files(store: Store, table: str, dataset: str, sequence: str) -> list[Path]:
    """The ``table`` files (one of storage.layout TABLES) of one sequence's healthy units."""
    name = TABLE_FILES[table]
    return [unit.folder / name for unit in healthy_units(store, dataset, sequence) if (unit.folder / name).is_file()]


def sequence_table_sql(store: Store, table: str, dataset: str, sequence: str) -> str:
    """A DuckDB ``read_parquet(...)`` over one sequence's ``table`` files, with the hive keys as columns.

    The table's zero-row seed is always in the list, so a sequence without such files reads as
    no rows with the table's columns (its rows have dataset ``_schema``: filter by dataset).
    On object storage: the view filtered to the sequence (its pyarrow dataset opens only the
    sequence's files, storage.s3_views).
    """
    if isinstance(store, S3Store):
        return f"(SELECT * FROM {table} WHERE dataset = {sql_string(dataset)} AND sequence = {sql_string(sequence)})"
    return read_parquet_sql([store.seed_path(table), *sequence_table_files(store, table, dataset, sequence)])
