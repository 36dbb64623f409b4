"""Write a sequence's frames into a unit folder, and read single frames back.

Points go to one raw file per sequence (``points.bin``: each frame's (N, C) little-endian float32
rows, frames back to back) and the per-frame facts to ``frames.parquet`` (storage.layout
FRAME_SCHEMA), which says at which byte offset each frame's points start. Reading frame i reads
the small index (cached: committed files never change) and then exactly N * C * 4 bytes at that
offset, never the rest of the sequence. benchmarks/bench_frame_read.py compares this layout with
Parquet ones (about 0.3 ms per 120k-point frame, warm).
"""

from __future__ import annotations

import functools
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from autolabel.data.types import Frame, Sequence
from storage.atomic import write_parquet
from storage.layout import (
    FRAME_SCHEMA,
    INGEST_UNIT,
    POINT_DTYPE,
    POINTS_FILE,
    MissingFromStore,
    Store,
    UnitDamaged,
    UnitFiles,
    unit_keys,
)
from storage.s3_store import S3Store


@dataclass
class FrameCounts:
    """What a FramesWriter wrote: frames, missing/empty sweeps, points kept and dropped."""

    num_frames: int = 0
    num_points: int = 0
    dropped_nonfinite: int = 0
    missing_frames: list[int] = field(default_factory=list)
    empty_frames: list[int] = field(default_factory=list)  # recorded sweeps with no (finite) point
    num_channels: int = 0


