"""Atomic writes: a reader sees a file or a write unit whole, or not at all.

Single files (seeds, small metadata) are written to a temporary file in the same folder,
fsynced and moved into place with os.replace. A write unit (a folder of files) is built in a
private staging folder under the store's ``_staging/`` and committed by one rename of that
folder to its final name, after every file in it and the folder itself were fsynced, so a
crash or a kill at any point leaves either the whole unit or nothing visible. Staging folders
are named ``<pid>-<random>``; ones whose process is gone are left-overs of a killed writer and
are removed by the next writer (remove_stale_staging).
"""

from __future__ import annotations

import errno
import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq


class UnitExists(FileExistsError):
    """A write unit that is already committed (units are never overwritten in place)."""


def fsync_path(path: Path) -> None:
    """fsync a file or a folder (a folder's fsync makes the names in it durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sync_tree(folder: Path) -> None:
    """fsync every file under ``folder``, then the folder: its content is on disk after this."""
    for path in folder.rglob("*"):
        if path.is_file():
            fsync_path(path)
    fsync_path(folder)


def _temporary_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:12]}")


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and os.replace."""
    temporary = _temporary_sibling(path)
    try:
        with open(temporary, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    fsync_path(path.parent)


def write_parquet(path: Path, table: pa.Table) -> None:
    """Write ``table`` as Parquet at ``path``; not atomic on its own: use it inside a staged
    folder, or write_parquet_atomic."""
    # zstd: these tables are small and compress well; statistics let DuckDB skip files.
    pq.write_table(table, path, compression="zstd")


def write_parquet_atomic(path: Path, table: pa.Table) -> None:
    """Write ``table`` to ``path`` as Parquet through a temporary file and os.replace."""
    temporary = _temporary_sibling(path)
    try:
        write_parquet(temporary, table)
        fsync_path(temporary)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    fsync_path(path.parent)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_staging(staging_root: Path) -> list[Path]:
    """Delete staging folders whose writer process no longer runs; returns what was removed."""
    removed = []
    for folder in sorted(staging_root.glob("*")):
        pid_text = folder.name.split("-", 1)[0]
        if folder.is_dir() and pid_text.isdigit() and not _pid_alive(int(pid_text)):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def commit_unit(staged: Path, final: Path) -> None:
    """Make the staged folder visible as ``final`` with one rename; UnitExists if it is there.

    Every file is fsynced first, so after the rename the unit survives a power cut whole.
    """
    sync_tree(staged)
    final.parent.mkdir(parents=True, exist_ok=True)
    if final.exists():
        raise UnitExists(f"{final} is already committed")
    try:
        # os.rename onto an existing non-empty folder fails (ENOTEMPTY/EEXIST): two writers
        # racing for one unit cannot both commit, so rows are never duplicated.
        os.rename(staged, final)
    except OSError as error:
        if error.errno in (errno.ENOTEMPTY, errno.EEXIST):
            raise UnitExists(f"{final} is already committed") from error
        raise
    fsync_path(final.parent)


@contextmanager
def staged_folder(staging_root: Path) -> Iterator[Path]:
    """A fresh private folder under ``staging_root``, deleted on exit unless committed away."""
    staging_root.mkdir(parents=True, exist_ok=True)
    folder = staging_root / f"{os.getpid()}-{uuid.uuid4().hex}"
    folder.mkdir()
    try:
        yield folder
    finally:
        # After a successful commit_unit the folder has been renamed away and this is a no-op.
        shutil.rmtree(folder, ignore_errors=True)


def exchange_units(staged: Path, final: Path) -> None:
    """Replace committed unit ``final`` by ``staged`` (a re-ingest with ``replace=True``).

    Renames the old unit aside into the staged folder's parent, then the new one into place;
    between the two renames (microseconds) readers see the sequence absent, never half of it.
    """
    sync_tree(staged)
    old = staged.with_name(staged.name + "-replaced")
    os.rename(final, old)
    try:
        os.rename(staged, final)
    except OSError:
        os.rename(old, final)
        raise
    fsync_path(final.parent)
    shutil.rmtree(old, ignore_errors=True)
