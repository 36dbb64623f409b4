"""Ingest a KITTI tracking root or MCAP recordings into the store (Argoverse 2: storage.ingest_av2).

One ingest writes one write unit per sequence (frames, points, ground-truth tracks and a
sequence row; see storage.layout). All sources are parsed first (labels, calib, MCAP messages),
then every unit is staged, and only when all are complete are they committed, one rename each:
bad input anywhere means nothing is added. A sequence already in the store from the same source
content (its fingerprint) is left as it is, so re-running an ingest adds no rows; one from other
content, or a damaged one, is an error unless ``replace`` is set (which swaps, and so repairs, it).
Two ingests racing for the same sequences: the loser of a rename finds the winner's unit; from the
same content it counts as unchanged and the loser completes the others (exit 0), from other
content each sequence stays whole from one writer and the loser names the ones it lost.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable
from collections.abc import Sequence as SequenceABC
from contextlib import ExitStack
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import pyarrow as pa
from tqdm import tqdm

from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.mcap_reader import read_mcap_frames
from autolabel.data.types import Frame, FrameSource, Track
from autolabel.errors import InputError
from storage.atomic import (
    UnitExists,
    remove_stale_staging,
    staged_folder,
    sync_tree,
    write_parquet,
)
from storage.frames import FramesWriter
from storage.ingest_summary import IngestSummary, SequenceSummary
from storage.layout import INGEST_UNIT, SEQUENCE_SCHEMA, Store, check_name
from storage.s3_store import S3Store
from storage.tracks import write_track_files
from storage.unit_health import unit_problem

KITTI_CHANNELS = ("x", "y", "z", "reflectance")
_FINGERPRINT_EDGE_BYTES = 1 << 20


@dataclass(frozen=True)
class SourceSequence:
    """One sequence as a reader gives it, before it is written.

    reader_dropped(i): non-finite points the reader removed from frame i (None: only a total,
    ``total_dropped``, is known). fingerprint identifies the source content.
    """

    name: str
    frames: FrameSource | SequenceABC[Frame]
    tracks: tuple[Track, ...]
    channels: tuple[str, ...]
    source_format: str
    source_path: Path
    fingerprint: str
    reader_dropped: Callable[[int], int | None]
    total_dropped: int = 0
    dropped_zero: int | None = None
    source_topic: str | None = None


def write_sequence_unit(folder: Path, source: SourceSequence, on_frame: Callable[[int], object]) -> SequenceSummary:
    """Write ``source`` into the staging ``folder`` as an ingest unit; status is "written"."""
    with FramesWriter(folder) as writer:
        for i in range(len(source.frames)):
            frame = source.frames[i]  # read first: a lazy reader counts its drops while reading
            writer.add(frame, source.reader_dropped(i))
            on_frame(1)
    counts = writer.counts
    num_tracks, num_boxes = write_track_files(folder, source.tracks, source="ground_truth", run_id=None)
    dropped = counts.dropped_nonfinite + source.total_dropped
    row = {
        "num_frames": [counts.num_frames],
        "num_missing": [len(counts.missing_frames)],
        "num_empty": [len(counts.empty_frames)],
        "num_points": [counts.num_points],
        "dropped_nonfinite": [dropped],
        "dropped_zero": [source.dropped_zero],
        "channels": [list(source.channels)],
        "source_format": [source.source_format],
        "source_path": [str(source.source_path)],
        "source_topic": [source.source_topic],
        "fingerprint": [source.fingerprint],
        "ingested_at": [datetime.now(UTC)],
    }
    write_parquet(folder / "sequence.parquet", pa.table(row, schema=SEQUENCE_SCHEMA))
    return SequenceSummary(
        sequence=source.name,
        status="written",
        num_frames=counts.num_frames,
        missing_frames=tuple(counts.missing_frames),
        empty_frames=tuple(counts.empty_frames),
        num_points=counts.num_points,
        dropped_nonfinite=dropped,
        dropped_zero=source.dropped_zero,
        num_tracks=num_tracks,
        num_boxes=num_boxes,
    )


def committed_summary(store: Store, dataset: str, name: str) -> SequenceSummary:
    """The summary of an already committed ingest unit (status "unchanged")."""
    unit = store.unit_files(dataset, name)[INGEST_UNIT]
    sequence = unit.read_table("sequence.parquet").to_pylist()[0]
    frames = unit.read_table("frames.parquet", columns=["frame", "missing", "num_points"])
    missing = frames.column("missing").to_pylist()
    counts = frames.column("num_points").to_pylist()
    indices = frames.column("frame").to_pylist()
    return SequenceSummary(
        sequence=name,
        status="unchanged",
        num_frames=sequence["num_frames"],
        missing_frames=tuple(i for i, m in zip(indices, missing, strict=True) if m),
        empty_frames=tuple(i for i, m, n in zip(indices, missing, counts, strict=True) if not m and n == 0),
        num_points=sequence["num_points"],
        dropped_nonfinite=sequence["dropped_nonfinite"],
        dropped_zero=sequence["dropped_zero"],
        num_tracks=unit.num_rows("tracks.parquet"),
        num_boxes=unit.num_rows("boxes.parquet"),
    )


def ingest_sources(
    store: Store,
    dataset: str,
    source_format: str,
    src: Path,
    sources: SequenceABC[SourceSequence],
    *,
    replace: bool = False,
    progress: bool = True,
) -> IngestSummary:
    """Stage every source sequence not already in the store, then commit them all."""
    names = [source.name for source in sources]
    if len(set(names)) != len(names):
        raise ValueError(f"sequence names repeat: {names}")
    summaries: dict[str, SequenceSummary] = {}
    to_write: list[tuple[SourceSequence, bool]] = []  # (source, whether it replaces a committed unit)
    for source in sources:
        if not store.has_unit(dataset, source.name, INGEST_UNIT):
            to_write.append((source, False))
        elif replace:  # also what repairs a damaged unit: its files are never read
            to_write.append((source, True))
        elif _committed_fingerprint(store, dataset, source) == source.fingerprint:
            summaries[source.name] = committed_summary(store, dataset, source.name)
        else:
            raise InputError(
                source.source_path,
                f"sequence {dataset}/{source.name} is already in the store, ingested from other data; "
                "ingest again with replace (--replace) to swap it",
            )
    remove_stale_staging(store.staging_dir)
    total = sum(len(source.frames) for source, _ in to_write)
    with ExitStack() as stack:
        bar = stack.enter_context(
            tqdm(total=total, unit="frame", desc=f"ingest {dataset}", disable=not progress, leave=False)
        )
        staged = []
        for source, replacing in to_write:
            bar.set_postfix_str(source.name)
            folder = stack.enter_context(staged_folder(store.staging_dir))
            staged.append((folder, replacing, write_sequence_unit(folder, source, bar.update)))
        # Make every staged unit durable first, so the renames that follow (the only moment
        # sequences become visible) are quick and a kill between them leaves whole units only.
        for folder, _, _ in staged:
            sync_tree(folder)
        lost: list[str] = []
        for (folder, replacing, summary), (source, _) in zip(staged, to_write, strict=True):
            if replacing and store.has_unit(dataset, source.name, INGEST_UNIT):
                store.replace_staged(folder, dataset, source.name, INGEST_UNIT)
                summary = dataclasses.replace(summary, status="replaced")
            else:
                try:
                    store.commit_staged(folder, dataset, source.name, INGEST_UNIT)
                except UnitExists:
                    # Another writer committed this sequence since it was checked above.
                    if _committed_fingerprint(store, dataset, source) != source.fingerprint:
                        lost.append(source.name)
                        continue
                    summary = committed_summary(store, dataset, source.name)
            summaries[summary.sequence] = summary
    if lost:
        raise InputError(
            src,
            f"another writer ingested {dataset}/{', '.join(lost)} from other data while this ingest ran "
            f"(the other sequences were ingested); ingest again with replace (--replace) to swap them",
        )
    ordered = tuple(summaries[source.name] for source in sources)
    return IngestSummary(dataset, source_format, src, store.location, ordered)


def _committed_fingerprint(store: Store, dataset: str, source: SourceSequence) -> str:
    """The fingerprint of the committed ingest unit of ``source``; InputError when it is damaged."""
    # On object storage the manifest's sizes and checksums are checked by the readers instead.
    problem = None if isinstance(store, S3Store) else unit_problem(store, dataset, source.name, INGEST_UNIT)
    if problem is not None:
        raise InputError(
            source.source_path,
            f"sequence {dataset}/{source.name} is damaged in the store ({problem.file}: {problem.problem}); "
            "ingest again with replace (--replace) to repair it, or run autolabel store check --quarantine",
        )
    unit = store.unit_files(dataset, source.name)[INGEST_UNIT]
    table = unit.read_table("sequence.parquet", columns=["fingerprint"])
    return table.column(0)[0].as_py()


def checked_dataset(dataset: str) -> str:
    """``dataset`` when it is a valid store name, else InputError (shared by every ingest)."""
    try:
        return check_name("dataset", dataset)
    except ValueError as error:
        raise InputError(None, str(error)) from error


def files_fingerprint(kind: str, sweeps: SequenceABC[Path], files: SequenceABC[tuple[str, Path]]) -> str:
    """``kind:<sha256>`` of the sweeps' names and sizes and the named small files' bytes (absent ones skipped).

    Sizes, not bytes, for sweeps: hashing gigabytes of points on every ingest would cost more than
    the ingest; a changed sweep of the same size is caught by its frame's own checks.
    """
    digest = hashlib.sha256()
    for path in sorted(sweeps):
        digest.update(f"{path.name}:{path.stat().st_size}\n".encode())
    for name, path in files:
        if path.is_file():
            digest.update(f"{name}\n".encode() + path.read_bytes())
    return f"{kind}:" + digest.hexdigest()


def kitti_fingerprint(root: Path, seq: str) -> str:
    """Sweep names and sizes, and the label, calib and times files' bytes, hashed."""
    files = [(f"{folder}/{seq}.txt", root / folder / f"{seq}.txt") for folder in ("label_02", "calib", "times")]
    return files_fingerprint("kitti", list((root / "velodyne" / seq).glob("*.bin")), files)


