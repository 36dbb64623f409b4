"""Replace or create one file atomically: a reader sees the old content or the new, never part of it.

One policy, used by every file writer of the project (the store's folder-level write units are
storage.atomic's; the files inside them are not written through here):

1. the new content goes to a temporary file in the target's own folder (the same filesystem, so
   the final rename is atomic), named ``.NAME.<random>.tmp`` (plus the target's suffix when a
   writer picks its format from the name), created like ``open`` creates files (0o666 less the
   umask);
2. the temporary file is flushed and fsynced;
3. it is renamed over the target (``os.replace``), or, ``exclusive``, hard-linked to the target's
   name, which fails when that name exists (two writers never both create it);
4. the folder is fsynced, so the new name survives a power cut.

On any error, a KeyboardInterrupt included, the temporary file is removed and the target keeps
its old content (or stays absent). The target's folder is created when missing.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

_CREATE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC


def fsync_path(path: Path) -> None:
    """fsync a file or a folder (a folder's fsync makes the names in it durable)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def temporary_sibling(path: Path, keep_suffix: bool = False) -> Path:
    """A fresh hidden name beside ``path``: ``.NAME.<random>.tmp`` (``...tmp.SUFFIX`` with keep_suffix)."""
    tail = path.suffix if keep_suffix else ""
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:12]}.tmp{tail}")


def _publish(temporary: Path, path: Path, exclusive: bool) -> bool:
    """Steps 2-4 for a written temporary file; False when ``exclusive`` and ``path`` exists."""
    fsync_path(temporary)
    if exclusive:
        try:
            os.link(temporary, path)
        except FileExistsError:
            return False
    else:
        os.replace(temporary, path)
    fsync_path(path.parent)
    return True


@contextmanager
def atomic_path(path: str | Path, *, keep_suffix: bool = False) -> Iterator[Path]:
    """A temporary path for a writer that wants a file name (savefig, open3d, pyarrow), moved onto
    ``path`` when the block ends without error. The writer must create the file."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_sibling(target, keep_suffix)
    try:
        yield temporary
        if not temporary.is_file():
            raise OSError(f"{target}: the writer created no file")
        _publish(temporary, target, exclusive=False)
    finally:
        temporary.unlink(missing_ok=True)


@contextmanager
def atomic_writer(path: str | Path, mode: str = "wb", *, newline: str | None = None) -> Iterator[IO[Any]]:
    """An open temporary file (``mode`` "wb" or "w"; text is UTF-8) that replaces ``path`` when the
    block ends without error: ``with atomic_writer(p, "w") as f: f.write(...)``."""
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', not {mode!r}")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_sibling(target)
    try:
        fd = os.open(temporary, _CREATE_FLAGS, 0o666)
        if mode == "w":
            stream: IO[Any] = os.fdopen(fd, "w", encoding="utf-8", newline=newline)
        else:
            stream = os.fdopen(fd, "wb")
        with stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        _publish(temporary, target, exclusive=False)
    finally:
        temporary.unlink(missing_ok=True)


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Replace ``path`` by ``data`` (str is written as UTF-8); returns the path."""
    with atomic_writer(path, "wb") as stream:
        stream.write(data.encode() if isinstance(data, str) else data)
    return Path(path)


def create_once(path: str | Path, write: Callable[[Path], object]) -> bool:
    """Create ``path`` with ``write(temporary_path)`` unless it exists; False (writing nothing visible)
    when it does, also when another writer created it meanwhile (the name is taken by a hard link)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_sibling(target)
    try:
        write(temporary)
        return _publish(temporary, target, exclusive=True)
    finally:
        temporary.unlink(missing_ok=True)
