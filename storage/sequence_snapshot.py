"""One sequence's committed write units read together, as one consistent snapshot.

Two queries over the store's globs can see different sets of units (a run committed between
them), so a reader that pairs tracks with boxes from separate queries could see a run half.
A snapshot lists the sequence's unit folders once, then reads exactly those units' files: it
holds every unit whole, as committed, or not at all. Committed units never change, so a
snapshot stays valid while the listing (unit names, inodes, mtimes) is the same; SnapshotCache
keeps recent ones and re-reads a sequence only when a unit appeared, vanished or was replaced.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from autolabel.data.types import Track
from storage.corrections import Review, read_review
from storage.frames import FrameIndex, load_frame_index
from storage.layout import TABLE_FILES, MissingFromStore, Store, UnitFiles
from storage.s3_store import S3Store
from storage.tracks import _tracks_from_arrow
from storage.unit_health import raise_damaged_from, raise_if_damaged

UnitKey = tuple[str, str]
"""(unit name, version) of one committed unit (storage.layout.UnitFiles)."""
_LOAD_ATTEMPTS = 3
_HEAD_COLUMNS = ["track_id", "category", "source", "run_id", "model_id", "round", "num_boxes"]
_BOX_COLUMNS = ["track_id", "frame", "x", "y", "z", "w", "l", "h", "yaw", "score", "extras"]


@dataclass(frozen=True)
class StoredTrack:
    """A track as committed: its write unit, SEMIM round and, for a correction, its review."""

    unit: str
    round: int | None
    track: Track
    review: Review | None = None


@dataclass(frozen=True, eq=False)
class SequenceSnapshot:
    """Every committed unit of one ingested sequence.

    frames: the ingest unit's frame index (timestamps, point counts); tracks: every unit's
    tracks ordered by (unit, track id); key: the unit listing the snapshot was read from;
    by_unit: each unit's tracks (a later snapshot reuses those of units it shares).
    """

    dataset: str
    sequence: str
    key: tuple[UnitKey, ...]
    frames: FrameIndex
    tracks: tuple[StoredTrack, ...]
    by_unit: dict[UnitKey, tuple[StoredTrack, ...]]

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(unit for unit, _ in self.key)


def list_units(store: Store, dataset: str, sequence: str) -> tuple[UnitKey, ...]:
    """The committed units of a sequence as (name, version); empty when the sequence has none.

    A unit never changes once committed, and a replaced one (a re-ingest with replace) is a new
    folder with a new inode (on S3: a new writer's files), so (name, version) says whether a unit
    is the one read before.
    """
    return tuple(sorted(store.unit_versions(dataset, sequence).items()))


def _unit_tracks(files: UnitFiles, unit: str) -> list[StoredTrack]:
    if TABLE_FILES["tracks"] not in files.names:
        return []
    folder = files.folder
    heads = files.read_table(TABLE_FILES["tracks"], columns=_HEAD_COLUMNS)
    heads = heads.sort_by([("track_id", "ascending")])
    boxes = files.read_table(TABLE_FILES["boxes"], columns=_BOX_COLUMNS)
    boxes = boxes.sort_by([("track_id", "ascending"), ("frame", "ascending")])
    counts = heads.column("num_boxes").to_numpy()
    if int(counts.sum()) != boxes.num_rows:
        raise RuntimeError(f"{folder}: tracks and boxes tables disagree; the store is damaged")
    if boxes.num_rows:
        _check_boxes_follow_heads(folder, heads, boxes, counts)
    tracks = _tracks_from_arrow(heads, boxes, counts)
    rounds = heads.column("round").to_pylist()
    review = read_review(files)
    return [StoredTrack(unit, r, t, review) for r, t in zip(rounds, tracks, strict=True)]


def _check_boxes_follow_heads(folder: str, heads: pa.Table, boxes: pa.Table, counts: np.ndarray) -> None:
    expected = np.repeat(heads.column("track_id").to_numpy(), counts)
    if not np.array_equal(expected, boxes.column("track_id").to_numpy()):
        raise RuntimeError(f"{folder}: boxes name tracks that tracks.parquet does not count; damaged store")


def load_snapshot(
    store: Store, dataset: str, sequence: str, previous: SequenceSnapshot | None = None
) -> SequenceSnapshot:
    """Read every committed unit of an ingested sequence; MissingFromStore when not ingested.

    Units that ``previous`` (an older snapshot of the same sequence) holds are not read again.
    A unit replaced while it is read (a re-ingest with replace) makes the read start over.
    """
    known = previous.by_unit if previous is not None else {}
    for _ in range(_LOAD_ATTEMPTS - 1):
        listed = store.unit_files(dataset, sequence)
        if not listed:
            break
        try:
            return _read_units(store, dataset, sequence, listed, known)
        except (FileNotFoundError, MissingFromStore):
            continue
    return _read_units(store, dataset, sequence, store.unit_files(dataset, sequence), known)


def _read_units(
    store: Store,
    dataset: str,
    sequence: str,
    listed: dict[str, UnitFiles],
    known: dict[UnitKey, tuple[StoredTrack, ...]],
) -> SequenceSnapshot:
    """The snapshot of the units of one listing (``store.unit_files``); its key is that listing's versions."""
    key = tuple(sorted((name, files.version) for name, files in listed.items()))
    # A damaged unit answers UnitDamaged (naming it) instead of whatever its reader would raise.
    if not isinstance(store, S3Store):  # on S3 a unit is checked against its manifest when read
        raise_if_damaged(store, dataset, sequence, [name for name, _ in key])
    frames = load_frame_index(store, dataset, sequence)
    by_unit = {}
    for unit_key in key:
        name = unit_key[0]
        try:
            by_unit[unit_key] = known[unit_key] if unit_key in known else tuple(_unit_tracks(listed[name], name))
        except FileNotFoundError:
            raise  # replaced while read: load_snapshot reads again
        except (pa.ArrowException, OSError) as error:  # a damaged page: the quick check passes it
            if isinstance(store, S3Store):
                raise
            raise_damaged_from(store, dataset, sequence, name, error)
    tracks = tuple(stored for unit_key in key for stored in by_unit[unit_key])
    return SequenceSnapshot(dataset, sequence, key, frames, tracks, by_unit)


class SnapshotCache:
    """Recent snapshots by (dataset, sequence), re-read when the unit listing changed.

    ``peek``/``get`` list the sequence's unit folders (one scandir and a stat per unit) and return
    the cached snapshot while the listing is unchanged. Thread-safe; at most ``size`` sequences.
    """

    def __init__(self, store: Store, size: int = 32) -> None:
        self.store = store
        self.size = size
        self._cache: OrderedDict[tuple[str, str], SequenceSnapshot] = OrderedDict()
        self._loading: dict[tuple[str, str], threading.Lock] = {}
        self._lock = threading.Lock()

    def peek(self, dataset: str, sequence: str) -> SequenceSnapshot | None:
        """The cached snapshot when it is still current, else None (never reads Parquet)."""
        key = list_units(self.store, dataset, sequence)
        with self._lock:
            cached = self._cache.get((dataset, sequence))
            if cached is not None and cached.key == key:
                self._cache.move_to_end((dataset, sequence))
                return cached
        return None

    def current_or_loading(self, dataset: str, sequence: str) -> SequenceSnapshot | None:
        """The current snapshot, or the previous one while another thread reads the new one.

        The previous snapshot is a whole, consistent view a few milliseconds old; handing it out
        lets concurrent readers go on instead of all waiting for one reload. None: call get.
        """
        current = self.peek(dataset, sequence)
        if current is not None:
            return current
        with self._lock:
            loading = self._loading.get((dataset, sequence))
            previous = self._cache.get((dataset, sequence))
        if previous is not None and loading is not None and loading.locked():
            return previous
        return None

    def get(self, dataset: str, sequence: str) -> SequenceSnapshot:
        """The current snapshot of a sequence; MissingFromStore when it is not ingested.

        One thread reads a changed sequence while the others asking for it wait for its result,
        and only the units that are new since the cached snapshot are read.
        """
        cached = self.peek(dataset, sequence)
        if cached is not None:
            return cached
        name = (dataset, sequence)
        with self._lock:
            loading = self._loading.setdefault(name, threading.Lock())
        with loading:
            cached = self.peek(dataset, sequence)
            if cached is not None:
                return cached
            with self._lock:
                previous = self._cache.get(name)
            snapshot = load_snapshot(self.store, dataset, sequence, previous)
            with self._lock:
                self._cache[name] = snapshot
                self._cache.move_to_end(name)
                while len(self._cache) > self.size:
                    evicted, _ = self._cache.popitem(last=False)
                    self._loading.pop(evicted, None)
        return snapshot
