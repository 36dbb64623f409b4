"""Whether one committed write unit can be read whole: the unit is what a damaged file takes down.

A unit (one folder ``sequences/dataset=D/sequence=S/unit=U``) is healthy when every table file
in it opens as Parquet with its table's columns, its row counts agree (one sequence row, the
frames that row counts, as many boxes as its tracks say) and ``points.bin`` holds every byte
that frames.parquet points at. Checks are cached by the unit's file stamps (name, size, mtime,
inode of every file): a committed unit never changes, so a unit is read again only when one of
its files was truncated, overwritten or replaced. Each check opens each file once. ``deep`` reads
every page of every table (what ``autolabel store check`` does); the quick check (the API's)
reads the footers and the few small columns its counts need.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from storage.corrections import REVIEW_FILE
from storage.layout import INGEST_UNIT, POINTS_FILE, TABLE_FILES, TABLES, Store, UnitDamaged

FileStamp = tuple[str, int, int, int]
"""(file name, size in bytes, mtime in ns, inode) of one file of a unit."""
_PARQUET_FILES: dict[str, pa.Schema] = {TABLE_FILES[table]: schema for table, schema in TABLES.items()}
_POINT_BYTES = 4  # float32


@dataclass(frozen=True)
class UnitRef:
    """One committed unit: its hive keys and its folder."""

    dataset: str
    sequence: str
    unit: str
    folder: Path

    @property
    def name(self) -> str:
        """``dataset:sequence:unit``, how the API and ``store check`` name a unit."""
        return f"{self.dataset}:{self.sequence}:{self.unit}"


@dataclass(frozen=True)
class UnitProblem:
    """What is wrong with one unit: the file and a one-line reason (no server path)."""

    unit: UnitRef
    file: str
    problem: str

    def error(self) -> UnitDamaged:
        ref = self.unit
        return UnitDamaged(ref.dataset, ref.sequence, ref.unit, self.file, self.problem)

    def describe(self) -> str:
        return f"{self.unit.name}: {self.file}: {self.problem}"


def unit_stamp(folder: Path) -> tuple[FileStamp, ...] | None:
    """The stamps of every file in ``folder``, by name; None when the folder is gone (replaced, moved)."""
    stamps = []
    try:
        with os.scandir(folder) as entries:
            for entry in entries:
                try:
                    stat = entry.stat(follow_symlinks=False)
                except FileNotFoundError:
                    continue
                stamps.append((entry.name, stat.st_size, stat.st_mtime_ns, stat.st_ino))
    except (FileNotFoundError, NotADirectoryError):
        return None
    return tuple(sorted(stamps))


def check_unit(unit: UnitRef, stamp: tuple[FileStamp, ...], *, deep: bool = False) -> UnitProblem | None:
    """The first problem found in ``unit`` (whose files have ``stamp``), or None when it is whole."""
    found = _cached_check(unit, stamp, deep)
    return None if found is None else UnitProblem(unit, *found)


def unit_problem(store: Store, dataset: str, sequence: str, unit: str) -> UnitProblem | None:
    """The problem of one committed unit (quick check), None when it is whole.

    FileNotFoundError when the unit folder is not there (absent, or being replaced this instant).
    """
    ref = UnitRef(dataset, sequence, unit, store.unit_dir(dataset, sequence, unit))
    stamp = unit_stamp(ref.folder)
    if stamp is None:
        raise FileNotFoundError(f"unit {ref.name} is not in the store (or vanished while it was read)")
    return check_unit(ref, stamp)


def raise_if_damaged(store: Store, dataset: str, sequence: str, units: Iterable[str]) -> None:
    """UnitDamaged for the first of ``units`` (of one sequence) that is not whole (quick check)."""
    for unit in units:
        problem = unit_problem(store, dataset, sequence, unit)
        if problem is not None:
            raise problem.error()


def raise_damaged_from(store: Store, dataset: str, sequence: str, unit: str, error: Exception) -> NoReturn:
    """After reading ``unit`` failed with ``error``: its UnitDamaged when a deep check finds it damaged
    (a damaged page passes the quick check), else ``error`` again."""
    ref = UnitRef(dataset, sequence, unit, store.unit_dir(dataset, sequence, unit))
    stamp = unit_stamp(ref.folder)
    problem = check_unit(ref, stamp, deep=True) if stamp is not None else None
    if problem is None:
        raise error
    raise problem.error() from error


# Room for every unit of a 10,000-sequence store (about 20k units) and its recent changes: a
# smaller cache than the store re-reads most footers after every commit.
@functools.lru_cache(maxsize=1 << 16)
def _cached_check(unit: UnitRef, stamp: tuple[FileStamp, ...], deep: bool) -> tuple[str, str] | None:
    try:
        _check(unit, {name: size for name, size, _, _ in stamp}, deep)
    except _Bad as bad:
        return bad.file, bad.problem
    return None


class _Bad(Exception):
    def __init__(self, file: str, problem: str) -> None:
        super().__init__(f"{file}: {problem}")
        self.file, self.problem = file, problem


def _required_files(unit: UnitRef, sizes: dict[str, int]) -> list[str]:
    required = [TABLE_FILES["tracks"], TABLE_FILES["boxes"]]
    if unit.unit == INGEST_UNIT:
        required += [TABLE_FILES["sequences"], TABLE_FILES["frames"], POINTS_FILE]
    elif not any(name in sizes for name in required):
        return []  # a unit with no tracks at all (nothing in it is read)
    return required


_SMALL_COLUMNS = {
    TABLE_FILES["tracks"]: ["num_boxes"],
    TABLE_FILES["sequences"]: ["num_frames"],
    TABLE_FILES["frames"]: ["num_points", "num_channels", "points_offset"],
}
"""The columns the quick check reads (for the counts it compares); it reads no other page."""


def _unreadable(unit: UnitRef, name: str, error: Exception) -> _Bad:
    detail = str(error).replace(str(unit.folder), "").splitlines()[0][:160] if str(error) else type(error).__name__
    return _Bad(name, f"not a readable Parquet file (truncated or overwritten?): {detail}")


def _read_file(unit: UnitRef, name: str, schema: pa.Schema | None, deep: bool) -> tuple[int, pa.Table | None]:
    """Open ``name`` once: its row count (from the footer) and its small columns (every column when deep).

    The footer alone finds a truncated or overwritten file (its end is gone); a damaged page
    inside an intact file is found by the deep check or by the query that reads it
    (storage.connection). schema: the columns the file must have (None: not checked).
    """
    try:
        with pq.ParquetFile(unit.folder / name) as file:
            if schema is not None:
                missing = sorted(set(schema.names) - set(file.schema_arrow.names))
                if missing:
                    raise _Bad(name, f"lacks the columns {', '.join(missing)}")
            columns = None if deep else _SMALL_COLUMNS.get(name)
            read = file.read(columns=columns) if deep or columns else None
            return file.metadata.num_rows, read
    except (pa.ArrowException, OSError) as error:
        raise _unreadable(unit, name, error) from error


def _check(unit: UnitRef, sizes: dict[str, int], deep: bool) -> None:
    for name in _required_files(unit, sizes):
        if name not in sizes:
            raise _Bad(name, "missing")
    rows: dict[str, int] = {}
    small: dict[str, pa.Table] = {}
    for name, schema in _PARQUET_FILES.items():
        if name in sizes:
            rows[name], read = _read_file(unit, name, schema, deep)
            if read is not None:
                small[name] = read
    if REVIEW_FILE in sizes:
        _read_file(unit, REVIEW_FILE, None, deep)
    if TABLE_FILES["tracks"] in rows:
        counted = int(pc.sum(small[TABLE_FILES["tracks"]].column("num_boxes")).as_py() or 0)
        boxes = rows[TABLE_FILES["boxes"]]
        if counted != boxes:
            raise _Bad(TABLE_FILES["boxes"], f"holds {boxes} boxes, tracks.parquet counts {counted}")
    if TABLE_FILES["sequences"] in rows:
        _check_frames(sizes, rows, small)


def _check_frames(sizes: dict[str, int], rows: dict[str, int], small: dict[str, pa.Table]) -> None:
    sequence_file, frames_file = TABLE_FILES["sequences"], TABLE_FILES["frames"]
    if rows[sequence_file] != 1:
        raise _Bad(sequence_file, f"holds {rows[sequence_file]} rows, not 1")
    counted = small[sequence_file].column("num_frames")[0].as_py()
    if counted != rows[frames_file]:
        raise _Bad(frames_file, f"holds {rows[frames_file]} frames, sequence.parquet counts {counted}")
    frames = small[frames_file]
    ends = (
        frames.column("points_offset").to_numpy()
        + frames.column("num_points").to_numpy() * frames.column("num_channels").to_numpy() * _POINT_BYTES
    )
    needed = int(ends.max()) if len(ends) else 0
    if sizes[POINTS_FILE] < needed:
        raise _Bad(POINTS_FILE, f"has {sizes[POINTS_FILE]} bytes, the frames need {needed} (truncated)")
