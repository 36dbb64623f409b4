"""Foxglove MCAP export: the sequence's clouds as foxglove.PointCloud, its boxes as foxglove.SceneUpdate.

The file is written by autolabel.data.foxglove_export (temp file, then rename) from the store's
frames, read one at a time, and then streamed from disk in CHUNK_BYTES pieces; a download's
file lives in a private temporary folder that is removed once the response is sent or abandoned
(the route holds its export slot until then, which bounds the temp files).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from autolabel.data.foxglove_export import FoxgloveExport, write_foxglove_mcap
from autolabel.data.types import Sequence as LidarSequence
from autolabel.data.types import Track
from storage.frames import StoredFrames
from storage.sequence_snapshot import SequenceSnapshot

CHUNK_BYTES = 1 << 20
MEDIA_TYPE = "application/x-mcap"


def write_mcap(path: Path, snapshot: SequenceSnapshot, tracks: Sequence[Track]) -> FoxgloveExport:
    """Write ``snapshot``'s frames and ``tracks``' boxes to ``path`` (atomically)."""
    sequence = LidarSequence(snapshot.sequence, StoredFrames(snapshot.frames))
    return write_foxglove_mcap(path, sequence, tracks)


def mcap_download(
    snapshot: SequenceSnapshot, tracks: Sequence[Track], on_close: Callable[[], None] | None = None
) -> tuple[Path, Iterator[bytes]]:
    """(file, its bytes in chunks): the MCAP written to a temporary folder removed after reading.

    on_close: called once the chunks are read to the end or closed, after the folder is removed.
    """
    folder = Path(tempfile.mkdtemp(prefix="autolabel-export-"))
    try:
        path = folder / f"{snapshot.dataset}-{snapshot.sequence}.mcap"
        write_mcap(path, snapshot, tracks)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise

    def chunks() -> Iterator[bytes]:
        try:
            with open(path, "rb") as stream:
                while chunk := stream.read(CHUNK_BYTES):
                    yield chunk
        finally:
            shutil.rmtree(folder, ignore_errors=True)
            if on_close is not None:
                on_close()

    return path, chunks()