def ingest_kitti(
    store: Store,
    src: str | Path,
    dataset: str,
    *,
    sequences: SequenceABC[str] | None = None,
    replace: bool = False,
    progress: bool = True,
) -> IngestSummary:
    """Ingest the KITTI tracking root ``src`` (velodyne/, label_02/, calib/) as ``dataset``.

    sequences: names to ingest (default: every sequence with sweeps or labels). Sweeps missing
    inside a sequence are stored as missing frames; a label-only sequence has every frame missing.
    Raises InputError naming file:line for any bad sweep, label or calib; then nothing is added.
    """
    root = Path(src)
    dataset = checked_dataset(dataset)
    if not root.is_dir():
        raise InputError(root, "not a folder (expected a KITTI tracking root with velodyne/ and label_02/)")
    names = list(dict.fromkeys(sequences)) if sequences is not None else list_kitti_sequences(root)
    if not names:
        raise InputError(root, "no KITTI sequences here (no velodyne/SEQ/ folder and no label_02/SEQ.txt)")
    sources = []
    for name in names:
        try:
            check_name("sequence", name)
        except ValueError as error:
            raise InputError(root, str(error)) from error
        labelled = read_kitti_sequence(root, name)  # parses labels and calib now, sweeps lazily
        frames = labelled.sequence.frames
        dropped_by_frame: dict[int, int] = getattr(frames, "dropped_points", {})
        sources.append(
            SourceSequence(
                name=name,
                frames=frames,
                tracks=labelled.tracks,
                channels=KITTI_CHANNELS,
                source_format="kitti",
                source_path=root,
                fingerprint=kitti_fingerprint(root, name),
                reader_dropped=lambda i, d=dropped_by_frame: d.get(i, 0),
            )
        )
    return ingest_sources(store, dataset, "kitti", root, sources, replace=replace, progress=progress)