class FramesWriter:
    """Appends frames, in index order 0, 1, 2, ..., to ``folder``/points.bin and, on close,
    writes ``folder``/frames.parquet. Use as a context manager; ``folder`` is a staging folder.

    Points with a NaN or infinite value in any channel are dropped and counted, so stored
    points are always finite.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.counts = FrameCounts()
        self._stream = open(folder / POINTS_FILE, "wb")  # closed by close() or __exit__
        self._offset = 0
        self._rows: dict[str, list] = {name: [] for name in FRAME_SCHEMA.names}

    def __enter__(self) -> FramesWriter:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        if kind is None:
            self.close()
        else:
            self._stream.close()

    def add(self, frame: Frame, reader_dropped: int | None = 0) -> int:
        """Store ``frame``; ``reader_dropped``: non-finite points its reader already removed
        (None when the reader counts only per sequence). Returns the points kept."""
        expected = self.counts.num_frames
        if frame.index != expected:
            raise ValueError(f"frame index {frame.index} where frame {expected} was expected (in order)")
        points = frame.points
        finite = np.isfinite(points).all(axis=1)
        dropped_here = int(len(points) - finite.sum())
        if dropped_here:
            points = points[finite]
        points = np.ascontiguousarray(points, dtype=POINT_DTYPE)
        self._stream.write(points.tobytes())
        counts = self.counts
        counts.num_frames += 1
        counts.num_points += len(points)
        counts.dropped_nonfinite += dropped_here + (reader_dropped or 0)
        counts.num_channels = max(counts.num_channels, points.shape[1])
        if frame.missing:
            counts.missing_frames.append(frame.index)
        elif len(points) == 0:
            counts.empty_frames.append(frame.index)
        row = self._rows
        row["frame"].append(frame.index)
        row["timestamp"].append(float(frame.timestamp))
        row["num_points"].append(len(points))
        row["num_channels"].append(points.shape[1])
        row["missing"].append(bool(frame.missing))
        row["dropped_nonfinite"].append(None if reader_dropped is None else dropped_here + reader_dropped)
        row["points_file"].append(POINTS_FILE)
        row["points_offset"].append(self._offset)
        row["pose"].append(None if frame.pose is None else np.asarray(frame.pose, np.float64).ravel().tolist())
        self._offset += points.nbytes
        return len(points)

    def close(self) -> FrameCounts:
        """Finish points.bin and write frames.parquet; returns the counts."""
        self._stream.close()
        write_parquet(self.folder / "frames.parquet", pa.table(self._rows, schema=FRAME_SCHEMA))
        return self.counts


@dataclass(frozen=True)
class FrameIndex:
    """frames.parquet of one committed unit as arrays, (F,) each; pose (F, 4, 4) NaN when unknown.

    remote: where the points are on object storage (None: in ``folder`` on local disk).
    """

    folder: Path
    timestamp: np.ndarray
    num_points: np.ndarray
    num_channels: np.ndarray
    missing: np.ndarray
    offset: np.ndarray
    points_file: tuple[str, ...]
    pose: np.ndarray
    has_pose: np.ndarray
    remote: UnitFiles | None = None

    def __len__(self) -> int:
        return len(self.timestamp)


def load_frame_index(store: Store, dataset: str, sequence: str) -> FrameIndex:
    """The frame index of an ingested sequence; MissingFromStore when it is not in the store."""
    if isinstance(store, S3Store):
        return _remote_index(store, dataset, sequence)
    folder = store.unit_dir(dataset, sequence, INGEST_UNIT)
    path = folder / "frames.parquet"
    try:
        stat = path.stat()
    except FileNotFoundError as error:
        raise MissingFromStore(f"no sequence {dataset}/{sequence} in the store at {store.root}") from error
    # Keyed by inode and mtime: a replaced unit is a new file, so the cache never serves stale data.
    return _cached_index(str(path), stat.st_ino, stat.st_mtime_ns)


_REMOTE_INDEXES: OrderedDict[tuple[str, str, str], tuple[float, FrameIndex]] = OrderedDict()
"""Frame indexes read from object storage by (store URL, dataset, sequence), with when their unit
was last listed; a unit there changes only by a quarantine and a new ingest, which a listing older
than REMOTE_RECHECK_S sees (as the views see commits, storage.s3_views)."""
REMOTE_RECHECK_S = 2.0
_REMOTE_LOCK = threading.Lock()


def _remote_index(store: S3Store, dataset: str, sequence: str) -> FrameIndex:
    name = (store.location, dataset, sequence)
    cached = _REMOTE_INDEXES.get(name)
    if cached is not None and time.monotonic() - cached[0] < REMOTE_RECHECK_S:
        return cached[1]
    files = store.unit_files(dataset, sequence).get(INGEST_UNIT)  # one LIST of the sequence's commits
    if files is None:
        with _REMOTE_LOCK:
            _REMOTE_INDEXES.pop(name, None)
        raise MissingFromStore(f"no sequence {dataset}/{sequence} in the store at {store.location}")
    if cached is not None and cached[1].remote is not None and cached[1].remote.version == files.version:
        index = cached[1]
    else:
        table = files.read_table("frames.parquet")
        index = _index_from_table(table, Path(files.folder), files)
    with _REMOTE_LOCK:  # API threads share the cache
        _REMOTE_INDEXES[name] = (time.monotonic(), index)
        _REMOTE_INDEXES.move_to_end(name)
        while len(_REMOTE_INDEXES) > 256:
            _REMOTE_INDEXES.popitem(last=False)
    return index


@functools.lru_cache(maxsize=256)
def _cached_index(path: str, inode: int, mtime_ns: int) -> FrameIndex:
    return _index_from_table(pq.read_table(path), Path(path).parent, None)


def _index_from_table(table: pa.Table, folder: Path, remote: UnitFiles | None) -> FrameIndex:
    poses = table.column("pose")
    has_pose = ~np.asarray(poses.is_null().to_numpy(zero_copy_only=False), dtype=bool)
    pose = np.full((len(table), 4, 4), np.nan)
    if has_pose.any():
        values = poses.filter(pa.array(has_pose)).combine_chunks().flatten().to_numpy()
        pose[has_pose] = values.reshape(-1, 4, 4)
    return FrameIndex(
        folder=folder,
        timestamp=table.column("timestamp").to_numpy(),
        num_points=table.column("num_points").to_numpy(),
        num_channels=table.column("num_channels").to_numpy(),
        missing=table.column("missing").to_numpy(zero_copy_only=False),
        offset=table.column("points_offset").to_numpy(),
        points_file=tuple(table.column("points_file").to_pylist()),
        pose=pose,
        has_pose=has_pose,
        remote=remote,
    )


def frame_from_index(index: FrameIndex, frame: int) -> Frame:
    """Read frame ``frame`` (0 <= frame < len(index)) from its points file."""
    if not 0 <= frame < len(index):
        raise IndexError(f"frame {frame} out of range for {len(index)} frames in {index.folder}")
    count, channels = int(index.num_points[frame]), int(index.num_channels[frame])
    points = np.empty((count, channels), dtype=POINT_DTYPE)
    if points.nbytes and index.remote is not None:
        _read_remote_into(index.remote, index.points_file[frame], int(index.offset[frame]), points)
    elif points.nbytes:
        _read_into(index.folder / index.points_file[frame], int(index.offset[frame]), points)
    return Frame(
        index=frame,
        points=points,
        timestamp=float(index.timestamp[frame]),
        pose=index.pose[frame].copy() if index.has_pose[frame] else None,
        missing=bool(index.missing[frame]),
    )


def _read_into(path: Path, offset: int, points: np.ndarray) -> None:
    """Fill ``points`` with the bytes of ``path`` from ``offset`` (only those bytes are read)."""
    target = memoryview(points.reshape(-1).view(np.uint8))
    with open(path, "rb", buffering=0) as stream:
        stream.seek(offset)
        done = 0
        while done < len(target):
            got = stream.readinto(target[done:])
            if not got:
                problem = f"ends inside a frame at byte {offset + done} (truncated)"
                raise UnitDamaged(*unit_keys(path.parent), path.name, problem)
            done += got


def _read_remote_into(unit: UnitFiles, name: str, offset: int, points: np.ndarray) -> None:
    """Fill ``points`` from object ``name`` of ``unit`` at byte ``offset`` (one ranged GET)."""
    data = unit.read_bytes_at(name, offset, points.nbytes)
    if len(data) < points.nbytes:
        problem = f"ends inside a frame at byte {offset + len(data)} (truncated)"
        raise UnitDamaged(*unit_keys(Path(unit.folder).parent), name, problem)
    points.reshape(-1).view(np.uint8)[:] = np.frombuffer(data, dtype=np.uint8)


def read_frame(store: Store, dataset: str, sequence: str, index: int) -> Frame:
    """Frame ``index`` of an ingested sequence: points (N, C) float32, LiDAR frame, metres.

    MissingFromStore for an unknown sequence, IndexError for a frame out of range.
    """
    try:
        return frame_from_index(load_frame_index(store, dataset, sequence), index)
    except FileNotFoundError:
        if not isinstance(store, S3Store):
            raise
        # The unit was replaced within REMOTE_RECHECK_S of the cached listing: list it again.
        with _REMOTE_LOCK:
            _REMOTE_INDEXES.pop((store.location, dataset, sequence), None)
        return frame_from_index(load_frame_index(store, dataset, sequence), index)


class StoredFrames:
    """Lazy FrameSource over a stored sequence: ``[i]`` reads frame i only."""

    def __init__(self, index: FrameIndex) -> None:
        self.index = index

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, frame: int) -> Frame:
        if -len(self.index) <= frame < 0:
            frame += len(self.index)
        return frame_from_index(self.index, frame)


def read_sequence(store: Store, dataset: str, sequence: str) -> Sequence:
    """An ingested sequence whose frames load lazily, one at a time."""
    return Sequence(name=sequence, frames=StoredFrames(load_frame_index(store, dataset, sequence)))
