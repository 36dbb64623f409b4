"""Atomic writes: a reader sees a file or a write unit whole, or not at all.

Single files (seeds, small metadata) are written by autolabel.atomic_file (a temporary file in
the same folder, fsynced, moved into place with os.replace, the folder fsynced). A write unit
(a folder of files) is built in a private staging folder under the store's ``_staging/`` and
committed by one rename of that folder to its final name, after every file in it and the folder
itself were fsynced, so a crash or a kill at any point leaves either the whole unit or nothing visible. Each staging
folder is owned by a writer lease (storage.lease: host id, PID, heartbeat); folders whose lease
expired are left-overs of a killed writer and are removed by the next writer, in whichever
container it runs (remove_stale_staging).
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

from autolabel.atomic_file import atomic_path, create_once, fsync_path, write_atomic
from storage.lease import LEASE_SUFFIX, Lease, is_expired, is_stale_temporary, lease_path


class UnitExists(FileExistsError):
    """A write unit that is already committed (units are never overwritten in place)."""


def sync_tree(folder: Path) -> None:
    """fsync every file under ``folder``, then the folder: its content is on disk after this."""
    for path in folder.rglob("*"):
        if path.is_file():
            fsync_path(path)
    fsync_path(folder)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically (autolabel.atomic_file's policy)."""
    write_atomic(path, data)


def write_parquet(path: Path, table: pa.Table) -> None:
    """Write ``table`` as Parquet at ``path``; not atomic on its own: use it inside a staged
    folder, or write_parquet_atomic."""
    # zstd: these tables are small and compress well; statistics let DuckDB skip files.
    pq.write_table(table, path, compression="zstd")


def write_parquet_atomic(path: Path, table: pa.Table) -> None:
    """Replace ``path`` by ``table`` as Parquet, atomically (autolabel.atomic_file's policy)."""
    with atomic_path(path) as temporary:
        write_parquet(temporary, table)


def write_parquet_once(path: Path, table: pa.Table) -> bool:
    """Write ``table`` at ``path`` unless a file is there; False (writing nothing) when one is.

    autolabel.atomic_file.create_once: a temporary file, fsynced, then hard-linked to the final
    name; the link fails when the name exists, so two writers never both write it and a reader
    sees the file whole or not at all.
    """
    return create_once(path, lambda temporary: write_parquet(temporary, table))


_REPLACED_SUFFIX = "-replaced"


def remove_stale_staging(staging_root: Path, now: float | None = None) -> list[Path]:
    """Delete the staging folders whose lease expired (storage.lease), expired lone leases and the
    temporary files of lease writes that were killed.

    Returns the folders removed. A ``<name>-replaced`` folder (the old unit of a re-ingest with
    replace, being deleted) belongs to ``<name>``'s lease.
    """
    removed = []
    for entry in sorted(staging_root.glob("*")):
        if entry.name.endswith(LEASE_SUFFIX):
            folder = entry.with_name(entry.name[: -len(LEASE_SUFFIX)])
            if not folder.exists() and is_expired(folder, now):
                entry.unlink(missing_ok=True)
            continue
        if not entry.is_dir():
            if is_stale_temporary(entry, now):
                entry.unlink(missing_ok=True)
            continue
        owner = entry.with_name(entry.name.removesuffix(_REPLACED_SUFFIX))
        if is_expired(owner, now):
            shutil.rmtree(entry, ignore_errors=True)
            lease_path(owner).unlink(missing_ok=True)
            removed.append(entry)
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
    # The lease exists before the folder and goes after it, so no live folder is ever unleased.
    with Lease(folder):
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
    old = staged.with_name(staged.name + _REPLACED_SUFFIX)
    os.rename(final, old)
    try:
        os.rename(staged, final)
    except OSError:
        os.rename(old, final)
        raise
    fsync_path(final.parent)
    shutil.rmtree(old, ignore_errors=True)