def mcap_fingerprint(path: Path, topic: str) -> str:
    """File size, topic, and the first and last MiB of the file, hashed (cheap for big files)."""
    size = path.stat().st_size
    digest = hashlib.sha256(f"{size}:{topic}\n".encode())
    with open(path, "rb") as stream:
        digest.update(stream.read(_FINGERPRINT_EDGE_BYTES))
        stream.seek(max(0, size - _FINGERPRINT_EDGE_BYTES))
        digest.update(stream.read())
    return "mcap:" + digest.hexdigest()


def ingest_mcap(
    store: Store,
    src: str | Path,
    dataset: str,
    *,
    sequence: str | None = None,
    topic: str | None = None,
    replace: bool = False,
    progress: bool = True,
) -> IngestSummary:
    """Ingest one MCAP file, or every ``*.mcap`` in a folder, one sequence per file.

    The sequence is named after the file (or ``sequence``, for a single file); ``topic`` picks
    the point-cloud topic (default: the one with most messages). Points at (0, 0, 0) (no return)
    and non-finite points are dropped by the reader and counted in the summary.
    """
    src = Path(src)
    dataset = checked_dataset(dataset)
    if src.is_dir():
        paths = sorted(src.glob("*.mcap"))
        if not paths:
            raise InputError(src, "no .mcap files in this folder")
        if sequence is not None and len(paths) > 1:
            raise InputError(src, f"a sequence name was given but the folder holds {len(paths)} .mcap files")
    else:
        paths = [src]
    sources = []
    for path in paths:
        name = sequence or path.stem
        try:
            check_name("sequence", name)
        except ValueError as error:
            raise InputError(path, f"{error}; name the sequence explicitly") from error
        read = read_mcap_frames(path, topic=topic)
        sources.append(
            SourceSequence(
                name=name,
                frames=read.frames,
                tracks=(),
                channels=read.channels,
                source_format="mcap",
                source_path=path,
                fingerprint=mcap_fingerprint(path, read.topic),
                reader_dropped=lambda i: None,
                total_dropped=read.dropped_nonfinite,
                dropped_zero=read.dropped_zero,
                source_topic=read.topic,
            )
        )
    return ingest_sources(store, dataset, "mcap", src, sources, replace=replace, progress=progress)
