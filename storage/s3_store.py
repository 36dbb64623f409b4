"""The store on S3-compatible object storage: units made visible by a commit manifest written last.

S3 has no rename, so a unit cannot appear at once as a folder does. Instead::

    PREFIX/units/dataset=D/sequence=S/unit=U/W/<file>     a unit's files, uploaded by writer W
    PREFIX/commits/dataset=D/sequence=S/unit=U.json      its commit manifest: files, sizes, SHA-256
    PREFIX/leases/W.json                                 writer W's lease while it uploads
    PREFIX/quarantine/dataset=D/sequence=S/unit=U.json   the manifest of a unit taken out as damaged
    PREFIX/runs/..., PREFIX/models/..., PREFIX/keys/...  records, as in a local store (one object each)

A writer builds the unit in a local staging folder (the same code as a local store), writes its
lease naming the unit, uploads every file under its own ``W/`` prefix, then puts the manifest with
``If-None-Match: *``: the manifest is the commit, and only one writer can create it, so two writers
racing for one unit never both commit (the loser deletes its uploads and gets UnitExists).
Readers list ``commits/`` and read only the files the manifests name, so they see committed units
whole and never an upload in progress. A writer killed before its manifest leaves objects that
nothing names; the next writer deletes them once their lease has expired (storage.lease's rules:
a stale heartbeat, or a dead PID on this host).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from storage.atomic import UnitExists
from storage.layout import TABLE_FILES, Store, UnitFiles
from storage.lease import DEFAULT_LEASE_POLICY, LeasePolicy, host_id, pid_alive
from storage.object_store import ObjectStore, normalise_s3_url

UNITS_PREFIX, COMMITS_PREFIX, LEASES_PREFIX, QUARANTINE_PREFIX = "units/", "commits/", "leases/", "quarantine/"


def unit_prefix(dataset: str, sequence: str, unit: str) -> str:
    return f"{UNITS_PREFIX}dataset={dataset}/sequence={sequence}/unit={unit}/"


def manifest_key(dataset: str, sequence: str, unit: str) -> str:
    return f"{COMMITS_PREFIX}dataset={dataset}/sequence={sequence}/unit={unit}.json"


@dataclass(frozen=True)
class ManifestFile:
    """One file of a committed unit: its name in the unit, its object key, size (bytes) and SHA-256."""

    name: str
    key: str
    size: int
    sha256: str


@dataclass(frozen=True)
class Manifest:
    """A committed unit: what its commit object says."""

    dataset: str
    sequence: str
    unit: str
    writer: str
    files: tuple[ManifestFile, ...]
    committed_at: float  # Unix seconds
    frames_points: tuple[int, int] | None = None
    """An ingest unit's frame and point counts (its sequence.parquet's), so that ``/datasets`` sums
    the manifests instead of reading a file per sequence; None for other units."""

    def file(self, name: str) -> ManifestFile | None:
        return next((f for f in self.files if f.name == name), None)

    def to_json(self) -> bytes:
        body = {k: getattr(self, k) for k in ("dataset", "sequence", "unit", "writer", "committed_at")}
        body["files"] = [vars(f) for f in self.files]
        body["frames_points"] = list(self.frames_points) if self.frames_points is not None else None
        return json.dumps(body, indent=1).encode()

    @classmethod
    def from_json(cls, data: bytes) -> Manifest:
        body = json.loads(data)
        files = tuple(ManifestFile(**f) for f in body.pop("files"))
        counts = body.pop("frames_points", None)
        return cls(files=files, frames_points=tuple(counts) if counts is not None else None, **body)


@dataclass(frozen=True, eq=False)
class S3Store(Store):
    """A store on object storage; ``root`` is a local scratch folder where writers stage units."""

    objects: ObjectStore = field(kw_only=True)
    lease_policy: LeasePolicy = field(default=DEFAULT_LEASE_POLICY, kw_only=True)
    _manifests: dict[tuple[str, str], Manifest] = field(default_factory=dict, kw_only=True, repr=False)

    @property
    def location(self) -> str:
        return self.objects.url

    # -- reading ----------------------------------------------------------------------------------
    def manifests(self, dataset: str | None = None, sequence: str | None = None) -> list[Manifest]:
        """The committed units (of one dataset, or one sequence), one LIST and a GET per new manifest."""
        prefix = COMMITS_PREFIX
        if dataset is not None:
            prefix += f"dataset={dataset}/" + (f"sequence={sequence}/" if sequence is not None else "")
        found = []
        for info in self.objects.list(prefix):
            cache_key = (info.key, info.etag)  # a manifest never changes in place: its ETag names it
            manifest = self._manifests.get(cache_key)
            if manifest is None:
                try:
                    manifest = Manifest.from_json(self.objects.get(info.key))
                except FileNotFoundError:
                    continue
                self._manifests[cache_key] = manifest
            found.append(manifest)
        return found

    def manifest(self, dataset: str, sequence: str, unit: str) -> Manifest | None:
        return next((m for m in self.manifests(dataset, sequence) if m.unit == unit), None)

    def has_unit(self, dataset: str, sequence: str, unit: str) -> bool:
        return self.manifest(dataset, sequence, unit) is not None

    def committed_units(self, dataset: str, sequence: str) -> set[str]:
        return {m.unit for m in self.manifests(dataset, sequence)}

    def unit_versions(self, dataset: str, sequence: str) -> dict[str, str]:
        return {m.unit: m.writer for m in self.manifests(dataset, sequence)}

    def unit_files(self, dataset: str, sequence: str) -> dict[str, UnitFiles]:
        return {m.unit: self._files_of(m) for m in self.manifests(dataset, sequence)}

    def _files_of(self, manifest: Manifest) -> UnitFiles:
        folder = self.objects.path(unit_prefix(manifest.dataset, manifest.sequence, manifest.unit) + manifest.writer)
        keys = {f.name: f.key for f in manifest.files}

        def read_range(name: str, offset: int, size: int) -> bytes:
            if offset == 0 and size < 0:
                return self.objects.get(keys[name])
            return self.objects.get_range(keys[name], offset, size)

        return UnitFiles(self.objects.filesystem, folder, manifest.writer, frozenset(keys), read_range)

    # -- records (runs, models, keys): single objects, each put whole --------------------------------
    def write_record(self, key: str, table: pa.Table, *, once: bool = False) -> bool:
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, compression="zstd")
        data = sink.getvalue().to_pybytes()
        if once:
            return self.objects.put_if_absent(key, data)
        self.objects.put(key, data)
        return True

    def read_record(self, key: str, columns: list[str] | None = None) -> pa.Table | None:
        try:
            return pq.read_table(pa.BufferReader(self.objects.get(key)), columns=columns)
        except FileNotFoundError:
            return None

    def list_records(self, prefix: str) -> list[str]:
        return [info.key for info in self.objects.list(prefix)]

    def keep_file(self, key: str, path: Path) -> str:
        """Upload local file ``path`` as object ``key`` (unless that object has its size); -> its s3:// URL."""
        size = path.stat().st_size
        if not any(info.key == key and info.size == size for info in self.objects.list(key)):
            self.objects.put(key, path.read_bytes())
        return f"{self.location}/{key}"

    def local_file(self, name: str) -> Path:
        """The object a record names (an s3:// URL of this store), downloaded once into the scratch folder."""
        if not name.startswith(self.location + "/"):
            return Path(name)  # a file outside the store (a local path recorded by hand)
        key = name[len(self.location) + 1 :]
        target = self.root / "files" / key
        listed = self.objects.list(key)
        size = next((info.size for info in listed if info.key == key), None)
        if size is None:
            raise FileNotFoundError(f"{name} is not in the store")
        if not target.is_file() or target.stat().st_size != size:
            target.parent.mkdir(parents=True, exist_ok=True)
            temporary = target.with_name(f".{target.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}")
            temporary.write_bytes(self.objects.get(key))
            temporary.replace(target)  # another process reading it sees the old file or the whole new one
        return target

    # -- writing ----------------------------------------------------------------------------------
    def commit_staged(self, staged: Path, dataset: str, sequence: str, unit: str) -> None:
        """Upload the staged folder as unit ``dataset/sequence/unit`` and commit it; UnitExists if taken."""
        self._upload_and_commit(staged, dataset, sequence, unit, replacing=None)

    def replace_staged(self, staged: Path, dataset: str, sequence: str, unit: str) -> None:
        """Replace the committed unit by the staged folder: its manifest is overwritten only if it is
        still the one listed (If-Match), so readers see the old unit or the new one, never a mix;
        then the old writer's objects are deleted. UnitExists when another writer replaced it first."""
        listed = {info.key: info.etag for info in self.objects.list(manifest_key(dataset, sequence, unit))}
        etag = listed.get(manifest_key(dataset, sequence, unit))
        old = self.manifest(dataset, sequence, unit)
        if etag is None or old is None:
            self.commit_staged(staged, dataset, sequence, unit)
            return
        self._upload_and_commit(staged, dataset, sequence, unit, replacing=etag)
        self.objects.delete(f.key for f in old.files)

    def _upload_and_commit(self, staged: Path, dataset: str, sequence: str, unit: str, replacing: str | None) -> None:
        self.remove_stale_uploads()
        writer = f"{os.getpid()}-{uuid.uuid4().hex[:12]}"
        base = unit_prefix(dataset, sequence, unit) + writer + "/"
        uploaded: list[str] = []
        with self._lease(writer, dataset, sequence, unit):
            try:
                files = []
                for path in sorted(p for p in staged.rglob("*") if p.is_file()):
                    name = path.relative_to(staged).as_posix()
                    uploaded.append(base + name)  # before the upload: a failed one is deleted too
                    self.objects.put_file(base + name, path)
                    files.append(ManifestFile(name, base + name, path.stat().st_size, _sha256(path)))
                manifest = Manifest(dataset, sequence, unit, writer, tuple(files), time.time(), _frames_points(staged))
                key, body = manifest_key(dataset, sequence, unit), manifest.to_json()
                if replacing is None:
                    committed = self.objects.put_if_absent(key, body)
                else:
                    committed = self.objects.put_if_match(key, body, replacing)
            except BaseException:
                # The endpoint failed or the writer is stopped: nothing is committed. Delete what is up if
                # it can; otherwise the lease (left in place by _lease) lets the next writer do it.
                with contextlib.suppress(OSError):
                    self.objects.delete(uploaded)
                raise
            if not committed:  # lost the race: nothing of this writer stays, its lease goes too
                self.objects.delete(uploaded)
        if not committed:
            raise UnitExists(f"{self.location}: unit {dataset}:{sequence}:{unit} was committed by another writer")

    @contextmanager
    def _lease(self, writer: str, dataset: str, sequence: str, unit: str) -> Iterator[None]:
        """Writer ``writer``'s lease object, refreshed every heartbeat while the block uploads, deleted
        when the block succeeds (or lost the race cleanly), left to expire when it raises."""
        key = f"{LEASES_PREFIX}{writer}.json"
        body = {"host": host_id(), "pid": os.getpid(), "timeout_s": self.lease_policy.timeout_s,
                "unit": [dataset, sequence, unit]}  # fmt: skip

        def write() -> None:
            self.objects.put(key, json.dumps(body | {"heartbeat": time.time()}).encode())

        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(self.lease_policy.heartbeat_s):
                try:
                    write()
                except OSError:
                    continue  # the timeout is long: the next beat tries again

        write()
        thread = threading.Thread(target=beat, name=f"s3-lease-{writer}", daemon=True)
        thread.start()
        try:
            yield
        except BaseException:
            stop.set()  # the lease stays, expires and tells the next writer to delete what is left
            thread.join()
            raise
        stop.set()
        thread.join()
        self.objects.delete([key])

    def remove_stale_uploads(self, now: float | None = None) -> list[str]:
        """Delete the uploads of writers whose lease expired without a commit; returns their writers."""
        now = time.time() if now is None else now
        removed = []
        for info in self.objects.list(LEASES_PREFIX):
            try:
                lease: dict[str, Any] = json.loads(self.objects.get(info.key))
                dataset, sequence, unit = lease["unit"]
                expired = now - float(lease["heartbeat"]) > float(lease["timeout_s"]) or (
                    lease["host"] == host_id() and not pid_alive(int(lease["pid"]))
                )
            except FileNotFoundError:
                continue  # its writer finished meanwhile
            except (ValueError, KeyError, TypeError):
                continue  # not a lease this code wrote: leave it to a person
            if not expired:
                continue
            writer = info.key[len(LEASES_PREFIX) : -len(".json")]
            committed = self.manifest(dataset, sequence, unit)
            if committed is None or committed.writer != writer:
                orphans = self.objects.list(unit_prefix(dataset, sequence, unit) + writer + "/")
                self.objects.delete(o.key for o in orphans)
            self.objects.delete([info.key])
            removed.append(writer)
        return removed


def _sha256(path: Path) -> str:
    """The file's SHA-256, read in 8 MB blocks (a sequence's points can be gigabytes)."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        while block := stream.read(8 << 20):
            digest.update(block)
    return digest.hexdigest()


def _frames_points(staged: Path) -> tuple[int, int] | None:
    """(num_frames, num_points) of a staged ingest unit; None for a unit without sequence.parquet."""
    path = staged / TABLE_FILES["sequences"]
    if not path.is_file():
        return None
    row = pq.read_table(path, columns=["num_frames", "num_points"]).to_pylist()[0]
    return int(row["num_frames"]), int(row["num_points"])


def open_s3_store(url: str, scratch: Path | None = None) -> S3Store:
    """The store at ``s3://bucket/prefix``; writers stage units under ``scratch`` (default: a temp folder)."""
    objects = ObjectStore.from_url(normalise_s3_url(url))
    digest = hashlib.sha256(objects.url.encode()).hexdigest()[:16]
    root = scratch or Path(tempfile.gettempdir()) / f"autolabel-s3-{digest}"
    store = S3Store(root.resolve(), objects=objects)
    store.staging_dir.mkdir(parents=True, exist_ok=True)
    return store
