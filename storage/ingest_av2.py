"""Ingest Argoverse 2 sensor-dataset logs into the store, on the same path as KITTI and MCAP.

Each log folder becomes one sequence named by its log id, with its sweeps (x y z intensity in
the ego frame of each sweep, ego-to-city poses), and its cuboids as ground-truth tracks (see
autolabel.data.av2 for the category mapping and the track ids). All logs are parsed and their
sweep files checked before anything is staged; the commit is storage.ingest's.
"""

from __future__ import annotations

from pathlib import Path

from autolabel.data.av2 import (
    ANNOTATIONS_FILE,
    AV2_CHANNELS,
    LIDAR_DIR,
    POSES_FILE,
    list_av2_logs,
    read_av2_log,
)
from autolabel.errors import InputError
from storage.ingest import SourceSequence, checked_dataset, files_fingerprint, ingest_sources
from storage.ingest_summary import IngestSummary
from storage.layout import Store, check_name


def av2_fingerprint(log_dir: Path) -> str:
    """Sweep names and sizes, and the annotation and pose files' bytes, hashed."""
    files = [(name, log_dir / name) for name in (ANNOTATIONS_FILE, POSES_FILE)]
    return files_fingerprint("av2", list((log_dir / LIDAR_DIR).glob("*.feather")), files)


def ingest_av2(
    store: Store,
    src: str | Path,
    dataset: str,
    *,
    replace: bool = False,
    progress: bool = True,
) -> IngestSummary:
    """Ingest one AV2 log folder, or every log folder inside ``src`` (e.g. ``val/``), as ``dataset``.

    Raises InputError naming the file for a missing or unreadable feather file, a missing column
    or a sweep without annotations; then nothing is added.
    """
    src = Path(src)
    dataset = checked_dataset(dataset)
    if not src.is_dir():
        raise InputError(src, "not a folder (expected an Argoverse 2 log folder or a folder of logs)")
    logs = list_av2_logs(src)
    if not logs:
        raise InputError(src, f"no Argoverse 2 log here (no {LIDAR_DIR}/ in it or in its sub-folders)")
    sources = []
    for log_dir in logs:
        try:
            check_name("sequence", log_dir.name)
        except ValueError as error:
            raise InputError(log_dir, str(error)) from error
        log = read_av2_log(log_dir)  # parses annotations and poses now, checks every sweep's schema
        frames = log.sequence.frames
        dropped_by_frame: dict[int, int] = getattr(frames, "dropped_points", {})
        sources.append(
            SourceSequence(
                name=log_dir.name,
                frames=frames,
                tracks=log.tracks,
                channels=AV2_CHANNELS,
                source_format="av2",
                source_path=log_dir,
                fingerprint=av2_fingerprint(log_dir),
                reader_dropped=lambda i, d=dropped_by_frame: d.get(i, 0),
            )
        )
    return ingest_sources(store, dataset, "av2", src, sources, replace=replace, progress=progress)
